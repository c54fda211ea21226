"""Controller structures in the one periodic fast-rate form of :class:`jaxplat.control.compensator.Compensator`.

Every controller here is returned as ``Compensator(Ac, Bc, Cc, Dc, tau)`` with
``u_j = Cc[l] xc_j + Dc[l] y(j Delta)``, ``xc_{j+1} = Ac[l] xc_j + Bc[l] y(j Delta)``,
``l = j mod N``, ``Delta = tau / N`` (docs/realistic_loop.md).  A computation delay
is added afterwards with :func:`jaxplat.control.compensator.delay_compensator`.

* :func:`pof_compensator` -- the paper's periodic output feedback (gains ``K (N, m, p)``
  from :func:`jaxplat.control.pof.design_pof`): a p-state register holds ``y(k tau)``.
* :func:`dvf_compensator` -- decentralised direct velocity feedback ``u = -g y``.
* :func:`siso_bank` -- a decentralised bank of continuous SISO filters, one per
  collocated pair, sampled exactly (ZOH on the sampled sensor signal); the builders
  below are special cases:
* :func:`lowpass_dvf_compensator` -- velocity feedback through a 2nd-order low-pass,
  ``u = -g w_f^2 / (s^2 + 2 z_f w_f s + w_f^2) y``.
* :func:`ppf_compensator` -- positive position feedback (Goh & Caughey) on the
  leaky-integrated rate signal: ``u = +g w_f^2 / (s^2 + 2 z_f w_f s + w_f^2) * y / (s + w_l)``.
* :func:`lag_compensator` -- an IFF-style lag, ``u = -g w_c / (s + w_c) y`` (velocity
  feedback below ``w_c``, integral-of-rate, i.e. position, feedback above).
* :func:`design_dynamic` -- a general order-nc discrete compensator refined by gradient
  on an H2 cost of the periodic loop.
* :func:`controller_arrays` -- the export arrays.

All builders are pure JAX and differentiable in their parameters.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..errors import DesignError
from .compensator import Compensator, delay_compensator, scale_compensator
from .loop import closed_loop_periodic, loop_response, periodic_covariance
from .sampling import FastSystem, zoh

__all__ = [
    "assess",
    "pof_compensator",
    "dvf_compensator",
    "siso_bank",
    "lowpass_dvf_compensator",
    "ppf_compensator",
    "lag_compensator",
    "h2_cost",
    "design_dynamic",
    "controller_arrays",
]


def pof_compensator(K, tau) -> Compensator:
    """The paper's POF ``u = K[l] y(k tau)`` on sub-interval l as a periodic compensator.

    State ``s`` (p): the held sample.  At ``l = 0`` the output uses ``y`` directly
    (``Dc[0] = K[0]``, zero latency as in the paper) and stores it (``Bc[0] = I``,
    ``Ac[0] = 0``); for ``l >= 1`` ``u = K[l] s`` and ``s`` is kept (``Ac = I``).

    Args:
        K: (N, m, p) POF gains, V/V.
        tau: output period, s.
    """
    K = jnp.asarray(K)
    N, m, p = K.shape
    dt = K.dtype
    first = (jnp.arange(N) == 0).astype(dt)[:, None, None]
    eye = jnp.eye(p, dtype=dt)
    return Compensator(Ac=(1 - first) * eye, Bc=first * eye, Cc=(1 - first) * K, Dc=first * K,
                       tau=jnp.asarray(tau, dtype=dt))


def dvf_compensator(g, tau, N: int, m: int = 8) -> Compensator:
    """Decentralised direct velocity feedback ``u_j = -diag(g) y_j`` (no state).

    Args:
        g: scalar or (m,) gains, V/V.
        tau: output period, s; N: fast steps per period; m: pairs.
    """
    g = jnp.broadcast_to(jnp.asarray(g, dtype=jnp.result_type(g, float)), (m,))
    dt = g.dtype
    z = jnp.zeros
    return Compensator(Ac=z((N, 0, 0), dt), Bc=z((N, 0, m), dt), Cc=z((N, m, 0), dt),
                       Dc=jnp.broadcast_to(-jnp.diag(g), (N, m, m)), tau=jnp.asarray(tau, dtype=dt))


def siso_bank(a, b, c, d, tau, N: int) -> Compensator:
    """Decentralised bank of continuous SISO filters ``x' = a x + b y_i, u_i = c x + d y_i``.

    Each filter is sampled exactly for the sampled-and-held sensor signal
    (``(Ad, Bd) = zoh(a, b, Delta)``), so ``u_j = c x_j + d y_j``; the result is
    time-invariant (the same matrices for every l).

    Args:
        a: (p, k, k); b: (p, k); c: (p, k); d: (p,) per-channel filters.
        tau: output period, s; N: fast steps per period (static).
    """
    a, b, c, d = (jnp.asarray(x) for x in (a, b, c, d))
    p, k = b.shape
    dt = jnp.result_type(a, b, c, d)
    delta = jnp.asarray(tau, dtype=dt) / N
    ad, bd = jax.vmap(lambda a_, b_: zoh(a_, b_[:, None], delta))(a, b)  # (p, k, k), (p, k, 1)
    eye = jnp.eye(p, dtype=dt)
    Ac = jnp.einsum("pq,pij->piqj", eye, ad).reshape(p * k, p * k)
    Bc = jnp.einsum("pq,pi->piq", eye, bd[:, :, 0]).reshape(p * k, p)
    Cc = jnp.einsum("pq,qj->pqj", eye, c).reshape(p, p * k)
    Dc = jnp.diag(d)

    def rep(x):
        return jnp.broadcast_to(x, (N,) + x.shape)

    return Compensator(Ac=rep(Ac), Bc=rep(Bc), Cc=rep(Cc), Dc=rep(Dc), tau=jnp.asarray(tau, dtype=dt))


def _per_channel(x, p, dt):
    return jnp.broadcast_to(jnp.asarray(x, dtype=dt), (p,))


def lowpass_dvf_compensator(g, f_hz, zeta, tau, N: int, p: int = 8) -> Compensator:
    """Velocity feedback through a 2nd-order low-pass, per channel.

    ``u_i = -g_i w_i^2 / (s^2 + 2 zeta_i w_i s + w_i^2) y_i`` with ``w_i = 2 pi f_i``:
    direct velocity feedback below ``f_i`` and a -40 dB/decade roll-off above it.

    Args:
        g: gains, V/V; f_hz: filter frequencies, Hz; zeta: filter damping ratios
            (scalars or (p,) each).
    """
    dt = jnp.result_type(g, f_hz, zeta, float)
    g, f, z = (_per_channel(x, p, dt) for x in (g, f_hz, zeta))
    w = 2 * jnp.pi * f
    zero = jnp.zeros_like(w)
    a = jnp.stack([jnp.stack([zero, zero + 1], -1), jnp.stack([-(w**2), -2 * z * w], -1)], -2)
    b = jnp.stack([zero, w**2], -1)
    c = jnp.stack([-g, zero], -1)
    return siso_bank(a, b, c, zero, tau, N)


def ppf_compensator(g, f_hz, zeta, tau, N: int, p: int = 8, f_leak_hz=1.0, integrate: bool = True) -> Compensator:
    """Positive position feedback (Goh & Caughey) per channel, on a rate or a charge sensor.

    The current-amplifier sensors measure strain *rate*; the position (strain) signal is
    its leaky integral ``q_i = y_i / (s + w_l)`` (``w_l = 2 pi f_leak_hz`` keeps DC
    bounded).  A charge amplifier measures the strain itself: ``integrate=False`` takes
    ``q_i = y_i``.  The PPF filter ``xi'' + 2 zeta w_f xi' + w_f^2 xi = w_f^2 q`` feeds
    back ``u = +g xi``.

    Args:
        g: gains (V per V s, or V/V with ``integrate=False``), f_hz: filter frequencies
            (Hz), zeta: filter damping (scalars or (p,)); f_leak_hz: corner of the leaky
            integrator, Hz (ignored without ``integrate``).
    """
    dt = jnp.result_type(g, f_hz, zeta, f_leak_hz, float)
    g, f, z, fl = (_per_channel(x, p, dt) for x in (g, f_hz, zeta, f_leak_hz))
    w, wl = 2 * jnp.pi * f, 2 * jnp.pi * fl
    zero, one = jnp.zeros_like(w), jnp.ones_like(w)
    if not integrate:
        # state [xi, xi']
        a = jnp.stack([jnp.stack([zero, one], -1), jnp.stack([-(w**2), -2 * z * w], -1)], -2)
        b = jnp.stack([zero, w**2], -1)
        c = jnp.stack([g, zero], -1)
        return siso_bank(a, b, c, zero, tau, N)
    # state [q, xi, xi']
    a = jnp.stack([
        jnp.stack([-wl, zero, zero], -1),
        jnp.stack([zero, zero, one], -1),
        jnp.stack([w**2, -(w**2), -2 * z * w], -1),
    ], -2)
    b = jnp.stack([one, zero, zero], -1)
    c = jnp.stack([zero, g, zero], -1)
    return siso_bank(a, b, c, zero, tau, N)


def lag_compensator(g, f_hz, tau, N: int, p: int = 8) -> Compensator:
    """IFF-style lag per channel: ``u_i = -g_i w_i / (s + w_i) y_i``, ``w_i = 2 pi f_i``."""
    dt = jnp.result_type(g, f_hz, float)
    g, f = (_per_channel(x, p, dt) for x in (g, f_hz))
    w = 2 * jnp.pi * f
    return siso_bank(-w[:, None, None], w[:, None], -g[:, None], jnp.zeros_like(w), tau, N)


# ----------------------------------------------------------------------------- H2 design


def h2_cost(fs: FastSystem, comp: Compensator, Q, R):
    """H2 cost of the periodic loop: ``mean_l E[x_l^T Q x_l + u_l^T R u_l]`` (stationary).

    Same sampled weights as the POF cost (Eq. 55, per fast sample); here the loop is
    driven by the fast system's noise ``Qd`` and may carry compensator states.  Solved
    with :func:`jaxplat.control.loop.periodic_covariance` (doubling Lyapunov solve).  ``+inf`` when the monodromy matrix is not Schur stable.

    Args:
        fs: :class:`~jaxplat.control.sampling.FastSystem` (design model); comp: compensator.
        Q: (n, n) weight on the plant state; R: (m, m) on the actuator voltages.
    """
    xs, _, stable = periodic_covariance(fs, comp)
    n = fs.Phi.shape[0]
    gu = jnp.concatenate([comp.Dc @ fs.C, comp.Cc], axis=2)  # (N, m, nt)
    jx = jnp.einsum("ij,lji->", Q, xs[:, :n, :n])
    ju = jnp.einsum("ij,lja,lab,lib->", R, gu, xs, gu)
    return jnp.where(stable, (jx + ju) / comp.N, jnp.inf)


def design_dynamic(fs: FastSystem, comp0: Compensator, Q, R, *, steps: int = 200,
                   learning_rate: float = 0.01, delay: int = 1, rho_max: float = 1.0 - 1e-9,
                   models=((1.0, 0, 1.0),), time_invariant: bool = False):
    """Refine a compensator of order nc by gradient on :func:`h2_cost`, on one or several models.

    The parameters are all of ``Ac, Bc, Cc, Dc`` of ``comp0`` (periodic as given, or with
    ``time_invariant`` one copy shared by the N sub-steps), in units relative to their
    starting values' scale; Adam with step rejection: a step that leaves any model's loop
    unstable (cost ``inf``) or raises the objective is not taken and the learning rate of
    the following steps is halved.  The computation delay ``delay`` (fast steps) is
    applied inside the cost, so ``comp0`` and the result are the undelayed compensator
    (``delay_compensator(result, delay)`` is what runs).

    Multi-model refinement (``models``: tuples ``(gain scale, extra delay steps, weight)``):
    the objective is ``sum_k weight_k J(scale_k, delay + extra_k) / J_k(comp0)``, each model
    the compensator's output scaled by ``scale_k`` and delayed by ``extra_k`` more steps.
    Every model must be stabilised by ``comp0``, and stays so: robustness kept by
    construction while the nominal cost falls (docs/synthesis.md).

    Returns:
        ``(comp, history)``: the best iterate and the objective per step (normalised so
        that ``comp0`` gives ``sum_k weight_k``).  Raises ``ValueError`` if ``comp0`` does
        not stabilise every model.
    """
    models = tuple((float(k), int(e), float(w)) for k, e, w in models)

    def costs(c):
        return [h2_cost(fs, scale_compensator(delay_compensator(c, delay + e), k), Q, R) for k, e, _ in models]

    j0 = [float(j) for j in costs(comp0)]
    if not all(np.isfinite(j0)):
        raise DesignError("design_dynamic: comp0 is not stabilising on the design system (cost inf) for model(s) "
                         f"{[m for m, j in zip(models, j0, strict=True) if not np.isfinite(j)]}")
    leaves0, treedef = jax.tree_util.tree_flatten(comp0)
    train = [x.ndim > 0 for x in leaves0]
    N = comp0.N

    def first(x, tr):
        return x[:1] if (tr and time_invariant) else x

    base = [first(x, tr) for x, tr in zip(leaves0, train, strict=True)]
    scales = [jnp.maximum(jnp.max(jnp.abs(x)), 1e-300) if x.ndim else jnp.asarray(1.0, x.dtype) for x in base]

    def unpack(theta):
        out = []
        for t, sc, tr, x in zip(theta, scales, train, leaves0, strict=True):
            if not tr:
                out.append(x)
                continue
            v = t * sc
            out.append(jnp.broadcast_to(v, (N,) + v.shape[1:]) if time_invariant else v)
        return jax.tree_util.tree_unflatten(treedef, out)

    theta = [x / sc if tr else x for x, sc, tr in zip(base, scales, train, strict=True)]
    wts = [w for _, _, w in models]

    def obj(th):
        return sum(w * j / j_0 for w, j, j_0 in zip(wts, costs(unpack(th)), j0, strict=True))

    vg = jax.jit(jax.value_and_grad(obj))
    objf = jax.jit(obj)
    opt = optax.adam(learning_rate)
    state = opt.init(theta)
    best, best_j, hist = theta, float(sum(wts)), []
    lr_scale = 1.0
    for _ in range(int(steps)):
        j, g = vg(theta)
        g = [jnp.where(tr, gi, 0.0) for gi, tr in zip(g, train, strict=True)]
        upd, new_state = opt.update(g, state, theta)
        cand = [t + lr_scale * u for t, u in zip(theta, upd, strict=True)]
        jc = float(objf(cand))
        if np.isfinite(jc) and jc <= float(j) * (1 + 1e-3):
            theta, state = cand, new_state
            if jc < best_j:
                best, best_j = cand, jc
        else:
            lr_scale *= 0.5
        hist.append(min(jc, float(j)) if np.isfinite(jc) else float(j))
    res = unpack(best)
    for k, e, _ in models:
        mono = closed_loop_periodic(fs, scale_compensator(delay_compensator(res, delay + e), k))[1]
        rho = float(jnp.max(jnp.abs(jnp.linalg.eigvals(mono))))
        if not rho < rho_max:  # pragma: no cover - the accepted iterates are all stable
            raise DesignError(f"design_dynamic: result not stable at scale {k}, extra delay {e} (rho={rho})")
    return res, np.asarray(hist)


def controller_arrays(comp: Compensator, K=None) -> dict:
    """Export arrays of a compensator (NumPy; the caller writes the files).

    Returns:
        dict ``Ac (N, nc, nc), Bc (N, nc, p), Cc (N, m, nc), Dc (N, m, p), tau`` and,
        when given, the POF gains ``K (N, m, p)``.
    """
    out = dict(Ac=np.asarray(comp.Ac), Bc=np.asarray(comp.Bc), Cc=np.asarray(comp.Cc),
               Dc=np.asarray(comp.Dc), tau=float(comp.tau))
    if K is not None:
        out["K"] = np.asarray(K)
    return out


def assess(fs, comp, op, v_limit: float) -> dict:
    """Sensor, RWA-translation and base-force attenuation (dB, worst axis), 3-sigma voltage,
    spectral radius and the same radius at 2x the gains, of one compensator on one plant."""
    r = loop_response(fs, comp)
    r2 = loop_response(fs, scale_compensator(comp, 2.0))
    out = dict(spectral_radius=float(r.spectral_radius), spectral_radius_2x=float(r2.spectral_radius),
               stable=bool(r.stable), stable_2x=bool(r2.stable))
    if r.stable:
        att = 20 * np.log10(np.asarray(op.z_rms) / np.asarray(r.z_rms))
        out.update(sensor_attenuation_db=att[:8].tolist(), sensor_attenuation_db_min=float(att[:8].min()),
                   rwa_attenuation_db=float(att[8:11].min()), base_force_attenuation_db=float(att[11:14].min()),
                   voltage_3sigma_v=float(np.max(np.asarray(r.u_peak))))
    out["meets_target"] = bool(out["stable_2x"] and out.get("sensor_attenuation_db_min", -np.inf) >= 20.0
                               and out.get("rwa_attenuation_db", -np.inf) >= 10.0
                               and out.get("base_force_attenuation_db", -np.inf) >= 10.0
                               and out.get("voltage_3sigma_v", np.inf) <= v_limit)
    return out
