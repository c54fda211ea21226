"""Structured multi-model H2 synthesis: a fixed-order discrete compensator refined by gradient.

docs/synthesis.md has the method and the measured results.  Conventions:

* **Compensator** (:class:`StructuredParams`), time-invariant at the fast rate, in one of two
  forms (:attr:`StructuredSettings.form`):

  - ``"proper"`` (the default): the compensator **as it runs**, strictly proper,
    ``xc_{j+1} = Ac xc_j + Bc y_j``, ``v_j = Cc xc_j`` (``Dc = 0``, not a design variable): one
    fast step of the computation delay is its own, the other ``delay - 1`` a shift register.
    Every state is free, the delay line included.
  - ``"register"``: undelayed, ``v_j = Cc xc_j + Dc y_j``, followed by a fixed shift register
    of ``delay`` fast steps (:func:`~jaxplat.control.compensator.delay_compensator`).

  The start (:func:`params_from_compensator`) is the robust H2 LQG
  (:func:`jaxplat.control.synthesis.lqg_compensator`), optionally reduced by
  :func:`~jaxplat.control.synthesis.balanced_truncation`: in the proper form the start's own
  delayed realisation (``nc + m`` states).  :func:`to_compensator` gives back, in both forms,
  the undelayed compensator that ``delay_compensator(result, delay)`` runs exactly
  (:func:`running_compensator`: the proper form's minimal realisation).
* **Design loops** (:class:`~jaxplat.control.design_loops.DesignLoop`, built in
  :mod:`jaxplat.control.design_loops`): the sampled plant (a
  :class:`~jaxplat.control.sampling.FastSystem` with the shaped disturbance) in its
  balanced modal coordinates, with the open-loop RMS of ``z``; a leading axis stacks
  several platforms (nominal first, then e.g. scattered samples; same state count).
* **Model set** (:class:`StructuredSettings`): every platform at every gain scale of
  ``(1,) + scales`` (the compensator's output scaled, all channels at once) and at 1x with
  ``extra_delay`` more fast steps of delay (a longer register); the loops at ``check_scales``
  are checked, not optimised (:func:`check_decay`: the returned iterate is the last one
  that decays faster than the floor there too).
* **Cost of one loop** (:func:`loop_terms`): the stationary covariance ``X = A X A^T + Q``
  of the one-step closed loop ``A`` on ``[x; xc; register]`` (``Q = blkdiag(Qd, 0, 0)``),
  solved with :func:`jaxplat.kernels.linalg.dlyap_spectral` (which gives the loop's
  eigenvalue moduli too).  ``J = pmax(base ratios) + rwa_weight pmax(RWA ratios) +
  u_weight mean(var_u) / (v_limit / 3)^2``, each ratio a closed- over open-loop variance and
  ``pmax(r) = (sum r_i^p)^(1/p)`` the smooth worst axis (``p = smooth_max_p``).
* **Objective** (:func:`objective`): ``J_nom / J_nom0 + model_weight sum_k J_k / J_k0``
  (``0`` the start, ``k`` every other model), a barrier ``barrier_weight sum b(sigma_i /
  barrier_decay)`` with ``b(x) = -ln x + x - 1`` for ``x < 1`` on every decay rate
  ``sigma_i = -ln|lambda_i| / Delta`` of every model's loop, and the voltage limit as the
  penalty ``voltage_weight max(0, (3 sigma_u / v_limit)^2 - 1)^2`` on the nominal loop's
  smooth worst channel.  A point where any loop decays slower than ``decay_floor`` is
  ``+inf``: the optimiser rejects it.
* **Optimiser** (:func:`synthesize`): L-BFGS (``optax.lbfgs``, backtracking line search,
  the same construction as :mod:`jaxplat.optim.solver`'s polish) on the matrices in units
  of ``1 / rms`` of their starting gradients, one jitted step per iteration driven from
  Python (a step count and a wall-time budget, counted from the start, compilation
  included); a step that reaches a non-finite objective is rejected and the memory reset.

Everything numerical is pure JAX (``jit``/``grad``/``vmap``); float64 is the caller's switch.
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
import optax.tree_utils as otu

from ..errors import DesignError
from ..kernels.linalg import dlyap_spectral
from .compensator import Compensator, delay_compensator
from .design_loops import DesignLoop
from .synthesis import DECAY_RATE_MIN

__all__ = ["FORMS", "StructuredParams", "StructuredSettings", "params_from_compensator", "to_compensator", "running_compensator", "register_steps", "loop_matrices", "loop_terms", "loop_cost", "decay_barrier", "check_decay", "feasibility", "model_terms",
           "objective",
           "synthesize"]


#: Forms of the design variables (module docstring).
FORMS = ("proper", "register")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class StructuredParams:
    """A time-invariant compensator in one of :data:`FORMS` (module docstring; ``Dc`` is zero
    and frozen in the proper form).

    Attributes:
        Ac: (nc, nc);  Bc: (nc, p) (per sensor V);  Cc: (m, nc) (V);  Dc: (m, p) (V/V).
    """

    Ac: jax.Array
    Bc: jax.Array
    Cc: jax.Array
    Dc: jax.Array


@dataclasses.dataclass(frozen=True)
class StructuredSettings:
    """Settings of the structured synthesis (module docstring); static (hashable).

    Attributes:
        steps: most L-BFGS iterations; max_seconds: wall-time budget, s (compilation included).
        form: one of :data:`FORMS`.
        delay: computation delay, fast steps (>= 1 in the proper form, whose compensator
            carries one of them).
        scales: off-nominal gain scales of the model set (the nominal 1 is always in).
        extra_delay: fast steps of extra delay of the delay model (0: no delay model).
        check_scales: gain scales checked, not optimised: every ``check_every`` iterations
            (and at the end) each platform's loop at these scales must decay faster than
            ``decay_floor``; the result is the last iterate that passed (between the model
            set's scales a loop can go unstable while every model stays stable).
        check_every: iterations between those checks.
        model_weight: weight of each off-nominal model's normalised cost.
        decay_floor: slowest decay rate allowed on any model's loop, 1/s (hard).
        barrier_decay: decay rate below which the barrier acts, 1/s (> decay_floor).
        barrier_weight: weight of the barrier.
        smooth_max_p: exponent of the smooth worst axis (1: the sum over the axes).
        rwa_weight: weight of the RWA term relative to the base-force term.
        u_weight: weight of the mean voltage variance over ``(v_limit / 3)^2``.
        v_limit: 3-sigma voltage limit, V; voltage_weight: its penalty.
        memory: L-BFGS memory.
    """

    steps: int = 1000
    max_seconds: float = 900.0
    form: str = "proper"
    delay: int = 1
    scales: tuple = (0.5, 0.71, 1.41, 2.0)
    extra_delay: int = 1
    check_scales: tuple = (0.667, 0.8, 1.25, 1.5)
    check_every: int = 10
    model_weight: float = 0.03
    decay_floor: float = DECAY_RATE_MIN
    barrier_decay: float = 8.0
    barrier_weight: float = 1e-2
    smooth_max_p: float = 1.0
    rwa_weight: float = 0.3
    u_weight: float = 1e-3
    v_limit: float = 50.0
    voltage_weight: float = 10.0
    memory: int = 20

    def __post_init__(self):
        if not 0.0 < self.decay_floor < self.barrier_decay:
            raise DesignError(f"need 0 < decay_floor < barrier_decay, got {self.decay_floor}, {self.barrier_decay}")
        if int(self.check_every) < 1:
            raise DesignError(f"check_every must be >= 1, got {self.check_every}")
        if any(not float(k) > 0 for k in tuple(self.scales) + tuple(self.check_scales)) or min(self.extra_delay, self.delay) < 0 or self.v_limit <= 0:
            raise DesignError("scales must be > 0, delay >= 0, extra_delay >= 0 and v_limit > 0")
        if self.form not in FORMS:
            raise DesignError(f"form must be one of {FORMS}, got {self.form!r}")
        if self.form == "proper" and self.delay < 1:
            raise DesignError(f"the proper form carries one step of delay itself: delay must be >= 1, got {self.delay}")
        if not self.smooth_max_p >= 1.0:
            raise DesignError(f"smooth_max_p must be >= 1, got {self.smooth_max_p}")


def register_steps(st: StructuredSettings) -> int:
    """Fast steps of the shift register after the compensator of the nominal model:
    ``delay`` (register form) or ``delay - 1`` (proper form)."""
    return int(st.delay) - (1 if st.form == "proper" else 0)


def params_from_compensator(comp: Compensator, form: str = "register") -> StructuredParams:
    """The design variables of an undelayed time-invariant ``comp`` (its first copy): its
    matrices (``"register"``) or those of its one-step-delayed realisation ``nc + m`` states,
    ``Dc = 0`` (``"proper"``).

    Raises:
        DesignError: a periodic compensator, or an unknown form.
    """
    if form not in FORMS:
        raise DesignError(f"form must be one of {FORMS}, got {form!r}")
    if np.asarray(comp.Ac).shape[0] > 1 and not all(np.allclose(np.asarray(x), np.asarray(x)[:1])
                                                    for x in (comp.Ac, comp.Bc, comp.Cc, comp.Dc)):
        raise DesignError("params_from_compensator: the compensator is periodic (needs the same matrices for every l)")
    c = delay_compensator(comp, 1) if form == "proper" else comp
    return StructuredParams(Ac=jnp.asarray(c.Ac[0]), Bc=jnp.asarray(c.Bc[0]), Cc=jnp.asarray(c.Cc[0]),
                            Dc=jnp.asarray(c.Dc[0]))


def _repeat(params: StructuredParams, N: int, tau) -> Compensator:
    def rep(x):
        return jnp.broadcast_to(x, (int(N),) + x.shape)

    return Compensator(Ac=rep(params.Ac), Bc=rep(params.Bc), Cc=rep(params.Cc), Dc=rep(params.Dc),
                       tau=jnp.asarray(tau, params.Ac.dtype))


def to_compensator(params: StructuredParams, N: int, tau, form: str = "register") -> Compensator:
    """The undelayed :class:`~jaxplat.control.compensator.Compensator` (``N`` equal copies) that
    ``delay_compensator(result, delay)`` runs exactly.

    In the proper form that is ``(Ac, Bc, Cc Ac, Cc Bc)``: its output one step later is
    ``Cc Ac xc_j + Cc Bc y_j = Cc xc_{j+1}``, the proper compensator's.  Delayed, that
    realisation carries ``m`` redundant states (closed-loop poles at 0, d = Cc xc):
    :func:`running_compensator` is the minimal one.
    """
    if form == "proper":
        params = StructuredParams(Ac=params.Ac, Bc=params.Bc, Cc=params.Cc @ params.Ac, Dc=params.Cc @ params.Bc)
    return _repeat(params, N, tau)


def running_compensator(params: StructuredParams, N: int, tau, delay: int, form: str = "register") -> Compensator:
    """The compensator as it runs, ``delay`` fast steps of computation delay inside (``Dc = 0``),
    minimal in the proper form (``nc + m (delay - 1)`` states)."""
    if form == "proper":
        return delay_compensator(_repeat(params, N, tau), int(delay) - 1)
    return delay_compensator(_repeat(params, N, tau), int(delay))


def loop_matrices(loop: DesignLoop, params: StructuredParams, scale, steps: int):
    """``(A, Q, gz, gu)`` of one loop: gain ``scale``, a register of ``steps`` fast steps (static).

    ``A (nt, nt)`` the one-step closed loop on ``[x; xc; d^1 .. d^steps]`` (``d^1_{j+1} =
    scale (Cc xc_j + Dc y_j)``, ``d^{i+1}_{j+1} = d^i_j``, ``u_j = d^steps_j``; without a
    register ``u_j = scale (Cc xc_j + Dc y_j)``), ``Q`` its noise, ``gz (r, nt)`` and
    ``gu (m, nt)`` the rows of ``z`` and of the applied voltage.
    """
    ac, bc, cc, dc = params.Ac, params.Bc, params.Cc * scale, params.Dc * scale
    c = loop.c
    n, nc, m = loop.phi.shape[0], ac.shape[0], cc.shape[0]
    dt = ac.dtype
    nd = m * int(steps)
    nt = n + nc + nd
    a = jnp.zeros((nt, nt), dt).at[:n, :n].set(loop.phi).at[n:n + nc, :n].set(bc @ c).at[n:n + nc, n:n + nc].set(ac)
    if steps:
        a = a.at[n + nc:n + nc + m, :n].set(dc @ c).at[n + nc:n + nc + m, n:n + nc].set(cc)
        a = a.at[n + nc:, n + nc:].add(jnp.asarray(np.eye(nd, k=-m), dt))
        gu = jnp.zeros((m, nt), dt).at[:, nt - m:].set(jnp.eye(m, dtype=dt))
    else:
        gu = jnp.concatenate([dc @ c, cc, jnp.zeros((m, 0), dt)], axis=1)
    a = a.at[:n].add(loop.gam @ gu)
    q = jnp.zeros((nt, nt), dt).at[:n, :n].set(loop.qd)
    gz = jnp.concatenate([loop.cz, jnp.zeros((loop.cz.shape[0], nt - n), dt)], axis=1) + loop.dzu @ gu
    return a, q, gz, gu


def loop_terms(loop: DesignLoop, params: StructuredParams, scale, steps: int):
    """``(var_z (r,), var_u (m,), sigma (nt,))`` of one loop: the stationary variances of ``z``
    and of the applied voltages, and the decay rates ``-ln|lambda_i(A)| / Delta`` (1/s).
    ``var_z`` is non-finite when the loop is unstable."""
    a, q, gz, gu = loop_matrices(loop, params, scale, steps)
    x, logmod = dlyap_spectral(a, q)
    var_z = jnp.einsum("ri,ij,rj->r", gz, x, gz)
    var_u = jnp.einsum("ri,ij,rj->r", gu, x, gu)
    return var_z, var_u, -logmod / loop.delta


def _pmax(r, p):
    """Smooth maximum ``(sum r_i^p)^(1/p)`` of positive ``r`` (scaled by its max for range)."""
    s = jax.lax.stop_gradient(jnp.max(r))
    s = jnp.where(s > 0, s, 1.0)
    return s * jnp.sum((r / s) ** p) ** (1.0 / p)


def loop_cost(var_z, var_u, z_open, st: StructuredSettings):
    """``J`` of one loop from its variances (module docstring; ``z`` = sensors p, RWA 3, base 3)."""
    p = var_z.shape[0] - 6
    ratio = var_z / z_open**2
    vu = (st.v_limit / 3.0) ** 2
    return (_pmax(ratio[p + 3:p + 6], st.smooth_max_p) + st.rwa_weight * _pmax(ratio[p:p + 3], st.smooth_max_p)
            + st.u_weight * jnp.mean(var_u) / vu)


def model_terms(params: StructuredParams, loops: DesignLoop, st: StructuredSettings):
    """Every model's cost and decay rates.

    Returns:
        dict ``J`` (P, 1 + S) at the scales ``(1,) + st.scales`` and ``J_delay`` (P,) (zeros when
        ``extra_delay = 0``), ``sigma`` / ``sigma_delay`` the decay rates (same leading axes),
        ``var_z`` / ``var_u`` of the nominal loop (platform 0, 1x), ``finite`` (every X finite).
    """
    dt = params.Ac.dtype
    scales = jnp.asarray((1.0,) + tuple(float(k) for k in st.scales), dt)
    steps = register_steps(st)

    def per_platform(lp):
        vz, vu, sg = jax.vmap(lambda k: loop_terms(lp, params, k, steps))(scales)
        j = jax.vmap(lambda a, b: loop_cost(a, b, lp.z_open, st))(vz, vu)
        if st.extra_delay:
            vzd, vud, sgd = loop_terms(lp, params, jnp.asarray(1.0, dt), steps + int(st.extra_delay))
            jd = loop_cost(vzd, vud, lp.z_open, st)
        else:
            vzd, sgd, jd = vz[0], jnp.zeros((0,), dt), jnp.zeros((), dt)
        return dict(J=j, J_delay=jd, sigma=sg, sigma_delay=sgd, var_z=vz[0], var_u=vu[0],
                    finite=jnp.all(jnp.isfinite(vz)) & jnp.all(jnp.isfinite(vzd)))

    out = jax.vmap(per_platform)(loops)
    out["var_z"], out["var_u"] = out["var_z"][0], out["var_u"][0]
    out["finite"] = jnp.all(out["finite"])
    return out


def check_decay(params: StructuredParams, loops: DesignLoop, st: StructuredSettings):
    """Slowest decay rate (1/s) over every platform's loop at ``st.check_scales`` (eigenvalues
    only; ``inf`` without check scales)."""
    if not st.check_scales:
        return jnp.asarray(jnp.inf, params.Ac.dtype)
    scales = jnp.asarray(tuple(float(k) for k in st.check_scales), params.Ac.dtype)
    steps = register_steps(st)

    def one(lp, k):
        a = loop_matrices(lp, params, k, steps)[0]
        return jnp.min(-jnp.log(jnp.abs(jnp.linalg.eigvals(a))) / lp.delta)

    return jnp.min(jax.vmap(lambda lp: jax.vmap(lambda k: one(lp, k))(scales))(loops))


def feasibility(params: StructuredParams, loops: DesignLoop, st: StructuredSettings):
    """``(value, decay_min)`` of the phase I of :func:`synthesize`: ``value = sum_i max(0, 1 -
    sigma_i / barrier_decay)^2`` over every eigenvalue of every loop of the model set and of the
    check scales (0 once each decays faster than ``barrier_decay``; finite on unstable loops, where
    the H2 objective is not), ``decay_min`` their slowest decay rate (1/s)."""
    dt = params.Ac.dtype
    scales = jnp.asarray((1.0,) + tuple(float(k) for k in tuple(st.scales) + tuple(st.check_scales)), dt)
    steps = register_steps(st)

    def sig(lp, k, n_reg):
        lam = jnp.linalg.eigvals(loop_matrices(lp, params, k, n_reg)[0])
        mod = jnp.abs(jnp.where(lam == 0, 1.0, lam))  # an exact 0 (a register) decays at once
        return jnp.where(lam == 0, jnp.inf, -jnp.log(mod) / lp.delta)

    def per_platform(lp):
        s_ = jnp.ravel(jax.vmap(lambda k: sig(lp, k, steps))(scales))
        if st.extra_delay:
            s_ = jnp.concatenate([s_, sig(lp, jnp.asarray(1.0, dt), steps + int(st.extra_delay))])
        return s_

    sigma = jnp.ravel(jax.vmap(per_platform)(loops))
    x = jnp.where(jnp.isfinite(sigma), sigma, st.barrier_decay) / st.barrier_decay
    return jnp.sum(jnp.maximum(0.0, 1.0 - x) ** 2), jnp.min(sigma)


def decay_barrier(sigma, st: StructuredSettings):
    """``sum_i b(sigma_i / barrier_decay)``, ``b(x) = -ln x + x - 1`` for ``x < 1`` (0 above), unweighted."""
    x = sigma / st.barrier_decay
    act = x < 1.0
    xs = jnp.where(act, jnp.maximum(x, 1e-300), 1.0)
    return jnp.sum(jnp.where(act, -jnp.log(xs) + xs - 1.0, 0.0))


def objective(params: StructuredParams, loops: DesignLoop, st: StructuredSettings, j0):
    """``(value, aux)`` of the structured synthesis (module docstring).

    Args:
        params: :class:`StructuredParams`; loops: :class:`DesignLoop` stack (P platforms,
            nominal first); st: :class:`StructuredSettings`; j0: dict ``J`` (P, 1 + S) and
            ``J_delay`` (P,) of the start (normalisers; :func:`model_terms` of the start).

    Returns:
        ``value`` (``+inf`` below the decay floor or on an unstable loop) and aux dict
        ``J_nom`` (normalised nominal cost), ``barrier``, ``voltage_3sigma_v`` (nominal, worst
        channel), ``decay_min`` (1/s, every model), ``terms`` (:func:`model_terms`).
    """
    t = model_terms(params, loops, st)
    jn = t["J"] / j0["J"]
    jd = t["J_delay"] / j0["J_delay"] if st.extra_delay else jnp.zeros((0,), params.Ac.dtype)
    nominal = jn[0, 0]
    others = jnp.sum(jn) - nominal + jnp.sum(jd)
    sig = jnp.concatenate([jnp.ravel(t["sigma"]), jnp.ravel(t["sigma_delay"])])
    decay_min = jnp.min(sig)
    bar = decay_barrier(sig, st)
    vu = (st.v_limit / 3.0) ** 2
    u_ratio = _pmax(t["var_u"] / vu, st.smooth_max_p)
    pen = st.voltage_weight * jnp.maximum(0.0, u_ratio - 1.0) ** 2
    val = nominal + st.model_weight * others + st.barrier_weight * bar + pen
    ok = t["finite"] & (decay_min > st.decay_floor) & jnp.isfinite(val)
    val = jnp.where(ok, val, jnp.inf)
    v3 = 3.0 * jnp.sqrt(jnp.max(jnp.maximum(t["var_u"], 0.0)))
    return val, dict(J_nom=nominal, barrier=bar, voltage_3sigma_v=v3, decay_min=decay_min, terms=t)


def _lbfgs(st: StructuredSettings):
    """The L-BFGS of both phases: backtracking line search halving up to 30 times."""
    return optax.lbfgs(memory_size=int(st.memory), linesearch=optax.scale_by_backtracking_linesearch(
        max_backtracking_steps=30, decrease_factor=0.5, store_grad=True))


def _lbfgs_step(opt, value):
    """One jitted L-BFGS step on ``value(th, *args)`` (scalar): ``step(th, state, *args)``."""
    @jax.jit
    def step(th, state, *args):
        def fn(t):
            return value(t, *args)

        val, g = optax.value_and_grad_from_state(fn)(th, state=state)
        upd, state = opt.update(g, state, th, value=val, grad=g, value_fn=fn)
        return optax.apply_updates(th, upd), state

    return step


def _scaled(params, sc):
    """``params`` in units ``sc`` (0 where a unit is 0: a frozen entry)."""
    return jax.tree_util.tree_map(lambda x, s: jnp.where(s == 0, 0.0, x / jnp.where(s == 0, 1.0, s)), params, sc)


def _unscaled(th, sc):
    return jax.tree_util.tree_map(lambda t, s: t * s, th, sc)


def _units(g0: StructuredParams, form: str):
    """Units of the design variables: each matrix's in ``1 / rms`` of its starting gradient.

    The loops are stiff in ``Ac`` (its lightly damped poles lie within ``1e-4`` of the unit
    circle at the fast rate) and soft in ``Cc``: measured on the default plant, the gradient's
    largest entries were 930 in ``Ac``, 2.4 in ``Bc`` and 0.17 in ``Cc`` per unit of each
    matrix's largest entry (the strictly proper form).  Equal gradient RMS per matrix is the
    diagonal preconditioning L-BFGS starts from."""
    def unit(g):
        r = jnp.sqrt(jnp.mean(g * g))
        return jnp.where(jnp.isfinite(r) & (r > 0), 1.0 / r, 1.0)

    sc = jax.tree_util.tree_map(unit, g0)
    # the proper form's Dc stays 0 (the computation delay): a unit of 0 freezes it
    return dataclasses.replace(sc, Dc=jnp.zeros_like(sc.Dc)) if form == "proper" else sc


def _phase1(params0, loops, st, t_start, log):
    """Phase I: L-BFGS on :func:`feasibility` from ``params0`` until every loop of the model set and
    of the check scales decays faster than ``(decay_floor + barrier_decay) / 2``, or a quarter of
    the budget (steps and seconds) is spent.  Returns ``(params, report)``."""
    def fz(th, sc):
        return feasibility(_unscaled(th, sc), loops, st)

    sc = _units(jax.grad(lambda p: feasibility(p, loops, st)[0])(params0), st.form)
    th = _scaled(params0, sc)
    target = 0.5 * (st.decay_floor + st.barrier_decay)
    opt = _lbfgs(st)
    step = _lbfgs_step(opt, lambda t, sc: fz(t, sc)[0])
    value = jax.jit(fz)
    v, dmin = (float(x) for x in value(th, sc))
    start = dict(value=v, decay_min=dmin)
    state, it = opt.init(th), 0
    t1 = t_log = time.perf_counter()
    for it in range(1, int(st.steps) // 4 + 1):
        if dmin >= target or time.perf_counter() - t_start > 0.25 * st.max_seconds:
            it -= 1
            break
        cand, state_c = step(th, state, sc)
        vc, dc = (float(x) for x in value(cand, sc))
        if math.isfinite(vc) and vc < v:
            th, state, v, dmin = cand, state_c, vc, dc
        else:
            state = opt.init(th)
        if log is not None and (it % 10 == 0 or it == 1 or time.perf_counter() - t_log >= 10.0):
            t_log = time.perf_counter()
            log("structured synthesis, phase I (every model decaying faster than %.3g 1/s): iteration %d, "
                "value %.4g, slowest decay %.3g 1/s", target, it, v, dmin)
    report = dict(iterations=it, seconds=time.perf_counter() - t1, target_decay=target, start=start,
                  result=dict(value=v, decay_min=dmin))
    return _unscaled(th, sc), report


def synthesize(params0: StructuredParams, loops: DesignLoop, st: StructuredSettings, *, log=None) -> dict:
    """Refine ``params0`` on the model set by L-BFGS (module docstring; concrete driver).

    Args:
        params0: the start (:func:`params_from_compensator`); it must give a finite objective.
        loops: :class:`DesignLoop` stack (nominal platform first); st: settings;
        log: optional ``log(fmt, *args)`` for progress.

    Returns:
        dict ``params`` (the best iterate that passed the check scales, at iteration
        ``checked_iteration``, its slowest decay there ``check_decay_min``), ``params0``, ``history`` (per iteration: ``value``
        and ``wall_s``, s since the start, compilation included), ``iterations``,
        ``rejected`` (steps rejected), ``wall_time_s`` and ``start`` / ``result`` (aux of the
        start and of the result: ``J_nom``, ``voltage_3sigma_v``, ``decay_min``).

    A start that decays slower than the floor on a model or a check scale (e.g. on a scattered
    platform) first goes through a phase I (:func:`feasibility`); ``phase1`` reports it (None
    when not needed).

    Raises:
        DesignError: the start is unstable on a model or below the decay floor (at a model or a
            check scale) after phase I.
    """
    t_start = time.perf_counter()
    if st.form == "proper" and float(jnp.max(jnp.abs(params0.Dc))) != 0.0:
        raise DesignError("synthesize: the proper form needs Dc = 0 (params_from_compensator(comp, 'proper'))")

    def obj(th, sc, j0):
        return objective(_unscaled(th, sc), loops, st, j0)

    # three compiled programs: the objective with its aux, its gradient, the L-BFGS step (the
    # units and the normalisers are arguments, so that none is compiled twice)
    ev = jax.jit(obj)
    grad = jax.jit(jax.grad(lambda th, sc, j0: obj(th, sc, j0)[0]))
    ones = jax.tree_util.tree_map(jnp.ones_like, jax.tree_util.tree_map(lambda x: x[0, 0], params0))
    dt = params0.Ac.dtype
    n_p = loops.phi.shape[0]
    unit_j = {"J": jnp.ones((n_p, 1 + len(st.scales)), dt), "J_delay": jnp.ones((n_p,), dt)}
    check = jax.jit(lambda th, sc: check_decay(_unscaled(th, sc), loops, st))

    def prepare(p):
        """The normalisers (the costs at ``p``), the units (its gradient's) and ``p`` in them."""
        _, aux = ev(p, ones, unit_j)
        j0 = {"J": aux["terms"]["J"], "J_delay": aux["terms"]["J_delay"]}
        sc = _units(grad(p, ones, j0), st.form)
        th0 = _scaled(p, sc)
        return j0, sc, th0, *ev(th0, sc, j0)

    j0, sc, th0, v0, aux0 = prepare(params0)
    phase1 = None
    if not (math.isfinite(float(v0)) and float(check(th0, sc)) > st.decay_floor):
        p1, phase1 = _phase1(params0, loops, st, t_start, log)
        j0, sc, th0, v0, aux0 = prepare(p1)
    if not math.isfinite(float(v0)):
        raise DesignError(f"synthesize: the start is not admissible (slowest decay {float(aux0['decay_min']):.4g} 1/s "
                          f"against the floor {st.decay_floor:g}, or an unstable model)"
                          + (f" after {phase1['iterations']} iterations of phase I" if phase1 else ""))
    opt = _lbfgs(st)
    step = _lbfgs_step(opt, lambda t, sc, j0: obj(t, sc, j0)[0])

    if not float(check(th0, sc)) > st.decay_floor:
        raise DesignError(f"synthesize: the start decays slower than the floor {st.decay_floor:g} 1/s at a check "
                          f"scale {st.check_scales}")
    th, state = th0, opt.init(th0)
    best, best_v = th0, float(v0)
    passed, passed_it = th0, 0  # the last iterate stable at the check scales
    hist = {k: [] for k in ("value", "wall_s")}
    rejected, it, fails = 0, 0, 0
    t_log = time.perf_counter()  # a progress line at least every 10 s
    for it in range(1, int(st.steps) + 1):
        cand, state_c = step(th, state, sc, j0)
        v = float(otu.tree_get(state_c, "value"))
        if math.isfinite(v) and v < best_v:
            th, state, best, best_v, fails = cand, state_c, cand, v, 0
        else:  # not admissible or not lower: stay, forget the curvature pairs, retry once
            rejected += 1
            fails += 1
            state = opt.init(th)
            if fails >= 2:
                break
        hist["value"].append(best_v)
        hist["wall_s"].append(time.perf_counter() - t_start)
        if it % int(st.check_every) == 0 and float(check(best, sc)) > st.decay_floor:
            passed, passed_it = best, it
        if log is not None and (it % 10 == 0 or it == 1 or time.perf_counter() - t_log >= 10.0):
            t_log = time.perf_counter()
            _v, aux = ev(th, sc, j0)
            log("structured synthesis: iteration %d, objective %.5f, nominal %.4f, %.2f V, slowest decay %.3g 1/s",
                it, best_v, float(aux["J_nom"]), float(aux["voltage_3sigma_v"]), float(aux["decay_min"]))
        if time.perf_counter() - t_start > st.max_seconds:
            break
    if passed_it != it and float(check(best, sc)) > st.decay_floor:
        passed, passed_it = best, it
    _v, aux_b = ev(passed, sc, j0)

    def brief(a):
        return {k: float(a[k]) for k in ("J_nom", "voltage_3sigma_v", "decay_min", "barrier")}

    return dict(params=_unscaled(passed, sc), params0=params0, history=hist, iterations=it, rejected=rejected,
                phase1=phase1,
                checked_iteration=passed_it, check_decay_min=float(check(passed, sc)),
                wall_time_s=time.perf_counter() - t_start, start=brief(aux0), result=brief(aux_b))
