"""Model-based MIMO synthesis: the full-state LQR bound, fast-rate LQG, robust tuning, balanced truncation.

On the realistic plant, with the computation delay designed in.

docs/synthesis.md has the method and the measured results.  Conventions:

* **Plant.** A :class:`~jaxplat.control.sampling.FastSystem` (the evaluation plant sampled at
  ``Delta = tau / N``, shaped disturbance); the synthesis works in its balanced modal
  coordinates ``x = S x~`` (``S = diag(fs.scale)``), where the Riccati equations keep
  their digits (in physical coordinates the entries span 16 orders of magnitude).
* **Weights** (:class:`H2Weights`).  Performance ``z = Cz x + Dzu u``, each row
  normalised by its open-loop variance: weight ``base`` on the three base-force rows,
  ``rwa`` on the RWA translation, ``sensors`` on the unfiltered sensors; ``r`` on every
  voltage (per V^2).  Sensor noise: white, of RMS ``noise`` times each sensor's open-loop
  RMS over the fast-rate band; fictitious input noise ``input_noise`` (V^2 per step) on
  the commanded voltages, the loop-transfer-recovery knob that trades nominal
  performance for robustness to actuator gain errors.
* **LQG** (:func:`lqg_compensator`).  The plant is augmented with ``delay`` fast steps of
  computation delay (a shift register of the commanded voltages, known to the
  design), then an LQR gain ``F`` and a current-estimator Kalman gain ``L`` of the
  augmented system (:func:`jaxplat.control.riccati.dare`):
  ``x^_{j|j} = x^_j + L (y_j - C x^_j)``, ``v_j = -F x^_{j|j}``, ``x^_{j+1} = (A - B F) x^_{j|j}``.
  The result is the *undelayed* :class:`~jaxplat.control.compensator.Compensator` (``Dc = -F L``);
  :func:`jaxplat.control.compensator.delay_compensator` puts the delay in front of its output,
  which makes the exported ``Dc = 0``, as every other structure of the package.
* **LQR bound** (:func:`lqr_bound`).  Continuous full-state LQR of the evaluation plant
  with the shaping filter (so the disturbance state is known too), weights on the base
  force only, ``R = r I`` with ``r`` set so that the worst 3-sigma voltage meets a limit:
  no causal controller with these actuators beats it on this plant.
* **Reduction** (:func:`balanced_truncation`): square-root balanced truncation of a
  stable time-invariant compensator.

All of it is pure JAX and differentiable in the plant (implicit derivatives of the
Riccati solutions), which is what co-design through the synthesis needs.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import ConfigError, DesignError
from ..kernels.linalg import clyap, dlyap
from ..plant.disturbance import band_limit_filter, shaped_plant
from .compensator import Compensator
from .riccati import care, care_gain, dare, dare_gain

__all__ = ["H2Weights", "balanced", "lqg_compensator", "margins", "lqr_gain_response", "lqr_bound",
           "balanced_truncation", "rolloff_filter", "z_weights", "tune_robust", "gain_margin_of",
           "MARGIN_SCALES", "ROBUST_FAMILY", "DECAY_RATE_MIN", "disk_margin", "disk_margin_of_loop"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class H2Weights:
    """Weights and noise model of the H2/LQG synthesis (module docstring); all leaves.

    Attributes:
        base: weight of each base-force row (normalised by its open-loop variance).
        rwa: weight of each RWA-translation row (normalised likewise).
        sensors: weight of each unfiltered sensor row (normalised likewise).
        r: weight of each applied voltage, 1/V^2 (and ``r_command r`` on the commands).
        r_command: relative weight of the commanded voltages (> 0: keeps the control
            weight positive definite when a delay or a roll-off lies between the command
            and the applied voltage).
        noise: sensor-noise RMS over the fast band / the sensor's open-loop RMS.
        input_noise: fictitious noise on the commanded voltages, V^2 per fast step.
        rolloff_hz, rolloff_zeta: a 2nd-order low-pass per channel in the compensator's
            output (designed in: the LQR sees it as part of the plant), or None.
    """

    base: jax.Array = 1.0
    rwa: jax.Array = 1.0
    sensors: jax.Array = 0.0
    r: jax.Array = 1e-2
    r_command: jax.Array = 1e-3
    noise: jax.Array = 0.3
    input_noise: jax.Array = 100.0
    rolloff_hz: jax.Array | None = None
    rolloff_zeta: jax.Array = 0.7


def z_weights(w: H2Weights, z_open, p: int):
    """(r,) diagonal weights of ``z`` = (sensors p, RWA 3, base 3) over the open-loop variances."""
    z_open = jnp.asarray(z_open)
    dt = z_open.dtype
    per = jnp.concatenate([jnp.full((p,), w.sensors, dt), jnp.full((3,), w.rwa, dt), jnp.full((3,), w.base, dt)])
    return per / z_open**2


def balanced(fs):
    """``(Phi, Gamma, Qd, C, Cz)`` of a :class:`~jaxplat.control.sampling.FastSystem` in its balanced coordinates."""
    s = fs.scale
    return (fs.Phi * s[None, :] / s[:, None], fs.Gamma / s[:, None], fs.Qd / (s[:, None] * s[None, :]),
            fs.C * s[None, :], fs.Cz * s[None, :])


def _input_path(m: int, delay: int, rolloff, delta, dt):
    """``(Ai, Bi, Ci, Di)`` from the command ``v`` to the plant input ``u``: ``delay`` steps of
    shift register, then (``rolloff = (f_hz, zeta)``) a 2nd-order low-pass per channel, ZOH at ``delta``."""
    nd = m * delay
    if delay:
        ai = jnp.asarray(np.eye(nd, k=-m), dt)  # d^{i+1} <- d^i
        bi = jnp.zeros((nd, m), dt).at[:m].set(jnp.eye(m, dtype=dt))
        ci = jnp.zeros((m, nd), dt).at[:, nd - m:].set(jnp.eye(m, dtype=dt))
        di = jnp.zeros((m, m), dt)
    else:
        ai, bi, ci, di = (jnp.zeros((0, 0), dt), jnp.zeros((0, m), dt), jnp.zeros((m, 0), dt),
                          jnp.eye(m, dtype=dt))
    if rolloff is None:
        return ai, bi, ci, di
    af, bf, cf = rolloff_filter(rolloff[0], rolloff[1], delta, m)
    k, nf = ai.shape[0], af.shape[0]
    # series: the filter is driven by the register's output u_d = ci xi + di v
    a2 = jnp.zeros((k + nf, k + nf), dt).at[:k, :k].set(ai).at[k:, :k].set(bf @ ci).at[k:, k:].set(af)
    b2 = jnp.concatenate([bi, bf @ di], axis=0)
    c2 = jnp.concatenate([jnp.zeros((m, k), dt), cf], axis=1)
    return a2, b2, c2, jnp.zeros((m, m), dt)


def rolloff_filter(f_hz, zeta, delta, m: int):
    """``(Af, Bf, Cf)``: a unit-DC-gain 2nd-order low-pass ``w^2 / (s^2 + 2 zeta w s + w^2)`` per
    channel (``m`` channels, block diagonal), sampled by ZOH at ``delta`` (strictly proper)."""
    from .sampling import zoh

    dt = jnp.result_type(f_hz, zeta, delta, float)
    w = 2 * jnp.pi * jnp.asarray(f_hz, dt)
    a = jnp.stack([jnp.stack([jnp.zeros_like(w), jnp.ones_like(w)]), jnp.stack([-(w**2), -2 * zeta * w])])
    b = jnp.stack([jnp.zeros_like(w), w**2])[:, None]
    ad, bd = zoh(a, b, jnp.asarray(delta, dt))
    eye = jnp.eye(m, dtype=dt)
    return jnp.kron(eye, ad), jnp.kron(eye, bd), jnp.kron(eye, jnp.asarray([[1.0, 0.0]], dt))


def lqg_compensator(fs, w: H2Weights, z_open, y_open, N: int, delay: int = 1) -> Compensator:
    """Fast-rate LQG compensator of the sampled plant with ``delay`` steps of computation delay.

    Args:
        fs: :class:`~jaxplat.control.sampling.FastSystem` (shaped disturbance, ``noise="continuous"``).
        w: :class:`H2Weights`.
        z_open: (p + 6,) open-loop RMS of ``z`` (normalisation); y_open: (p,) open-loop RMS
            of the filtered sensor signal (noise model).
        N: fast steps per output period (static; the compensator is time-invariant, ``N`` copies).
        delay: computation delay in fast steps (static), modelled in the design.

    Returns:
        The undelayed time-invariant :class:`~jaxplat.control.compensator.Compensator` (order
        ``n + m delay``, ``N`` copies): ``delay_compensator(result, delay)`` is what runs.
        NaN entries when a Riccati solve did not converge.
    """
    delay = int(delay)
    if delay < 0:
        raise ConfigError(f"delay must be >= 0, got {delay}")
    phi, gam, qd, c, cz = balanced(fs)
    n, m = gam.shape
    p = c.shape[0]
    dt = phi.dtype
    rolloff = None if w.rolloff_hz is None else (w.rolloff_hz, w.rolloff_zeta)
    ai, bi, ci, di = _input_path(m, delay, rolloff, fs.delta, dt)
    k = ai.shape[0]
    na = n + k
    # augmented plant [x, xi]: x+ = Phi x + Gamma (ci xi + di v), xi+ = ai xi + bi v
    a = jnp.zeros((na, na), dt).at[:n, :n].set(phi).at[:n, n:].set(gam @ ci).at[n:, n:].set(ai)
    b = jnp.concatenate([gam @ di, bi], axis=0)
    ca = jnp.concatenate([c, jnp.zeros((p, k), dt)], axis=1)
    cza = jnp.concatenate([cz, fs.Dzu @ ci], axis=1)
    dza = fs.Dzu @ di
    wz = z_weights(w, z_open, p)
    # cost sum_j z_j^T Wz z_j + r u_j^T u_j on the *applied* voltage u = ci xi + di v (the
    # filtered, delayed command), plus r_command r |v|^2 so that R > 0 with a delay or a filter
    cu = jnp.concatenate([jnp.zeros((m, n), dt), ci], axis=1)
    q = cza.T @ (wz[:, None] * cza) + w.r * cu.T @ cu
    rr = dza.T @ (wz[:, None] * dza) + w.r * (di.T @ di + w.r_command * jnp.eye(m, dtype=dt))
    s = cza.T @ (wz[:, None] * dza) + w.r * cu.T @ di
    P = dare(a, b, q, rr, s)
    F = dare_gain(a, b, rr, s, P)
    # Kalman filter: the disturbance's Qd on the plant; the fictitious input noise on the
    # commands (b: the first register, or the plant input without delay); white sensor noise
    wn = jnp.zeros((na, na), dt).at[:n, :n].set(qd) + w.input_noise * b @ b.T
    v = jnp.diag((w.noise * jnp.asarray(y_open, dt)) ** 2)
    S = dare(a.T, ca.T, wn, v)
    L = S @ ca.T @ jnp.linalg.inv(ca @ S @ ca.T + v)
    il = jnp.eye(na, dtype=dt) - L @ ca
    af = a - b @ F
    Ac, Bc, Cc, Dc = af @ il, af @ L, -F @ il, -F @ L
    if rolloff is not None:
        # the low-pass is part of the compensator: v -> filter -> u (it commutes with the
        # delay register that delay_compensator puts after it: both act channel by channel)
        fa, fb, fc = rolloff_filter(rolloff[0], rolloff[1], fs.delta, m)
        nf = fa.shape[0]
        Ac = jnp.block([[Ac, jnp.zeros((na, nf), dt)], [fb @ Cc, fa]])
        Bc = jnp.concatenate([Bc, fb @ Dc], axis=0)
        Cc = jnp.concatenate([jnp.zeros((m, na), dt), fc], axis=1)
        Dc = jnp.zeros((m, p), dt)
    N = int(N)

    def rep(x):
        return jnp.broadcast_to(x, (N,) + x.shape)

    tau = fs.delta * N
    return Compensator(Ac=rep(Ac), Bc=rep(Bc), Cc=rep(Cc), Dc=rep(Dc), tau=tau)


def margins(fs, comp: Compensator, delay: int = 1, scales=(0.5, 0.71, 1.0, 1.41, 2.0), extra_delay: int = 1,
            early_exit: bool = False):
    """Spectral radii of the loop of the undelayed ``comp`` at each gain scale (all channels at
    once) with ``delay`` steps, and at 1x with ``delay + extra_delay`` steps (balanced coordinates).

    ``early_exit``: check the scales from 1 outwards (1, then each pair ``g`` and ``1/g`` in
    order of distance from 1, then the extra delay) and stop at the first unstable loop;
    the radii not computed are NaN.  Enough for :func:`gain_margin_of` and ``stable_all``.

    Returns:
        dict ``scales`` (list), ``spectral_radius`` (per scale), ``spectral_radius_extra_delay``,
        ``extra_delay_steps``, ``stable_all`` (every one below 1) and ``decay_rate_min`` (1/s,
        ``-ln(max radius) / tau`` over every loop checked; None unless ``stable_all``).
    """
    from .compensator import delay_compensator, scale_compensator
    from .loop import closed_loop_periodic
    from .sampling import balanced_monodromy

    def rho(c):
        mono = closed_loop_periodic(fs, c)[1]
        r = float(np.max(np.abs(np.linalg.eigvals(np.asarray(balanced_monodromy(fs, mono))))))
        return r if np.isfinite(r) else float("inf")

    c1 = delay_compensator(comp, delay)
    scales = [float(k) for k in scales]
    radii = [float("nan")] * len(scales)
    order = sorted(range(len(scales)), key=lambda i: abs(np.log(scales[i])))
    failed = False
    for i in order:
        radii[i] = rho(scale_compensator(c1, scales[i]))
        if early_exit and not radii[i] < 1.0:
            failed = True
            break
    rx = float("nan") if failed else rho(delay_compensator(comp, delay + int(extra_delay)))
    ok = (not failed) and all(r < 1.0 for r in radii) and rx < 1.0
    # the slowest decay over every loop checked, 1/s (the robustness floor of tune_robust)
    worst = max([r for r in radii if np.isfinite(r)] + ([rx] if np.isfinite(rx) else []))
    decay = float(-np.log(worst) / float(comp.tau)) if ok else None
    # JSON has no inf/nan: None for a radius that overflowed or was not computed
    clean = [r if np.isfinite(r) else None for r in radii]
    return dict(scales=scales, spectral_radius=clean, spectral_radius_extra_delay=rx if np.isfinite(rx) else None,
                extra_delay_steps=int(extra_delay), stable_all=bool(ok), decay_rate_min=decay)


def disk_margin_of_loop(a_p, b_p, c_p, a_k, b_k, c_k, d_k, delta: float, freqs_hz) -> dict:
    """Balanced disk margin (skew 0) of the discrete loop broken at the plant input (concrete).

    Plant ``x+ = a_p x + b_p u``, ``y = c_p x``; compensator ``u = K(z) y`` (positive feedback, as
    every compensator of the package), so the loop is ``L = -K P`` and ``S = (I + L)^-1``.  The
    margin is the unstructured bound ``alpha = 1 / max_w sigma_max(S - I / 2)`` over the grid:
    the loop stays stable for every simultaneous perturbation of the inputs inside the disk of
    that size (each channel independently, or coupled), which bounds the multi-loop (mu) disk
    margin from below and equals it for one loop.  Disk-based gain margin
    ``(1 + alpha / 2) / (1 - alpha / 2)`` (inf for ``alpha >= 2``), phase margin ``2 atan(alpha / 2)``.

    Args:
        a_p (n, n), b_p (n, m), c_p (p, n): the sampled plant; a_k (k, k), b_k (k, p), c_k (m, k),
            d_k (m, p): the compensator as it runs; delta: sample time, s; freqs_hz: (F,) grid.

    Returns:
        dict ``alpha``, ``gain_margin`` (factor), ``gain_margin_db``, ``phase_margin_deg``, ``f_hz``
        (where the minimum is), ``alpha_per_frequency`` (list).
    """
    a_p, b_p, c_p, a_k, b_k, c_k, d_k = (np.asarray(x) for x in (a_p, b_p, c_p, a_k, b_k, c_k, d_k))
    m = b_p.shape[1]
    eye_m = np.eye(m)
    alpha = []
    for f in np.asarray(freqs_hz, dtype=float):
        z = np.exp(2j * np.pi * f * delta)
        P = c_p @ np.linalg.solve(z * np.eye(a_p.shape[0]) - a_p, b_p)
        K = (c_k @ np.linalg.solve(z * np.eye(a_k.shape[0]) - a_k, b_k) if a_k.shape[0] else 0.0) + d_k
        S = np.linalg.inv(eye_m - K @ P)
        alpha.append(1.0 / np.linalg.norm(S - 0.5 * eye_m, 2))
    alpha = np.asarray(alpha)
    i = int(np.argmin(alpha))
    a = float(alpha[i])
    gm = (1 + a / 2) / (1 - a / 2) if a < 2 else float("inf")
    return dict(alpha=a, gain_margin=gm, gain_margin_db=float(20 * np.log10(gm)) if np.isfinite(gm) else None,
                phase_margin_deg=float(np.degrees(2 * np.arctan(a / 2))), f_hz=float(np.asarray(freqs_hz)[i]),
                alpha_per_frequency=alpha.tolist())


def disk_margin(fs, comp: Compensator, delay: int = 1, n_freq: int = 600) -> dict:
    """:func:`disk_margin_of_loop` of the undelayed time-invariant ``comp`` with ``delay`` steps on
    the sampled plant ``fs`` (balanced coordinates), on a log grid from 1 Hz to 0.999 of the
    Nyquist frequency plus every lightly damped plant pole's frequency (the peaks)."""
    from .compensator import delay_compensator

    phi, gam, _, c, _ = (np.asarray(x) for x in balanced(fs))
    ck = delay_compensator(comp, delay)
    d = float(fs.delta)
    f_nyq = 0.5 / d
    lam = np.linalg.eigvals(phi)
    f_poles = np.abs(np.angle(lam)) / (2 * np.pi * d)
    f_poles = f_poles[(f_poles > 1.0) & (f_poles < 0.999 * f_nyq)]
    grid = np.unique(np.concatenate([np.logspace(0, np.log10(0.999 * f_nyq), int(n_freq)), f_poles]))
    out = disk_margin_of_loop(phi, gam, c, np.asarray(ck.Ac[0]), np.asarray(ck.Bc[0]), np.asarray(ck.Cc[0]),
                              np.asarray(ck.Dc[0]), d, grid)
    out.pop("alpha_per_frequency")
    out["n_frequencies"] = int(grid.size)
    return out


# ----------------------------------------------------------------------------- LQR bound


def lqr_gain_response(ev, W, f_band, r, *, weights=None):
    """Continuous full-state LQR of the shaped evaluation plant at voltage weight ``r``.

    Cost ``int z^T Wz z + r u^T u`` with ``Wz`` = ``weights`` (default: each base-force row
    over its open-loop variance, nothing else), ``z = Cz x + Dzu u`` incl. the shaping
    filter's feed-through.  Balanced coordinates (``ev.scale``).

    Args:
        ev: :class:`~jaxplat.plant.evalplant.EvalPlant`; W: (q, q) noise intensity, N^2 s;
            f_band: disturbance band edge, Hz; r: voltage weight, 1/V^2.
        weights: optional (p + 6,) diagonal of ``Wz`` (absolute).

    Returns:
        ``(z_rms (p + 6,), u_rms (m,), z_open (p + 6,))`` of the stationary loop.
    """
    filt = band_limit_filter(f_band, q=ev.plant.E.shape[1])
    pl = shaped_plant(ev.plant, filt)
    dt = pl.A.dtype
    nf = filt.Af.shape[0]
    s = jnp.concatenate([ev.scale, jnp.ones(nf, dtype=dt)])
    A = pl.A * s[None, :] / s[:, None]
    B = pl.B / s[:, None]
    E = pl.E / s[:, None]
    Cz = jnp.concatenate([ev.Cz, ev.Dzw @ jnp.asarray(filt.Cf, dt)], axis=1) * s[None, :]
    Dzu = ev.Dzu
    W = jnp.asarray(W, dt)
    qn = E @ W @ E.T
    x_open = clyap(A, qn)
    z_open = jnp.sqrt(jnp.maximum(jnp.diag(Cz @ x_open @ Cz.T), 0.0))
    p = ev.plant.C.shape[0]
    if weights is None:
        weights = jnp.zeros(Cz.shape[0], dt).at[p + 3:p + 6].set(1.0 / z_open[p + 3:p + 6] ** 2)
    m = B.shape[1]
    q = Cz.T @ (weights[:, None] * Cz)
    rr = r * jnp.eye(m, dtype=dt) + Dzu.T @ (weights[:, None] * Dzu)
    sx = Cz.T @ (weights[:, None] * Dzu)
    X = care(A, B, q, rr, sx)
    K = care_gain(B, rr, sx, X)
    xc = clyap(A - B @ K, qn)
    gz = Cz - Dzu @ K
    z = jnp.sqrt(jnp.maximum(jnp.diag(gz @ xc @ gz.T), 0.0))
    u = jnp.sqrt(jnp.maximum(jnp.diag(K @ xc @ K.T), 0.0))
    return z, u, z_open


def lqr_bound(ev, W, f_band, v_limit, *, log_r_range=(-12.0, 6.0), tol: float = 0.005, max_iter: int = 40,
              weights=None) -> dict:
    """The full-state LQR bound at a voltage: ``r`` such that the worst 3-sigma voltage is ``v_limit``.

    The worst voltage falls monotonically as ``r`` grows; the root of ``log v3(log10 r) =
    log v_limit`` is bracketed in ``log_r_range`` and found by the Illinois variant of
    regula falsi (concrete; one CARE and two Lyapunov solves per iterate,
    :func:`lqr_gain_response`).  When even the smallest ``r`` needs less than ``v_limit``
    (full authority: the disturbance is cancelled with fewer volts) the bound is that
    loop, flagged ``voltage_saturated``.

    Returns:
        dict ``r``, ``voltage_3sigma_v``, ``attenuation_db`` (per ``z`` row), the worst-axis
        ``sensor_attenuation_db_min``, ``rwa_attenuation_db``, ``base_force_attenuation_db``,
        ``iterations``, ``converged``, ``voltage_saturated``.
    """
    f = jax.jit(lambda r: lqr_gain_response(ev, W, f_band, r, weights=weights))
    p = ev.plant.C.shape[0]
    target = float(np.log(float(v_limit)))

    def g(lr):
        z, u, z0 = f(10.0 ** lr)
        v = 3 * float(jnp.max(u))
        return (float(np.log(v)) - target if v > 0 and np.isfinite(v) else np.nan), (z, u, z0)

    a, b = (float(x) for x in log_r_range)
    ga, out_a = g(a)
    gb, out_b = g(b)
    saturated = bool(np.isfinite(ga) and ga < 0)
    it, ok = 2, False
    if saturated or not (np.isfinite(ga) and np.isfinite(gb)) or gb > 0:
        x, out = (a, out_a) if saturated or not np.isfinite(gb) or gb > 0 else (b, out_b)
    else:
        side = 0
        x, out = a, out_a
        while it < max_iter:
            x = b - gb * (b - a) / (gb - ga)
            gx, out = g(x)
            it += 1
            if not np.isfinite(gx):
                x = 0.5 * (a + b)
                gx, out = g(x)
                it += 1
            if abs(gx) <= tol:
                ok = True
                break
            if gx > 0:  # too much voltage: r must grow
                a, ga = x, gx
                if side == -1:
                    gb *= 0.5
                side = -1
            else:
                b, gb = x, gx
                if side == 1:
                    ga *= 0.5
                side = 1
    z, u, z0 = (np.asarray(v) for v in out)
    att = 20 * np.log10(z0 / z)
    return dict(r=float(10.0**x), voltage_3sigma_v=float(3 * u.max()), attenuation_db=att.tolist(),
                sensor_attenuation_db_min=float(att[:p].min()), rwa_attenuation_db=float(att[p:p + 3].min()),
                base_force_attenuation_db=float(att[p + 3:p + 6].min()), iterations=int(it), converged=bool(ok),
                voltage_saturated=saturated)


# ----------------------------------------------------------------------------- reduction


def _bt_stable(a, b, c, k):
    """Square-root balanced truncation of a Schur-stable ``(a, b, c)`` to ``k`` states; ``(T, Ti, hsv)``."""
    gp = np.asarray(dlyap(jnp.asarray(a), jnp.asarray(b @ b.T)))
    gq = np.asarray(dlyap(jnp.asarray(a.T), jnp.asarray(c.T @ c)))

    def factor(g):
        wv, vv = np.linalg.eigh(0.5 * (g + g.T))
        return vv * np.sqrt(np.maximum(wv, 0.0))[None, :]

    lp, lq = factor(gp), factor(gq)
    u, hsv, vt = np.linalg.svd(lq.T @ lp)
    sk = np.where(hsv[:k] > 0, hsv[:k], 1.0) ** -0.5
    return lp @ vt[:k].T * sk[None, :], (sk[:, None] * u[:, :k].T) @ lq.T, hsv


def balanced_truncation(comp: Compensator, order: int) -> tuple[Compensator, np.ndarray]:
    """Balanced truncation of a time-invariant compensator to ``order`` states.

    The unstable part (eigenvalues of ``Ac`` on or outside the unit circle; the robust LQG
    compensators have a few) is kept exactly: an ordered real Schur form and a Sylvester
    solve split ``Ac`` into ``blkdiag(A_u, A_s)``; the stable part is reduced by
    square-root balanced truncation (gramians ``P = A P A^T + B B^T``,
    ``Q = A^T Q A + C^T C`` by :func:`jaxplat.kernels.linalg.dlyap`, ``T = Lp V S^-1/2`` from the SVD
    of ``Lq^T Lp``; error bound ``2 sum`` of the dropped Hankel singular values).  ``Dc``
    is kept.  Concrete (NumPy/SciPy): a reduction is done once, after the design.

    Returns:
        ``(reduced compensator, Hankel singular values of the stable part)``.

    Raises:
        ValueError: a periodic compensator, or ``order`` outside ``n_unstable .. nc``.
    """
    import scipy.linalg as sla

    Ac, Bc, Cc, Dc = (np.asarray(x) for x in (comp.Ac, comp.Bc, comp.Cc, comp.Dc))
    if Ac.shape[0] > 1 and not all(np.allclose(x, x[:1]) for x in (Ac, Bc, Cc, Dc)):
        raise ConfigError("balanced_truncation needs a time-invariant compensator (same matrices for every l)")
    a, b, c, d = Ac[0], Bc[0], Cc[0], Dc[0]
    nc = a.shape[0]
    # diagonal similarity first (LAPACK's balancing): the LQG realisation inherits the
    # plant's scaling (the AA-filter rows reach 1e13 in the sampling's coordinates), and the
    # Schur reordering below is meaningless at a condition number of 1e30
    _, (sc, _) = sla.matrix_balance(a, permute=False, separate=True)
    a, b, c = a * sc[None, :] / sc[:, None], b / sc[:, None], c * sc[None, :]
    # unstable block first (a = z t z^T); the margin 1e-6 keeps the many lightly damped
    # estimator poles at |z| ~ 1 - 1e-4 out of the "unstable" block despite the reordering's rounding
    t, z, nu = sla.schur(a, output="real", sort=lambda re, im: re * re + im * im > (1.0 + 1e-6) ** 2)
    order = int(order)
    if not nu <= order <= nc:
        raise DesignError(f"order must be in {nu}..{nc} (the compensator has {nu} unstable states), got {order}")
    # block-diagonalise: [[I, X], [0, I]]^-1 t [[I, X], [0, I]] = blkdiag(t11, t22) for t11 X - X t22 = -t12
    x = sla.solve_sylvester(t[:nu, :nu], -t[nu:, nu:], -t[:nu, nu:]) if 0 < nu < nc else np.zeros((nu, nc - nu))
    tr = np.eye(nc)
    tr[:nu, nu:] = x
    tri = np.eye(nc)
    tri[:nu, nu:] = -x
    a2 = tri @ t @ tr
    b2 = tri @ z.T @ b
    c2 = c @ z @ tr
    au, bu, cu = a2[:nu, :nu], b2[:nu], c2[:, :nu]
    as_, bs, cs = a2[nu:, nu:], b2[nu:], c2[:, nu:]
    T, Ti, hsv = _bt_stable(as_, bs, cs, order - nu)
    ar = np.block([[au, np.zeros((nu, order - nu))], [np.zeros((order - nu, nu)), Ti @ as_ @ T]])
    br = np.concatenate([bu, Ti @ bs], axis=0)
    cr = np.concatenate([cu, cs @ T], axis=1)
    N = Ac.shape[0]

    def rep(v):
        return jnp.broadcast_to(jnp.asarray(v), (N,) + v.shape)

    return Compensator(Ac=rep(ar), Bc=rep(br), Cc=rep(cr), Dc=rep(d), tau=comp.tau), hsv


# ----------------------------------------------------------------------------- robust tuning

#: Gain scales of the margin check (all channels at once): the acceptance's five and the
#: edges of the 1.25x and 1.5x margins of the Pareto front.
MARGIN_SCALES = (0.5, 0.667, 0.71, 0.8, 1.0, 1.25, 1.41, 1.5, 2.0)


def gain_margin_of(scales, radii) -> float:
    """Largest ``g`` in (1, 1.25, 1.41, 1.5, 2) such that every scale in ``[1/g, g]`` (of those
    checked) is stable; 1.0 when only the nominal loop is, 0.0 when not even that.  A radius
    of None (not computed, or overflowed) counts as unstable."""
    st = {round(float(k), 3): r is not None and float(r) < 1.0 for k, r in zip(scales, radii, strict=True)}
    if not st.get(1.0, False):
        return 0.0
    best = 1.0
    for g in (1.25, 1.41, 1.5, 2.0):
        inside = [k for k in st if 1.0 / g - 1e-3 <= k <= g + 1e-3]
        if all(st[k] for k in inside):
            best = g
        else:
            break
    return best


#: The candidate family of the robust tuning (docs/synthesis.md): LQG with loop-transfer
#: recovery at the actuators (input noise), a design sensor noise and a roll-off in the
#: compensator.  Measured on the paper geometry: the textbook LQG (no roll-off, 10 % noise)
#: is unstable at 0.5x, 2x and with one extra step of delay at every voltage weight.
ROBUST_FAMILY = dict(r=(3e-4, 1e-3, 3e-3, 5e-3, 1e-2), noise=(3.0,), input_noise=(3.0,), rolloff_hz=(250.0,))

#: Slowest closed-loop decay rate, 1/s, required at every gain scale of [0.5, 2] and with the
#: extra delay (the robust study's ``robust.decay_rate_2x_min``).  Measured: the robust LQG with
#: r = 3e-3 was stable at 2x on the nominal platform with 0.61 1/s, and on 15 of 32 scattered
#: platforms only; the floor keeps such near-critical designs out.
DECAY_RATE_MIN = 1.5


def tune_robust(fs, z_open, y_open, N: int, delay: int, v_limit: float, *, family=None, base=1.0, rwa=1.0,
                evaluate=None, log=None, decay_min: float = DECAY_RATE_MIN) -> dict:
    """Robust H2 tuning: the best LQG of ``family`` that is stable at every gain scale of
    ``[0.5, 2]`` (:data:`MARGIN_SCALES`) and with one extra fast step of delay, every loop
    decaying at ``decay_min`` 1/s or faster, within ``v_limit``.

    Every candidate (the grid of ``family``, a dict of tuples over the :class:`H2Weights`
    fields) is designed (:func:`lqg_compensator`), checked (:func:`margins`) and judged by
    ``evaluate(comp) -> dict`` (the caller's evaluation on the plant, e.g. the studies'
    ``assess``; it must give ``base_force_attenuation_db``, ``rwa_attenuation_db`` and
    ``voltage_3sigma_v`` for stable loops).  The score is the worst of base-force and RWA
    attenuation over the acceptance's 15 / 6 dB (``min(base - 15, rwa - 6)``).

    Returns:
        dict ``best`` (index or None), ``ranked`` (the robust candidates' indices, best first),
        ``candidates`` (list of dicts: weights, margins (early exit), evaluation,
        ``gain_margin``, ``robust``, ``score`` or None) and ``compensators`` (undelayed).
    """
    import itertools

    family = dict(ROBUST_FAMILY if family is None else family)
    keys = list(family)
    design = jax.jit(lqg_compensator, static_argnames=("N", "delay"))
    cands, comps = [], []
    for vals in itertools.product(*(family[k] for k in keys)):
        kw = dict(zip(keys, vals, strict=True))
        w = H2Weights(base=base, rwa=rwa, **kw)
        comp = design(fs, w, z_open, y_open, N=N, delay=delay)
        ok = bool(np.all(np.isfinite(np.asarray(comp.Ac))))
        mg = margins(fs, comp, delay, scales=MARGIN_SCALES, early_exit=True) if ok else None
        ev = evaluate(comp) if ok else {}
        gm = gain_margin_of(mg["scales"], mg["spectral_radius"]) if mg else 0.0
        robust = bool(mg and mg["stable_all"] and gm >= 2.0 and mg["decay_rate_min"] >= decay_min)
        fits = ev.get("voltage_3sigma_v", np.inf) <= v_limit
        score = (min(ev["base_force_attenuation_db"] - 15.0, ev["rwa_attenuation_db"] - 6.0)
                 if ("base_force_attenuation_db" in ev and robust and fits) else None)
        cands.append(dict(weights={k: float(v) for k, v in kw.items()}, margins=mg, gain_margin=gm,
                          robust=robust, evaluation=ev, score=score))
        comps.append(comp)
        if log is not None:
            log("robust H2 candidate %s: gain margin %.2f, base %.2f dB, RWA %.2f dB, %.2f V", kw, gm,
                ev.get("base_force_attenuation_db", np.nan), ev.get("rwa_attenuation_db", np.nan),
                ev.get("voltage_3sigma_v", np.nan))
    ranked = sorted((i for i, c in enumerate(cands) if c["score"] is not None), key=lambda i: -cands[i]["score"])
    return dict(best=ranked[0] if ranked else None, ranked=ranked, candidates=cands, compensators=comps)
