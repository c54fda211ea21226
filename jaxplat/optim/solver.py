"""The one augmented-Lagrangian solver of the package (Adam inner loop, optional L-BFGS polish).

Merit: ``log J + sum_i psi(g_i)`` with the PHR term
``psi = (mu/2) [max(0, g + lam/mu)^2 - (lam/mu)^2]`` (:func:`merit`).

One outer iteration (:func:`_outer_iteration`, pure JAX, a ``lax.scan`` over the inner
steps) is the whole algorithm; :func:`optimize` drives it from Python (progress bar,
history, L-BFGS polish) and :func:`run_al` scans over it (pure: ``jit``, ``vmap`` and
``lax.map`` over the constraint levels of a Pareto study).  Both therefore take the same
steps and apply the same best-iterate rule:

* inner step: the gradient is clipped to a global norm (close to the stability
  boundary it is orders of magnitude larger than elsewhere and would otherwise freeze
  Adam's second-moment estimate, ``b2 = 0.99``), Adam, the gains' step scaled by
  ``gain_lr``, a cosine learning-rate schedule; a step that reaches a non-finite merit
  (closed loop unstable, or a mechanism) is rejected (:func:`jaxplat.kernels.numerics.tree_select`)
  and the step scale halved, a finite one grows it back towards 1 (x1.1).
* multipliers ``lam <- max(0, lam + mu g)`` after each outer iteration but the last
  (with the last step's ``g``, when finite), ``mu <- 4 mu`` (up to ``mu_max``) when the
  worst violation exceeds 1e-3 or did not halve; Adam's moments restart each outer
  iteration.
* result: the best iterate of the last outer iteration (feasible, i.e. worst smooth
  violation <= 1e-3, first; then lowest merit); if that one violates a constraint, the
  iterate with the lowest objective among all feasible ones (every smooth, conservative
  ``g <= 0``) of the whole run, when there is one.
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..design import Design
from ..errors import ConfigError
from ..kernels.numerics import accept_or_backtrack, tree_all_finite, tree_select
from ..runtime.process import Progress
from .params import Params, gains_of, to_design
from .problem import CONSTRAINT_NAMES, Limits, OptimisationProblem

__all__ = ["OptResult", "merit", "check_problem", "evaluate_params", "constraint_names", "make_step", "adam_chain", "optimize", "run_al", "pareto", "stack_limits", "ADAM_B2", "CLIP_NORM"]

ADAM_B2 = 0.99
CLIP_NORM = 10.0


def check_problem(prob) -> OptimisationProblem:
    """``prob`` if it implements :class:`~jaxplat.optim.problem.OptimisationProblem`, else TypeError."""
    if not isinstance(prob, OptimisationProblem):
        missing = [k for k in ("base", "constraint_names", "evaluate_params", "at_step") if not hasattr(prob, k)]
        raise TypeError(f"{type(prob).__name__} is no optimisation problem: it lacks {', '.join(missing)} "
                        "(jaxplat.optim.problem.OptimisationProblem)")
    return prob


def constraint_names(prob: OptimisationProblem) -> tuple:
    """The constraint names of a problem, in the order of its ``g`` vector."""
    return prob.constraint_names


def evaluate_params(params: Params, prob: OptimisationProblem, limits):
    """``(J, g, aux)`` of the parameters on the problem (its ``evaluate_params``)."""
    return prob.evaluate_params(params, limits)


#: :func:`evaluate_params` jit-compiled (reporting outside the loop).
_evaluate_params_jit = jax.jit(evaluate_params)


def merit(params: Params, lam, mu, prob: OptimisationProblem, limits: Limits):
    """``(merit, (J, g, aux))`` of the augmented Lagrangian (``inf`` where ``J`` is not finite)."""
    J, g, aux = evaluate_params(params, prob, limits)
    ok = jnp.isfinite(J) & (J > 0)
    logj = jnp.log(jnp.where(ok, J, 1.0))
    pen = 0.5 * mu * (jnp.maximum(0.0, g + lam / mu) ** 2 - (lam / mu) ** 2)
    val = jnp.where(ok, logj + jnp.sum(pen), jnp.inf)
    return val, (J, g, aux)


def make_step(prob: OptimisationProblem, sched, gain_lr: float = 1.0, b1=0.9, b2=ADAM_B2, clip=CLIP_NORM):
    """One Adam step on the merit with rejection of non-finite (unstable) points (module docstring)."""
    adam = adam_chain(b1, b2, clip)

    def step(carry, lam, mu, limits):
        params, safe, opt_state, count, scale = carry
        prob_k = prob.at_step(count)
        (val, (J, g, _aux)), grad = jax.value_and_grad(merit, has_aux=True)(params, lam, mu, prob_k, limits)
        finite = jnp.isfinite(val) & tree_all_finite(grad)
        upd, new_state = adam.update(grad, opt_state, params)
        upd = upd.replace(gains=upd.gains * gain_lr)
        lr = sched(count)
        cand = jax.tree_util.tree_map(lambda p, u: p - lr * scale * u, params, upd)
        # a non-finite point (unstable loop) is rejected: go back to the last good point
        # and halve the step; a good point grows the step back towards 1.
        (params_n, safe_n, state_n), scale_n = accept_or_backtrack(
            finite, (cand, params, new_state), (safe, safe, opt_state), scale, 1.1)
        count_n = count + jnp.where(finite, 1, 0)
        return (params_n, safe_n, state_n, count_n, scale_n), (val, J, g, finite, scale)

    return step


def adam_chain(b1=0.9, b2=ADAM_B2, clip=CLIP_NORM):
    """``clip_by_global_norm(clip)`` then Adam's scaling (the learning rate, the gains'
    ``gain_lr`` and the backtracking scale are applied by the step)."""
    return optax.chain(optax.clip_by_global_norm(clip), optax.scale_by_adam(b1=b1, b2=b2))


def _better(flag_new, val_new, flag_old, val_old):
    """Lexicographic (infeasible flag, merit) comparison: feasible first, then lower merit."""
    return (flag_new < flag_old) | ((flag_new == flag_old) & (val_new < val_old))


def _init_state(params0: Params, lam0, mu0, dt, nc: int = len(CONSTRAINT_NAMES)):
    inf = jnp.asarray(jnp.inf, dtype=dt)
    carry = (params0, params0, adam_chain().init(params0), jnp.asarray(0),
             jnp.asarray(1.0, dtype=dt))
    lam = jnp.zeros(nc, dtype=dt) if lam0 is None else jnp.asarray(lam0, dtype=dt)
    # best feasible over the whole run: (found, J, params)
    bf = (jnp.asarray(False), inf, params0)
    return dict(carry=carry, lam=lam, mu=jnp.asarray(mu0, dtype=dt), prev_viol=inf, best_feasible=bf)


def _outer_iteration(step, state, limits, n_inner, mu_max, update_multipliers):
    """One subproblem: ``n_inner`` Adam steps at fixed ``lam, mu``; then the multiplier update.

    Returns ``(state, best, hist)``: ``best = (found, flag, merit, params, J, g)`` of this
    subproblem and the per-step history ``(val, J, g, finite, scale)`` (leading axis n_inner).
    """
    dt = state["mu"].dtype
    nc = state["lam"].shape[0]
    inf = jnp.asarray(jnp.inf, dtype=dt)
    c = state["carry"]
    # a new subproblem: restart Adam's moments from the current point
    carry = (c[0], c[1], adam_chain().init(c[0]), c[3], c[4])
    lam, mu = state["lam"], state["mu"]
    best0 = (jnp.asarray(False), jnp.asarray(1), inf, c[0], inf, jnp.full(nc, jnp.inf, dtype=dt))

    def inner(cc, _):
        carry, best, bf = cc
        carry, (val, J, g, finite, scale) = step(carry, lam, mu, limits)
        # the evaluated point is carry[1] (the last good point) after a finite step
        flag = (jnp.maximum(jnp.max(g), 0.0) > 1e-3).astype(jnp.int32)
        take = finite & (~best[0] | _better(flag, val, best[1], best[2]))
        best = tree_select(take, (jnp.asarray(True), flag, val, carry[1], J, g), best)
        take_f = finite & (jnp.max(g) <= 0.0) & (~bf[0] | (J < bf[1]))
        bf = tree_select(take_f, (jnp.asarray(True), J, carry[1]), bf)
        return (carry, best, bf), (val, J, g, finite, scale)

    (carry, best, bf), hist = jax.lax.scan(inner, (carry, best0, state["best_feasible"]), None, length=n_inner)
    g_last = hist[2][-1]
    viol = jnp.max(jnp.maximum(g_last, 0.0))
    upd = update_multipliers & jnp.all(jnp.isfinite(g_last))
    lam_n = jnp.maximum(0.0, lam + mu * g_last)
    mu_n = jnp.where((viol > 1e-3) | ((viol > 0.5 * state["prev_viol"]) & (viol > 1e-4)),
                     jnp.minimum(mu * 4.0, mu_max), mu)
    state = dict(carry=carry, lam=jnp.where(upd, lam_n, lam), mu=jnp.where(upd, mu_n, mu),
                 prev_viol=jnp.where(upd, viol, state["prev_viol"]), best_feasible=bf)
    return state, best, hist


def _select(state, best):
    """The result of the run: the last subproblem's best, or the best feasible iterate (module docstring)."""
    found, _flag, _val, p_best, _J, g_best = best
    p = tree_select(found, p_best, state["carry"][0])
    bf_found, _, p_bf = state["best_feasible"]
    use_bf = bf_found & (~found | (jnp.max(g_best) > 0.0))
    return tree_select(use_bf, p_bf, p)


def _schedule(learning_rate, total):
    return optax.cosine_decay_schedule(learning_rate, max(total, 1), alpha=0.05)


@dataclasses.dataclass
class OptResult:
    """Result of :func:`optimize`.

    Attributes:
        params, params0: final and initial :class:`~jaxplat.optim.params.Params`.
        design, design0: the corresponding designs.  K, K0: gains (N, m, p).
        lam: final multipliers (7,).  mu: final penalty.
        history: dict of per-step lists (``objective``, ``objective_db``, ``merit``,
            ``worst_constraint``, one list per constraint, ``step_scale``, ``mu``).
        wall_time_s: time of the optimisation loop (compilation included).
        outer_run: outer iterations actually run.  stopped_early: the stopping rule fired.
        continued: ``{"params", "steps"}`` of the convergence check (``continue_fraction``), or None.
    """

    params: Params
    params0: Params
    design: Design
    design0: Design
    K: jax.Array
    K0: jax.Array
    lam: np.ndarray
    mu: float
    history: dict
    wall_time_s: float
    outer_run: int = 0
    stopped_early: bool = False
    continued: dict | None = None


def optimize(prob: OptimisationProblem, limits: Limits, params0: Params, *, steps: int = 240, outer: int = 6,
             learning_rate: float = 0.05, gain_lr: float = 1.0, lbfgs_steps: int = 0, mu0: float = 10.0,
             mu_max: float = 1e4, quiet: bool = False, stop_tol_db: float | None = None,
             min_outer: int = 2, lam0=None, continue_fraction: float = 0.0) -> OptResult:
    """Augmented-Lagrangian optimisation of the merit (module docstring), driven from Python.

    ``outer`` outer iterations of ``steps // outer`` Adam steps each; learning rate
    ``learning_rate`` with a cosine decay to 5 % over all the Adam steps; then
    ``lbfgs_steps`` steps of ``optax.lbfgs`` (backtracking line search) on the final
    merit with the multipliers frozen, kept only if they lower the merit.

    Stopping rule (``stop_tol_db`` given): after at least ``min_outer`` outer
    iterations, stop as soon as a subproblem's best iterate is feasible (worst smooth
    violation <= 1e-3) and lowers the objective by less than ``stop_tol_db`` dB from
    the previous subproblem's best; ``outer`` is then the most that are run.
    ``continue_fraction > 0``: afterwards the run is continued for that fraction more of
    the outer iterations it ran (at least one) and the continuation's selected iterate is
    returned as ``OptResult.continued`` (a convergence check; the result is unchanged).
    ``lam0``: starting multipliers (default zero).

    Returns:
        :class:`OptResult`.
    """
    t0 = time.perf_counter()
    check_problem(prob)
    n_inner = max(steps // outer, 1) if steps > 0 else 0
    total = n_inner * outer
    step = make_step(prob, _schedule(learning_rate, total), gain_lr)
    dt = prob.base.geometry.radius.dtype
    names = constraint_names(prob)
    state = _init_state(params0, lam0, mu0, dt, len(names))
    hist = {k: [] for k in ("objective", "objective_db", "merit", "worst_constraint", "step_scale",
                            "mu", *names)}
    bar = Progress(total + lbfgs_steps, "optimize", enabled=not quiet)
    params = params0
    outers_run, stopped, continued = 0, False, None
    if n_inner > 0:
        run_outer = jax.jit(lambda st, lim, upd: _outer_iteration(step, st, lim, n_inner, mu_max, upd))
        best = None
        prev_db = math.inf
        for o in range(outer):
            mu_now = float(state["mu"])
            state, best, h = run_outer(state, limits, jnp.asarray(o < outer - 1))
            val, J, g, _finite, scale = (np.asarray(x) for x in h)
            for i in range(n_inner):
                _record(hist, val[i], J[i], g[i], scale[i], mu_now, names)
            worst = int(np.argmax(g[-1]))
            bar.update((o + 1) * n_inner, f"obj {hist['objective_db'][-1]:7.2f} dB  worst "
                                          f"{names[worst]} {g[-1][worst]:+.3f}  mu {mu_now:.0f}",
                       force=True)
            outers_run = o + 1
            # stopping rule: the subproblem's best iterate is feasible and improved the
            # objective by less than stop_tol_db over the previous subproblem's best
            b_found, b_flag, _bv, _bp, b_J, _bg = best
            b_db = 10 * math.log10(float(b_J)) if bool(b_found) and float(b_J) > 0 else math.inf
            if (stop_tol_db is not None and o + 1 >= min_outer and bool(b_found) and int(b_flag) == 0
                    and prev_db - b_db < stop_tol_db):
                stopped = o + 1 < outer  # the rule fired before the last subproblem
                break
            prev_db = b_db if math.isfinite(b_db) else prev_db
        params = _select(state, best)
        if continue_fraction > 0:
            # the convergence check: the same run continued for continue_fraction more of
            # the steps taken (whole subproblems), from where it stopped; its own result
            # is returned beside the run's, which it does not replace
            n_more = max(1, math.ceil(continue_fraction * outers_run))
            st_c, best_c = state, best
            for _ in range(n_more):
                st_c, best_c, _h = run_outer(st_c, limits, jnp.asarray(True))
            continued = dict(params=_select(st_c, best_c), steps=n_more * n_inner)
    lam, mu = np.asarray(state["lam"]), float(state["mu"])
    if lbfgs_steps > 0:
        params = _lbfgs_polish(prob, limits, params, lam, mu, lbfgs_steps, bar, hist, total)
    bar.close()
    design = to_design(params, prob.base)
    return OptResult(params=params, params0=params0, design=design, design0=to_design(params0, prob.base),
                     K=gains_of(params), K0=gains_of(params0), lam=lam, mu=mu, history=hist,
                     wall_time_s=time.perf_counter() - t0, outer_run=outers_run, stopped_early=stopped,
                     continued=continued)


def _record(hist, val, J, g, scale, mu, names=CONSTRAINT_NAMES):
    J = float(J)
    g = np.asarray(g)
    hist["objective"].append(J)
    hist["objective_db"].append(10 * math.log10(J) if J > 0 and math.isfinite(J) else float("nan"))
    hist["merit"].append(float(val))
    hist["worst_constraint"].append(float(np.max(g)))
    hist["step_scale"].append(float(scale))
    hist["mu"].append(mu)
    for k, v in zip(names, g, strict=True):
        hist[k].append(float(v))


def _lbfgs_polish(prob, limits, params, lam, mu, n, bar, hist, it0):
    dt = prob.base.geometry.radius.dtype
    lam_j, mu_j = jnp.asarray(lam, dtype=dt), jnp.asarray(mu, dtype=dt)

    def fn(p):
        return merit(p, lam_j, mu_j, prob, limits)[0]

    opt = optax.lbfgs(linesearch=optax.scale_by_backtracking_linesearch(max_backtracking_steps=12,
                                                                        store_grad=True))

    @jax.jit
    def lb_step(p, st):
        val, g = optax.value_and_grad_from_state(fn)(p, state=st)
        upd, st = opt.update(g, st, p, value=val, grad=g, value_fn=fn)
        return optax.apply_updates(p, upd), st, val

    def full(p):
        J, g, _ = _evaluate_params_jit(p, prob, limits)
        J, g = float(J), np.asarray(g)
        pen = 0.5 * mu * (np.maximum(0.0, g + lam / mu) ** 2 - (lam / mu) ** 2)
        v = math.log(J) + float(np.sum(pen)) if (math.isfinite(J) and J > 0) else math.inf
        return v, J, g

    v0, _J0, g0 = full(params)
    best, best_v = params, float(v0)
    best_g = np.asarray(g0)
    st = opt.init(params)
    p = params
    for k in range(n):
        p_new, st, _val = lb_step(p, st)
        if not bool(tree_all_finite(p_new)):
            break
        p = p_new
        v, J, g = full(p)
        _record(hist, v, J, g, 1.0, mu, constraint_names(prob))
        feas_ok = max(float(np.max(g)), 0.0) <= max(float(np.max(best_g)), 0.0) + 1e-4
        if math.isfinite(float(v)) and float(v) < best_v and feas_ok:
            best, best_v, best_g = p, float(v), g
        bar.update(it0 + k + 1, f"L-BFGS merit {float(v):.4f}", force=True)
    return best


def run_al(prob: OptimisationProblem, params0: Params, limits: Limits, *, steps: int = 60, outer: int = 3,
           learning_rate: float = 0.03, gain_lr: float = 3.0, mu0: float = 10.0, mu_max: float = 1e4,
           lam0=None):
    """The same algorithm as :func:`optimize` (no progress bar, no L-BFGS) as one pure JAX function.

    Usable under ``jit``, ``vmap`` and ``lax.map`` over ``limits`` (the Pareto study).

    Returns:
        ``(params, J, g)`` of the selected iterate (module docstring).
    """
    check_problem(prob)
    n_inner = max(steps // outer, 1)
    step = make_step(prob, _schedule(learning_rate, n_inner * outer), gain_lr)
    dt = prob.base.geometry.radius.dtype
    state = _init_state(params0, lam0, mu0, dt, len(constraint_names(prob)))

    def body(st, o):
        st, best, _ = _outer_iteration(step, st, limits, n_inner, mu_max, o < outer - 1)
        return st, best

    state, bests = jax.lax.scan(body, state, jnp.arange(outer))
    last = jax.tree_util.tree_map(lambda x: x[-1], bests)
    params = _select(state, last)
    J, g, _ = evaluate_params(params, prob, limits)
    return params, J, g


def stack_limits(limits: Limits, field: str, values, scale_field: bool = False) -> Limits:
    """``limits`` stacked ``len(values)`` times with ``field`` set to ``values``.

    ``scale_field`` (only with ``field == "voltage"``): the PZT field limit is scaled by
    the same factor as the voltage limit, so that a higher voltage level is not simply
    capped by ``field * h_p`` (0.3 kV/mm x 2 mm = 60 V at the thickest layer allowed).
    """
    n = len(values)
    d = {f.name: None if getattr(limits, f.name) is None else jnp.broadcast_to(getattr(limits, f.name), (n,))
         for f in dataclasses.fields(limits)}
    v = jnp.asarray(np.asarray(values, dtype=np.float64), dtype=limits.voltage.dtype)
    d[field] = v
    if scale_field:
        if field != "voltage":
            raise ConfigError(f"scale_field applies to the voltage level only, got field={field!r}")
        d["field"] = limits.field * v / limits.voltage
    return type(limits)(**d)


PARETO_BATCHING = ("vmap", "lax_map", "loop")


def pareto(prob: OptimisationProblem, params0: Params, limits: Limits, field: str, values, *, steps: int = 60,
           outer: int = 3, learning_rate: float = 0.03, gain_lr: float = 3.0, lam0=None, mu0: float = 10.0,
           batch: str = "loop", quiet: bool = True, scale_field: bool = False):
    """Optimise at each level ``values`` of one constraint (``Limits`` field ``field``).

    Every point starts from ``params0`` (warm start, e.g. the main optimum) and runs
    :func:`run_al`.  ``batch``: ``"vmap"`` (one program over all levels), ``"lax_map"``
    or ``"loop"`` (one jitted run per level).

    Returns:
        list of ``(value, params, J, g)``.
    """
    def one(lim):
        return run_al(prob, params0, lim, steps=steps, outer=outer, learning_rate=learning_rate,
                      gain_lr=gain_lr, lam0=lam0, mu0=mu0)

    if batch not in PARETO_BATCHING:
        raise ConfigError(f"batch must be one of {PARETO_BATCHING}, got {batch!r}")
    stacked = stack_limits(limits, field, values, scale_field)
    if batch in ("vmap", "lax_map"):
        if batch == "vmap":
            res = jax.jit(jax.vmap(one))(stacked)
        else:
            res = jax.jit(lambda s: jax.lax.map(one, s))(stacked)
        return [(float(v), jax.tree_util.tree_map(lambda x, i=i: x[i], res[0]), res[1][i], res[2][i])
                for i, v in enumerate(values)]
    run = jax.jit(one)
    out = []
    bar = Progress(len(values), f"pareto {field}", enabled=not quiet)
    for i, v in enumerate(values):
        lim = jax.tree_util.tree_map(lambda x, i=i: x[i], stacked)
        p, J, g = run(lim)
        out.append((float(v), p, J, g))
        bar.update(i + 1, f"{field} = {v:g}: J = {float(J):.4g}", force=True)
    bar.close()
    return out
