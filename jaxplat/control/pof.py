"""Periodic output feedback (POF): lifted LQ cost, stability and design by gradient.

Paper Sec. 5.1, Eq. 49-55; docs/theory (POF); Werner & Furuta, "Periodic output
feedback".  Conventions (shared with :mod:`jaxplat.control.sampling`):

* The output is sampled at ``t = k tau``; on sub-interval ``l`` (``k tau + l Delta <=
  t < k tau + (l+1) Delta``, ``Delta = tau / N``) the actuators receive
  ``u(t) = K[l] @ y(k tau)`` (Eq. 49-52).  Gains ``K`` have shape ``(N, m, p)``
  (volts per sensor volt).
* Closed loop over one ``tau`` (Eq. 54):
  ``A_cl = Phi^N + sum_l Phi^{N-1-l} Gamma K[l] C = Phi_tau + Gamma_lift vec(K) C``.
* State feedback ``F`` follows python-control: ``u = -F x``, closed loop
  ``Phi - Gamma F``.
* The LQ cost is the *sampled* cost of Eq. 55: a sum over the fast (Delta) instants,
  ``sum_l x_l^T Q x_l + u_l^T R u_l`` (no ``Delta`` factor), plus the optional
  Werner-Furuta deviation term.

Everything here except :func:`design_pof`'s optional concrete checks is a pure JAX
function (jit/grad/vmap).  Enable float64 (the paper's weights ``Q = 1e12 I``,
``R = 0.5 I`` next to states of 1e-9 and ``B ~ 1e-4``; see :func:`design_pof` for how
the scales are handled).
"""

from __future__ import annotations

import dataclasses
import functools
import warnings

import jax
import jax.numpy as jnp
import optax

from jaxplat.control.lqr import dlqr, state_feedback_lqr
from jaxplat.control.sampling import SampledSystem, sample
from jaxplat.kernels.linalg import dlyap, spectral_radius
from jaxplat.kernels.numerics import accept_or_backtrack, ks_max, tree_select
from jaxplat.plant.statespace import Plant

from ..errors import ConfigError, DesignError

__all__ = [
    "closed_loop",
    "dlqr",
    "held_input_weights",
    "tau_state_feedback",
    "least_squares_gain",
    "pof_cost",
    "POFResult",
    "design_pof",
    "state_feedback_lqr",
    "dvf_gains",
    "DVFResult",
    "best_dvf_gain",
]


# ----------------------------------------------------------------------------- closed loop


@jax.jit
def closed_loop(sys: SampledSystem, K, C):
    """Closed-loop tau-system matrix of periodic output feedback (paper Eq. 54).

    Args:
        sys: :class:`~jaxplat.control.sampling.SampledSystem`.
        K: (N, m, p) gains, V/V; ``u = K[l] y(k tau)`` on sub-interval ``l``.
        C: (p, n) output matrix (sensor volts per state unit).

    Returns:
        ``A_cl = Phi_tau + Gamma_lift K_stack C``, (n, n), where ``K_stack`` is ``K``
        reshaped to (N m, p) (block ``l`` = ``K[l]``), so
        ``x((k+1) tau) = A_cl x(k tau)``.
    """
    N, m, p = K.shape
    return sys.Phi_tau + sys.Gamma_lift @ K.reshape(N * m, p) @ C


def held_input_weights(sys: SampledSystem, Q, R):
    """LQ weights of the tau system with ``u`` held over the whole period.

    If ``u`` is held over ``tau`` the fast-rate cost ``sum_{l<N} x_l^T Q x_l + u^T R u``
    of one period is exactly ``x^T Q_tau x + 2 x^T S_tau u + u^T R_tau u`` with
    ``x_l = Phi^l x + G_l u``, ``G_l = sum_{i<l} Phi^i Gamma``:
    ``Q_tau = sum Phi^l^T Q Phi^l``, ``S_tau = sum Phi^l^T Q G_l``,
    ``R_tau = N R + sum G_l^T Q G_l``.  This is how the paper's ``Q, R`` are "scaled"
    for the reference state feedback of the tau system.

    Returns:
        ``(Q_tau, R_tau, S_tau)``: (n, n), (m, m), (n, m).
    """
    n, m = sys.Gamma.shape
    dtype = sys.Phi.dtype

    def body(carry, _):
        pw, g, qt, rt, st = carry
        qt = qt + pw.T @ Q @ pw
        st = st + pw.T @ Q @ g
        rt = rt + R + g.T @ Q @ g
        return (sys.Phi @ pw, sys.Phi @ g + sys.Gamma, qt, rt, st), None

    init = (
        jnp.eye(n, dtype=dtype),
        jnp.zeros((n, m), dtype=dtype),
        jnp.zeros((n, n), dtype=dtype),
        jnp.zeros((m, m), dtype=dtype),
        jnp.zeros((n, m), dtype=dtype),
    )
    (_, _, qt, rt, st), _ = jax.lax.scan(body, init, None, length=sys.N)
    return 0.5 * (qt + qt.T), 0.5 * (rt + rt.T), st


@jax.jit
def tau_state_feedback(sys: SampledSystem, Q, R):
    """Reference state feedback of the tau system (input held over tau), ``u = -F x``.

    DLQR of ``(Phi_tau, Gamma_tau)`` with the exactly lifted weights of
    :func:`held_input_weights`.

    Returns:
        ``(F, P)``: (m, n) gain, closed loop ``Phi_tau - Gamma_tau F``; (n, n) DARE solution.
    """
    qt, rt, st = held_input_weights(sys, Q, R)
    return dlqr(sys.Phi_tau, sys.Gamma_tau, qt, rt, st)


@jax.jit
def least_squares_gain(sys: SampledSystem, F, C):
    """Least-squares POF gain that mimics the state feedback ``u = -F x`` (held over tau).

    Minimises ``|| Gamma_lift K_stack C + Gamma_tau F ||_F``, i.e. makes
    ``A_cl = Phi_tau + Gamma_lift K C`` as close as possible to ``Phi_tau - Gamma_tau F``:
    ``K_stack = -pinv(Gamma_lift) Gamma_tau F pinv(C)`` (exact when ``rank C = n`` and
    ``Gamma_lift`` has full row rank; Werner & Furuta).

    Args:
        sys: sampled system.
        F: (m, n) state-feedback gain (``u = -F x``).
        C: (p, n) output matrix.

    Returns:
        K0, (N, m, p).
    """
    n, m = sys.Gamma.shape
    p = C.shape[0]
    k_stack = -jnp.linalg.pinv(sys.Gamma_lift) @ sys.Gamma_tau @ F @ jnp.linalg.pinv(C)
    return k_stack.reshape(sys.N, m, p)


# ----------------------------------------------------------------------------- cost


def _period_weight(K, sys: SampledSystem, C, Q, R, F, P_dev):
    """(A_cl, W): closed loop and the one-period weight of Eq. 55."""
    n = sys.Phi.shape[0]
    dtype = jnp.result_type(sys.Phi, K, C, Q, R)

    def body(carry, kl):
        M, W = carry
        kc = kl @ C  # u_l = kl C x_0
        W = W + M.T @ Q @ M + kc.T @ R @ kc
        M = sys.Phi @ M + sys.Gamma @ kc
        return (M, W), None

    init = (jnp.eye(n, dtype=dtype), jnp.zeros((n, n), dtype=dtype))
    (a_cl, W), _ = jax.lax.scan(body, init, K)
    if P_dev is not None:
        if F is None:
            raise ConfigError("the deviation term (P_dev) needs the state feedback F")
        D = a_cl - (sys.Phi_tau - sys.Gamma_tau @ F)  # = Gamma_lift K C + Gamma_tau F
        W = W + D.T @ P_dev @ D
    return a_cl, 0.5 * (W + W.T)


@jax.jit
def pof_cost(K, sys: SampledSystem, C, Q, R, F=None, P_dev=None, X0=None):
    """Lifted LQ cost of periodic output feedback (paper Eq. 55).

    With ``M_0 = I``, ``M_{l+1} = Phi M_l + Gamma K_l C`` (so ``x_{kN+l} = M_l x_{kN}``,
    ``u_{kN+l} = K_l C x_{kN}``, and ``M_N = A_cl``), the cost of one period is
    ``x_{kN}^T W x_{kN}`` with

        W = sum_{l<N} (M_l^T Q M_l + C^T K_l^T R K_l C) + D^T P_dev D,

    where the Werner-Furuta term (Eq. 55, second sum) penalises the deviation
    ``x_{(k+1)N} - x*_{(k+1)N} = D x_{kN}`` from the state ``x*`` the reference state
    feedback ``u = -F x`` (held over tau) would reach:
    ``D = A_cl - (Phi_tau - Gamma_tau F) = Gamma_lift K C + Gamma_tau F``.
    Summing over periods, ``J = sum_k x_{kN}^T W x_{kN} = trace(X X0)`` with
    ``A_cl^T X A_cl - X + W = 0`` (``X = dlyap(A_cl^T, W)``) and ``X0 = E[x_0 x_0^T]``.

    Differentiable in ``K`` (and in ``sys``, ``C``, ``Q``, ...) through
    :func:`jaxplat.kernels.linalg.dlyap`'s adjoint VJP.  Only meaningful when ``A_cl`` is Schur
    stable: for ``rho(A_cl) >= 1`` the Lyapunov solve returns NaN
    (:func:`jaxplat.kernels.linalg.dlyap`; :func:`design_pof` checks the spectral radius first).

    Args:
        K: (N, m, p) gains, V/V.
        sys: sampled system.
        C: (p, n) output matrix.
        Q: (n, n) state weight (per fast sample).
        R: (m, m) input weight, 1/V^2 (per fast sample).
        F: (m, n) reference state feedback (``u = -F x``), needed with ``P_dev``.
        P_dev: (n, n) deviation weight; ``None`` omits the deviation term.
        X0: (n, n) initial-state covariance; default identity (the sum of the costs
            from the unit initial states).

    Returns:
        Scalar cost ``J``.
    """
    a_cl, W = _period_weight(K, sys, C, Q, R, F, P_dev)
    X = dlyap(a_cl.T, W)
    if X0 is None:
        return jnp.trace(X)
    return jnp.sum(X * jnp.asarray(X0).T)


# ----------------------------------------------------------------------------- design


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class POFResult:
    """Result of :func:`design_pof`.

    Attributes:
        K: (N, m, p) designed gains, V/V (the best stabilising iterate found; if none
            was found, the last iterate of the stabilisation phase).
        cost: Eq. 55 cost of ``K`` (``inf`` when ``stable`` is False).
        cost_start: cost of the least-squares start ``K0`` (``inf`` if ``K0`` is not
            stabilising).
        spectral_radius: ``rho(A_cl)`` of ``K``.
        stable: True iff ``spectral_radius < rho_max``.  **Check it**: an unstable
            result is never reported as a usable controller.
        history: (steps + lbfgs_steps,) normalised objective ``J / J_ref`` per
            iteration (``inf`` where the iterate was not stabilising).
        K0: (N, m, p) least-squares start.
        F: (m, n) reference state feedback of the tau system (``u = -F x``).
        rho_start: ``rho(A_cl)`` of ``K0``.
    """

    K: jax.Array
    cost: jax.Array
    cost_start: jax.Array
    spectral_radius: jax.Array
    stable: jax.Array
    history: jax.Array
    K0: jax.Array
    F: jax.Array
    rho_start: jax.Array


def _smooth_rho(a, beta):
    """Log-sum-exp upper bound of the spectral radius (>= rho, within log(n)/beta)."""
    return ks_max(jnp.abs(jnp.linalg.eigvals(a)), beta)


def _design_core(sys, C, Q, R, F, P_dev, X0, K_init, *, steps, learning_rate, lbfgs_steps,
                 stabilise_steps, rho_max, beta):
    dtype = sys.Phi.dtype
    K0 = least_squares_gain(sys, F, C) if K_init is None else K_init
    kscale = jnp.maximum(jnp.max(jnp.abs(K0)), jnp.asarray(1e-12, dtype))
    # Normalised gains theta = K / kscale, so Adam's step size is relative.
    theta0 = K0 / kscale

    def rho_of(theta):
        return spectral_radius(closed_loop(sys, theta * kscale, C))

    def raw_cost(theta):
        return pof_cost(theta * kscale, sys, C, Q, R, F, P_dev, X0)

    rho0 = rho_of(theta0)
    cost_start = jnp.where(rho0 < rho_max, raw_cost(theta0), jnp.inf)

    # ---- phase 0: drive the spectral radius below rho_max if K0 does not.
    stab_opt = optax.adam(learning_rate)

    def stab_step(carry, _):
        theta, st = carry
        need = rho_of(theta) >= rho_max * (1.0 - 1e-6)
        g = jax.grad(lambda t: _smooth_rho(closed_loop(sys, t * kscale, C), beta))(theta)
        upd, st_new = stab_opt.update(g, st, theta)
        theta_new = jnp.where(need, optax.apply_updates(theta, upd), theta)
        st_new = tree_select(need, st_new, st)
        return (theta_new, st_new), None

    (theta_s, _), _ = jax.lax.scan(stab_step, (theta0, stab_opt.init(theta0)), None,
                                   length=stabilise_steps)
    rho_s = rho_of(theta_s)
    ok_s = rho_s < rho_max
    # Reference value for the normalisation (finite even if phase 0 failed).
    j_ref = jnp.where(ok_s, raw_cost(theta_s), 1.0)
    j_ref = jnp.where(jnp.isfinite(j_ref) & (j_ref > 0), j_ref, 1.0)

    def safe_obj(theta, theta_safe):
        """J/J_ref where rho < rho_max, +inf elsewhere (no NaN in the gradient)."""
        # stop_gradient: ok is a boolean branch selector; no derivative through eigvals
        ok = jax.lax.stop_gradient(rho_of(theta)) < rho_max
        t = jnp.where(ok, theta, theta_safe)
        val = raw_cost(t) / j_ref
        return jnp.where(ok, val, jnp.inf)

    # ---- phase 1: Adam with a cosine schedule; steps leaving rho < rho_max are
    # rejected and the step length halved (the cost itself grows without bound as
    # rho -> 1, so inside the region it acts as a barrier).
    sched = optax.cosine_decay_schedule(learning_rate, max(steps, 1), alpha=0.05)
    adam = optax.chain(optax.scale_by_adam(), optax.scale_by_schedule(lambda c: -sched(c)))

    def adam_step(carry, _):
        theta, st, shrink, best, best_val = carry
        val, g = jax.value_and_grad(lambda t: safe_obj(t, theta))(theta)
        upd, st_new = adam.update(g, st, theta)
        cand = theta + shrink * upd
        ok = (rho_of(cand) < rho_max) & ok_s
        (theta_n, st_n), shrink = accept_or_backtrack(ok, (cand, st_new), (theta, st), shrink, 1.2)
        better = val < best_val
        best = jnp.where(better, theta, best)
        best_val = jnp.where(better, val, best_val)
        return (theta_n, st_n, shrink, best, best_val), val

    init = (theta_s, adam.init(theta_s), jnp.asarray(1.0, dtype), theta_s,
            jnp.asarray(jnp.inf, dtype))
    (theta_a, _, _, best, best_val), hist_a = jax.lax.scan(adam_step, init, None, length=steps)
    val_a = safe_obj(theta_a, theta_s)
    best = jnp.where(val_a < best_val, theta_a, best)
    best_val = jnp.minimum(val_a, best_val)

    # ---- phase 2: L-BFGS (backtracking Armijo line search; +inf outside the region
    # makes it backtrack; the zoom line search converges the same here but doubles the
    # compile time).
    if lbfgs_steps > 0:
        lb = optax.lbfgs(linesearch=optax.scale_by_backtracking_linesearch(
            max_backtracking_steps=30, store_grad=True))

        theta_adam = best

        def lb_step(carry, _):
            theta, st, bst, bst_val = carry
            fn = lambda t: safe_obj(t, theta_adam)  # noqa: E731
            val, g = optax.value_and_grad_from_state(fn)(theta, state=st)
            upd, st = lb.update(g, st, theta, value=val, grad=g, value_fn=fn)
            theta_n = optax.apply_updates(theta, upd)
            good = jnp.isfinite(val) & jnp.all(jnp.isfinite(g))
            better = good & (val < bst_val)
            bst = jnp.where(better, theta, bst)
            bst_val = jnp.where(better, val, bst_val)
            # Never continue from a non-finite point.
            theta_n = jnp.where(jnp.all(jnp.isfinite(theta_n)), theta_n, bst)
            return (theta_n, st, bst, bst_val), val

        init = (best, lb.init(best), best, best_val)
        (theta_l, _, best, best_val), hist_l = jax.lax.scan(lb_step, init, None,
                                                            length=lbfgs_steps)
        val_l = safe_obj(theta_l, best)
        best = jnp.where(val_l < best_val, theta_l, best)
        history = jnp.concatenate([hist_a, hist_l])
    else:
        history = hist_a

    K = jnp.where(ok_s, best, theta_s) * kscale
    rho = spectral_radius(closed_loop(sys, K, C))
    stable = rho < rho_max
    cost = jnp.where(stable, pof_cost(K, sys, C, Q, R, F, P_dev, X0), jnp.inf)
    return POFResult(K=K, cost=cost, cost_start=cost_start, spectral_radius=rho,
                     stable=stable, history=history, K0=K0, F=F, rho_start=rho0)


_design_jit = jax.jit(
    _design_core,
    static_argnames=("steps", "learning_rate", "lbfgs_steps", "stabilise_steps", "rho_max",
                     "beta"),
)


def design_pof(
    system,
    C=None,
    Q=None,
    R=None,
    *,
    tau=None,
    N=None,
    F=None,
    P_dev=None,
    X0=None,
    steps: int = 300,
    learning_rate: float = 0.02,
    lbfgs_steps: int = 100,
    stabilise_steps: int = 300,
    rho_max: float = 1.0 - 1e-6,
    beta: float = 200.0,
    check: bool = True,
    K_init=None,
) -> POFResult:
    """Design periodic-output-feedback gains by gradient descent on the Eq. 55 cost.

    Algorithm (docs/theory, POF):

    1. ``F``: stabilising DLQR of the tau system ``(Phi_tau, Gamma_tau)`` (input held
       over tau) with the exactly lifted weights (:func:`tau_state_feedback`).
    2. ``K0``: least-squares gain making ``A_cl ~= Phi_tau - Gamma_tau F``
       (:func:`least_squares_gain`).
    3. If ``rho(A_cl(K0)) >= rho_max``: up to ``stabilise_steps`` Adam steps on a
       log-sum-exp bound of the closed-loop eigenvalue moduli until ``rho < rho_max``.
    4. ``steps`` Adam steps (cosine-decayed ``learning_rate``) on ``J(K) / J_ref``
       (``J_ref`` = cost at the start of this phase) in normalised gains
       ``K / max|K0|``.  Any step that would leave ``rho(A_cl) < rho_max`` is rejected
       and the step length halved; inside the region the cost (a Lyapunov sum) grows
       without bound as ``rho -> 1``, so it is its own barrier.
    5. ``lbfgs_steps`` L-BFGS steps (``optax.lbfgs``, backtracking line search) on the
       same objective, set to ``+inf`` outside the region.

    The whole optimisation is one jitted ``lax.scan`` program, so ``design_pof`` of a
    :class:`SampledSystem` can be ``vmap``-ed over systems (pass ``check=False``).

    Scaling with the paper's weights (``Q = 1e12 I``, ``R = 0.5 I``): the cost is
    normalised by ``J_ref`` and the gains by ``max|K0|``, the DARE by ``||Q|| + ||R||``;
    no other rescaling is needed in float64.  Checked on the toy plant and on the
    paper's 8-state A, B (Sec. 5.3): the DLQR matches ``control.dlqr`` to 1e-13 and the
    Kronecker Lyapunov solve matches an extended-precision solve to 1e-15, although
    ``cond(I - A_cl (x) A_cl)`` is ~4e11 (positions and rates differ by ``omega``).
    float32 works but is coarse: ZOH matrices to ~3e-5 relative, the toy plant's
    designed cost within ~1% of the float64 one; use float64.

    The algorithm is deterministic (no random seed).

    Args:
        system: a :class:`~jaxplat.plant.statespace.Plant` (then ``tau`` and ``N`` are used, or
            chosen by :func:`~jaxplat.control.sampling_rule.choose_tau_N` when None) or a
            :class:`~jaxplat.control.sampling.SampledSystem`.
        C: (p, n) output matrix (default ``plant.C``; required with a SampledSystem).
        Q: (n, n) state weight per fast sample (required).
        R: (m, m) input weight per fast sample, 1/V^2 (required).
        tau, N: sampling for a Plant.
        F: optional reference state feedback (``u = -F x``) instead of step 1.
        P_dev: optional (n, n) Werner-Furuta deviation weight (None: no deviation term).
        X0: optional (n, n) initial-state covariance (default identity).
        steps, learning_rate: Adam phase.
        lbfgs_steps: L-BFGS phase (0 to skip).
        stabilise_steps: maximum steps of the stabilisation phase.
        rho_max: required bound on ``rho(A_cl)``.  The default ``1 - 1e-6`` only asks
            for stability, because lightly damped modes sampled fast have
            ``rho ~ 1 - zeta omega tau`` (0.9997 for the toy plant at tau = 0.5 ms); pass
            e.g. ``exp(-sigma tau)`` to demand a decay rate ``sigma``.
        beta: sharpness of the smooth spectral-radius bound in phase 3.
        check: with concrete inputs, run :func:`~jaxplat.control.sampling_rule.check_sampling` for a
            Plant and warn when no stabilising gain was found.
        K_init: optional (N, m, p) starting gains instead of the least-squares start
            (e.g. a reduced-model design scaled into the stable region of a
            higher-order plant, :func:`jaxplat.paper.spillover_aware_design`).

    Returns:
        :class:`POFResult`.  If no gain with ``rho < rho_max`` was found,
        ``stable`` is False, ``cost`` is ``inf`` and a ``RuntimeWarning`` is issued
        (outside ``jit``); the returned ``K`` must then not be used as a controller.
    """
    if Q is None or R is None:
        raise ConfigError("design_pof needs the weights Q (n, n) and R (m, m)")
    if isinstance(system, Plant):
        plant = system
        C = plant.C if C is None else C
        if tau is None or N is None:
            from jaxplat.control.sampling_rule import choose_tau_N

            tau_c, n_c = choose_tau_N(plant)
            tau = tau_c if tau is None else tau
            N = n_c if N is None else N
        if check and not isinstance(plant.A, jax.core.Tracer):
            from jaxplat.control.sampling_rule import check_sampling

            check_sampling(plant, tau, N)
        sys = sample(plant, tau, N)
    elif isinstance(system, SampledSystem):
        sys = system
        if C is None:
            raise ConfigError("design_pof with a SampledSystem needs C")
    else:
        raise TypeError(f"system must be a Plant or SampledSystem, got {type(system).__name__}")
    C = jnp.asarray(C)
    Q = jnp.asarray(Q)
    R = jnp.asarray(R)
    # Fill the optional arrays so that every call has the same PyTree structure (one
    # compilation): a zero deviation weight and X0 = I are the documented defaults.
    n = sys.Phi.shape[0]
    F = tau_state_feedback(sys, Q, R)[0] if F is None else jnp.asarray(F)
    P_dev = jnp.zeros((n, n), dtype=sys.Phi.dtype) if P_dev is None else jnp.asarray(P_dev)
    X0 = jnp.eye(n, dtype=sys.Phi.dtype) if X0 is None else jnp.asarray(X0)
    K_init = None if K_init is None else jnp.asarray(K_init)
    res = _design_jit(
        sys, C, Q, R, F, P_dev, X0, K_init,
        steps=int(steps), learning_rate=float(learning_rate), lbfgs_steps=int(lbfgs_steps),
        stabilise_steps=int(stabilise_steps), rho_max=float(rho_max), beta=float(beta),
    )
    if check and not isinstance(res.stable, jax.core.Tracer) and not bool(res.stable):
        warnings.warn(
            f"design_pof found no stabilising POF gain (spectral radius "
            f"{float(res.spectral_radius):.6g} >= rho_max={rho_max}); POFResult.stable is False "
            f"and the returned K must not be used",
            RuntimeWarning,
            stacklevel=2,
        )
    return res


# ----------------------------------------------------------------------------- baselines


def dvf_gains(N: int, m: int, p: int, g):
    """POF-shaped gains of direct velocity feedback ``u = -g y`` (collocated pairs).

    The platform's sensors measure rotation rates of collocated actuator/sensor pairs
    (Eq. 47), so ``u = -g y`` with ``g > 0`` is direct velocity feedback; as a POF
    gain it is the same on every sub-interval: ``K[l] = -diag(g)``.

    Args:
        N: sub-intervals; m, p: inputs and outputs (must be equal: pairs).
        g: scalar or (m,) gains, V/V.

    Returns:
        K, (N, m, p).
    """
    if m != p:
        raise DesignError(f"direct velocity feedback needs collocated pairs: m={m} != p={p}")
    g = jnp.asarray(g)
    k = -jnp.eye(m, dtype=jnp.result_type(g, float)) * g
    return jnp.broadcast_to(k, (N, m, p))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DVFResult:
    """Result of :func:`best_dvf_gain`.

    Attributes:
        g: best scalar gain, V/V (``u = -g y``).
        K: (N, m, p) its POF-shaped gains.
        cost: Eq. 55 cost (``inf`` if no stable gain on the grid).
        spectral_radius: ``rho(A_cl)``.
        stable: True iff a stabilising gain was found.
        grid: (n_grid,) gains tried; grid_cost: their costs (inf where unstable).
    """

    g: jax.Array
    K: jax.Array
    cost: jax.Array
    spectral_radius: jax.Array
    stable: jax.Array
    grid: jax.Array
    grid_cost: jax.Array


@functools.partial(jax.jit, static_argnames=("n_grid",))
def best_dvf_gain(sys: SampledSystem, C, Q, R, *, g_grid=None, n_grid: int = 81, X0=None):
    """Best direct-velocity-feedback gain by a 1-D grid search on the Eq. 55 cost.

    The default grid is log-spaced, ``g_ref * 10^[-4, log10 2]`` with
    ``g_ref = 1 / sigma_max(C Gamma_tau)`` (``g sigma_max(C Gamma_tau) ~ 2`` is the
    one-step overshoot limit of sampled rate feedback), followed by a second grid of
    the same size between the neighbours of the coarse minimum.  Unstable gains
    (``rho >= 1``) get cost ``inf``.  Pure JAX (vmap over the grid).

    Args:
        sys: sampled system; C: (p, n); Q: (n, n); R: (m, m).
        g_grid: optional explicit (G,) positive gains (then no refinement).
        n_grid: points per grid.
        X0: optional initial-state covariance.

    Returns:
        :class:`DVFResult`.
    """
    N, m = sys.N, sys.Gamma.shape[1]
    p = C.shape[0]

    def eval_g(g):
        K = dvf_gains(N, m, p, g)
        rho = spectral_radius(closed_loop(sys, K, C))
        J = pof_cost(K, sys, C, Q, R, X0=X0)
        return jnp.where(rho < 1.0, J, jnp.inf), rho

    if g_grid is None:
        g_ref = 1.0 / jnp.linalg.norm(C @ sys.Gamma_tau, ord=2)
        exps = jnp.linspace(-4.0, jnp.log10(2.0), n_grid)
        grid = g_ref * 10.0**exps
        cost, _ = jax.vmap(eval_g)(grid)
        i = jnp.argmin(cost)
        lo = exps[jnp.maximum(i - 1, 0)]
        hi = exps[jnp.minimum(i + 1, n_grid - 1)]
        fine = g_ref * 10.0 ** jnp.linspace(lo, hi, n_grid)
        fcost, _ = jax.vmap(eval_g)(fine)
        grid = jnp.concatenate([grid, fine])
        cost = jnp.concatenate([cost, fcost])
    else:
        grid = jnp.asarray(g_grid)
        cost, _ = jax.vmap(eval_g)(grid)
    i = jnp.argmin(cost)
    g = grid[i]
    K = dvf_gains(N, m, p, g)
    rho = spectral_radius(closed_loop(sys, K, C))
    return DVFResult(g=g, K=K, cost=cost[i], spectral_radius=rho,
                     stable=jnp.isfinite(cost[i]), grid=grid, grid_cost=cost)
