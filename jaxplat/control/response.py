"""Closed-loop response of the POF-controlled platform: time simulation, covariance, FRF, H2.

Conventions (paper Sec. 5.1, Eq. 48-54).  The continuous plant is
``x' = A x + B u + E w``, ``y = C x`` (:class:`~jaxplat.plant.statespace.Plant`).  The
output is sampled at ``t = k tau``; ``tau`` is split into ``N`` sub-intervals of
``Delta = tau / N``; the periodic-output-feedback gains ``K`` have shape
``(N, m, p)`` and on the ``l``-th sub-interval ``u(t) = K[l] @ y(k tau)`` (held,
Eq. 49).  ``K = 0`` is the open loop.

Disturbance ("band-limited white noise", see :mod:`jaxplat.plant.disturbance`): the
``q`` components are white with two-sided intensity ``W`` (N^2 s), realised as
one Gaussian sample per fast step ``Delta``, held over the step, covariance
``W / Delta``.  Both ``u`` and ``w`` are therefore piecewise constant on the fast
grid and the fast-rate (Delta) system

    x_{j+1} = Phi x_j + Gamma u_j + Gamma_w w_j,      Phi = e^{A Delta}   (Eq. 51)

is *exact* (zero-order hold).  Everything here -- the time simulation, the
steady-state covariance and the frequency response -- uses this same exact
model, so they agree to statistical accuracy.  "Sensor RMS" is the RMS of ``y``
over the fast instants ``k tau + l Delta`` (the inter-sample ripple is not
included).

Lifting over one period (Eq. 53-54).  With ``M_0 = I``,
``M_{l+1} = Phi M_l + Gamma K_l C`` the state at sub-instant ``l`` is

    x_{k,l} = M_l x_k + n_l,     n_{l+1} = Phi n_l + Gamma_w w_{k,l},  n_0 = 0,

and ``A_cl = M_N = Phi^N + Gamma_tau K C`` (Eq. 54).

All functions are pure JAX (no Python control flow on traced values; ``lax.scan``
for time loops) and work under ``jit``/``grad``/``vmap``; the number of
sub-intervals ``N`` is static (``K.shape[0]``).  The numerical entry points are
wrapped in ``jax.jit`` (compiled once per shape; calling them eagerly would
dispatch the scans and ``expm`` op by op), which composes with an outer
``jit``/``grad``/``vmap``.  Nothing here enables float64;
validate in float64 (the plant spans 1e-4 .. 1e6).  :func:`psd` is a NumPy/SciPy
helper for plotting only.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import ConfigError
from ..kernels.linalg import clyap, dlyap
from ..plant.statespace import Plant
from .controllers import pof_compensator
from .loop import output_rows, periodic_covariance
from .sampling import fast_system

__all__ = [
    "SimResult",
    "CovarianceResult",
    "simulate_pof",
    "steady_state_covariance",
    "attenuation_db",
    "h2_norm",
    "h2_norm_discrete",
    "frf",
    "frf_discrete",
    "pof_frf",
    "psd",
]


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------


def _fast_system(plant: Plant, tau, N: int):
    """``Phi, Gamma_u, Gamma_w`` of the plant at ``Delta = tau / N`` (the one fast-rate sampling)."""
    fs = fast_system(plant, tau, N, 0.0, noise="none")
    return fs.Phi, fs.Gamma, fs.Gamma_w


def _lift_maps(phi, gu, c, k):
    """``M_l`` for l = 0..N (``(N+1, n, n)``); ``M_N = A_cl`` (Eq. 54)."""
    n = phi.shape[0]

    def step(mm, kl):
        nxt = phi @ mm + gu @ kl @ c
        return nxt, mm

    m_last, ms = jax.lax.scan(step, jnp.eye(n, dtype=phi.dtype), k)
    return jnp.concatenate([ms, m_last[None]], axis=0)


def _phi_powers(phi, n_pow):
    """``[I, Phi, ..., Phi^{n_pow-1}]`` -> (n_pow, n, n)."""

    def step(p, _):
        return phi @ p, p

    _, ps = jax.lax.scan(step, jnp.eye(phi.shape[0], dtype=phi.dtype), None, length=n_pow)
    return ps


# ---------------------------------------------------------------------------
# time simulation
# ---------------------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SimResult:
    """Output of :func:`simulate_pof`; all series on the fast grid ``t_j = j Delta``.

    Attributes:
        t: (T,) fast instants ``k tau + l Delta``, s.
        x: (T, n) states at the fast instants (``None`` if not stored).
        y: (T, p) sensor outputs ``C x``, V.
        u: (T, m) actuator voltages held on ``[t_j, t_j + Delta)``, V.
        x_final: (n,) state after the last step (at ``T Delta``), to continue a run.
    """

    t: jax.Array
    x: jax.Array | None
    y: jax.Array
    u: jax.Array
    x_final: jax.Array


@functools.partial(jax.jit, static_argnames=("store_states",))
def simulate_pof(plant: Plant, K, tau, w, x0=None, store_states: bool = True) -> SimResult:
    """Time simulation of the POF closed loop under a held disturbance.

    Exact discretisation at the fast step ``Delta = tau / N`` (ZOH for ``u`` and
    ``w``, both constant on each fast step), ``lax.scan`` over output periods
    with the ``N`` sub-steps in an inner ``lax.scan``:

        y_k = C x_{k,0};   u_{k,l} = K_l y_k   (Eq. 49, 52)
        x_{k,l+1} = Phi x_{k,l} + Gamma u_{k,l} + Gamma_w w_{k,l}   (Eq. 51)

    Args:
        plant: continuous :class:`Plant` (n states, m inputs, p outputs, q disturbances).
        K: (N, m, p) periodic gains, V/V (zeros = open loop).
        tau: output-sampling period, s.
        w: (n_periods * N, q) disturbance samples, one per fast step (N, N m), e.g.
            ``band_limited_white_noise(key, n_periods * N, tau / N, W)``.
        x0: (n,) initial state (default zeros).
        store_states: static; if False, ``x`` is not returned (saves memory).

    Returns:
        :class:`SimResult` with ``T = n_periods * N`` samples.
    """
    K = jnp.asarray(K)
    n_sub = K.shape[0]
    w = jnp.asarray(w)
    if w.ndim != 2 or w.shape[0] % n_sub != 0:
        raise ConfigError(f"w must have shape (n_periods * N, q) with N = {n_sub}; got {w.shape}")
    n_periods = w.shape[0] // n_sub
    dt = tau / n_sub
    phi, gu, gw = _fast_system(plant, tau, n_sub)
    c = plant.C
    dtype = phi.dtype
    x0 = jnp.zeros(phi.shape[0], dtype=dtype) if x0 is None else jnp.asarray(x0, dtype=dtype)
    wp = w.reshape(n_periods, n_sub, w.shape[1])

    def period(x, w_k):
        y_k = c @ x

        def sub(xl, inp):
            kl, wl = inp
            ul = kl @ y_k
            xn = phi @ xl + gu @ ul + gw @ wl
            out = (xl, c @ xl, ul) if store_states else (c @ xl, ul)
            return xn, out

        x_next, outs = jax.lax.scan(sub, x, (K, w_k))
        return x_next, outs

    x_final, outs = jax.lax.scan(period, x0, wp)
    n_total = n_periods * n_sub
    flat = [o.reshape((n_total,) + o.shape[2:]) for o in outs]
    if store_states:
        xs, ys, us = flat
    else:
        xs = None
        ys, us = flat
    t = jnp.arange(n_total, dtype=dtype) * dt
    return SimResult(t=t, x=xs, y=ys, u=us, x_final=x_final)


# ---------------------------------------------------------------------------
# steady-state covariance
# ---------------------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CovarianceResult:
    """Output of :func:`steady_state_covariance` (stationary periodic regime).

    Attributes:
        state_cov: (N, n, n) state covariance ``P_l`` at sub-instants ``k tau + l Delta``.
        sensor_cov: (p, p) time-averaged sensor covariance ``(1/N) sum_l C P_l C^T``, V^2.
        sensor_rms: (p,) RMS of each sensor over the fast instants, V.
        sensor_peak: (p,) peak estimate ``3 max_l sigma_{y,l}``, V.
        actuator_rms: (m,) RMS of each actuator voltage ``u_l = K_l C x_k``
            (time average over the N sub-intervals), V.
        actuator_rms_per_sub: (N, m) RMS of ``u`` on each sub-interval, V.
        actuator_peak: (m,) peak estimate ``3 max_l sigma_{u,l}``, V.
        output_cov: (r, r) time-averaged covariance of ``z = Cz x + Dz u`` (or None).
        output_rms: (r,) RMS of ``z`` (or None).
        output_peak: (r,) ``3 max_l sigma_{z,l}`` (or None).
        spectral_radius: spectral radius of ``A_cl`` (Eq. 54).
        stable: ``spectral_radius < 1``.  When False every covariance/RMS/peak
            above is ``+inf`` (never a silently wrong finite number).
    """

    state_cov: jax.Array
    sensor_cov: jax.Array
    sensor_rms: jax.Array
    sensor_peak: jax.Array
    actuator_rms: jax.Array
    actuator_rms_per_sub: jax.Array
    actuator_peak: jax.Array
    output_cov: jax.Array | None
    output_rms: jax.Array | None
    output_peak: jax.Array | None
    spectral_radius: jax.Array
    stable: jax.Array


def _sqrt_pos(v):
    """``sqrt(max(v, 0))`` with a finite derivative at 0 (double where)."""
    pos = v > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, v, 1.0)), 0.0)


@jax.jit
def steady_state_covariance(plant: Plant, K, tau, W, Cz=None, Dz=None) -> CovarianceResult:
    """Exact stationary covariance of the POF loop under held white noise.

    Same model as :func:`simulate_pof`, evaluated on the package's one sampled-loop
    stack: the POF gains as the periodic compensator
    :func:`~jaxplat.control.controllers.pof_compensator` (a register holds ``y(k tau)``),
    the plant at ``Delta = tau / N`` by the one fast-rate sampling
    (:func:`~jaxplat.control.sampling.fast_system`, held noise: covariance ``W / Delta``
    per step) and the one periodic covariance
    (:func:`~jaxplat.control.loop.periodic_covariance`): with ``xi = [x; s]`` and the
    per-step closed loop ``A_l``, ``Xi_0 = dlyap(M, Q_tau)`` for the monodromy ``M`` and
    the noise ``Q_tau`` accumulated over one period, ``Xi_{l+1} = A_l Xi_l A_l^T + Qd``.
    Then at sub-instant ``l`` (``P_l`` the plant block of ``Xi_l``)

        cov(y_l) = C P_l C^T,  u_l = [Dc_l C, Cc_l] xi_l = K_l y(k tau),
        z_l = Cz x_l + Dz u_l.

    (Equivalently, with ``M_l`` the state maps of the lifted system, Eq. 54,
    ``P_l = M_l X_0 M_l^T + S_l``: tests/pof_oracle.py, the independent check.)

    RMS values are over the fast instants (time average of the N sub-instant
    variances); peaks are ``3 sigma`` at the worst sub-instant (a Gaussian
    ~99.7 % bound, not a maximum).

    Stability: if the period map has spectral radius >= 1 there is no stationary
    regime.  Then ``stable`` is False and all second-moment outputs are ``+inf``;
    the Lyapunov solve is fed a harmless matrix in that branch so neither the
    values nor their gradients (zero there) contain NaN.  The stability test is
    not differentiated.  In an optimisation objective use e.g.
    ``jnp.where(res.stable, jnp.sum(res.sensor_rms**2), penalty)`` (the gradient
    is then finite everywhere), or keep the iterate stable with a barrier on
    ``spectral_radius``.

    Args:
        plant: continuous :class:`Plant`.
        K: (N, m, p) POF gains, V/V.
        tau: output period, s.
        W: disturbance intensity, two-sided, N^2 s: scalar (same for all q),
            ``(q,)`` diagonal or ``(q, q)``.  E.g. ``white_noise_intensity(1, 1000)``.
        Cz: optional (r, n) performance-output matrix, ``z = Cz x + Dz u``
            (e.g. RWA displacement, base force).
        Dz: optional (r, m) feed-through of ``u`` into ``z`` (default 0).

    Returns:
        :class:`CovarianceResult`.  Differentiable in ``plant``, ``K``, ``tau``,
        ``W``, ``Cz``, ``Dz`` (through :func:`~jaxplat.kernels.linalg.dlyap`'s adjoint).
    """
    K = jnp.asarray(K)
    fs = fast_system(plant, tau, K.shape[0], W, Cz=Cz, Dzu=Dz, noise="held")
    comp = pof_compensator(K, tau)
    xs, rho, stable = periodic_covariance(fs, comp)
    gy, gu, gz = output_rows(fs, comp)
    n = plant.A.shape[0]

    def stats(g, per_instant=True):
        cov_l = jnp.einsum("lri,lij,lsj->lrs", g, xs, g) if per_instant else jnp.einsum("ri,lij,sj->lrs", g, xs, g)
        var_l = jnp.diagonal(cov_l, axis1=1, axis2=2)  # (N, r)
        cov = jnp.mean(cov_l, axis=0)
        return cov, _sqrt_pos(jnp.diagonal(cov)), 3.0 * _sqrt_pos(jnp.max(var_l, axis=0)), _sqrt_pos(var_l)

    y_cov, y_rms, y_peak, _ = stats(gy, per_instant=False)
    _, u_rms, u_peak, u_rms_l = stats(gu)
    z_cov = z_rms = z_peak = None
    if Cz is not None:
        z_cov, z_rms, z_peak, _ = stats(gz)
    inf = jnp.asarray(jnp.inf, dtype=xs.dtype)

    def guard(v):
        return None if v is None else jnp.where(stable, v, inf)

    return CovarianceResult(
        state_cov=guard(xs[:, :n, :n]),
        sensor_cov=guard(y_cov),
        sensor_rms=guard(y_rms),
        sensor_peak=guard(y_peak),
        actuator_rms=guard(u_rms),
        actuator_rms_per_sub=guard(u_rms_l),
        actuator_peak=guard(u_peak),
        output_cov=guard(z_cov),
        output_rms=guard(z_rms),
        output_peak=guard(z_peak),
        spectral_radius=rho,
        stable=stable,
    )


def attenuation_db(rms_open, rms_closed):
    """Attenuation ``20 log10(rms_open / rms_closed)``, dB (positive = reduction)."""
    return 20.0 * jnp.log10(jnp.asarray(rms_open) / jnp.asarray(rms_closed))


# ---------------------------------------------------------------------------
# H2 norms
# ---------------------------------------------------------------------------


def _input_matrix(plant: Plant, inputs: str):
    if inputs == "w":
        return plant.E
    if inputs == "u":
        return plant.B
    raise ConfigError(f"inputs must be 'w' or 'u'; got {inputs!r}")


@functools.partial(jax.jit, static_argnames=("inputs",))
def h2_norm(plant: Plant, inputs: str = "w"):
    """H2 norm of the continuous open-loop plant from ``w`` (or ``u``) to ``y``.

    ``||G||_2 = sqrt(trace(C X C^T))`` with the controllability Gramian
    ``A X + X A^T + E E^T = 0`` (:func:`jaxplat.kernels.linalg.clyap`: Cayley transform and
    doubling, O(n^3)).  ``A`` must be Hurwitz; otherwise the result is NaN.
    For white noise of intensity ``W = w0 I`` the output variance summed over
    the sensors is ``w0 ||G||_2^2``.

    Args:
        plant: continuous :class:`Plant`.
        inputs: ``'w'`` (disturbance, E) or ``'u'`` (actuators, B).

    Returns:
        Scalar H2 norm (output units per sqrt(input^2 s)).
    """
    b = _input_matrix(plant, inputs)
    x = clyap(plant.A, b @ b.T)
    x = 0.5 * (x + x.T)
    return jnp.sqrt(jnp.trace(plant.C @ x @ plant.C.T))


@jax.jit
def h2_norm_discrete(Phi, Gamma, C, D=None):
    """H2 norm of ``x+ = Phi x + Gamma v``, ``y = C x + D v``.

    ``sqrt(trace(C X C^T + D D^T))`` with ``Phi X Phi^T - X + Gamma Gamma^T = 0``
    (:func:`~jaxplat.kernels.linalg.dlyap`).  Same as ``control.norm(sys, 2)`` for a
    discrete system.  ``Phi`` must be Schur stable; otherwise the result is NaN (:func:`jaxplat.kernels.linalg.dlyap`).

    Args:
        Phi: (n, n).  Gamma: (n, r).  C: (p, n).  D: optional (p, r).

    Returns:
        Scalar.
    """
    x = dlyap(Phi, Gamma @ Gamma.T)
    val = jnp.trace(C @ x @ C.T)
    if D is not None:
        d = jnp.asarray(D)
        val = val + jnp.sum(d * d)
    return jnp.sqrt(val)


# ---------------------------------------------------------------------------
# frequency responses
# ---------------------------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("inputs",))
def frf(plant: Plant, freqs_hz, inputs: str = "w"):
    """Continuous open-loop frequency response ``C (j w I - A)^{-1} E`` (or ``B``).

    Args:
        plant: continuous :class:`Plant`.
        freqs_hz: (F,) frequencies, Hz.
        inputs: ``'w'`` (disturbance to sensor, V/N) or ``'u'`` (actuator to sensor, V/V).

    Returns:
        (F, p, q) (or (F, p, m)) complex array.
    """
    b = _input_matrix(plant, inputs)
    s = 2j * jnp.pi * jnp.asarray(freqs_hz)
    n = plant.A.shape[0]
    eye = jnp.eye(n)
    lhs = s[:, None, None] * eye[None] - plant.A[None]
    sol = jnp.linalg.solve(lhs, jnp.broadcast_to(b.astype(lhs.dtype), (s.shape[0],) + b.shape))
    return jnp.einsum("pn,fnq->fpq", plant.C.astype(lhs.dtype), sol)


@jax.jit
def frf_discrete(Phi, Gamma, C, freqs_hz, dt, D=None):
    """Discrete frequency response ``C (z I - Phi)^{-1} Gamma + D`` at ``z = e^{j w dt}``.

    Args:
        Phi: (n, n).  Gamma: (n, r).  C: (p, n).  freqs_hz: (F,), Hz.
        dt: sample time, s.  D: optional (p, r).

    Returns:
        (F, p, r) complex.
    """
    z = jnp.exp(2j * jnp.pi * jnp.asarray(freqs_hz) * dt)
    n = Phi.shape[0]
    lhs = z[:, None, None] * jnp.eye(n)[None] - Phi[None]
    rhs = jnp.broadcast_to(Gamma.astype(lhs.dtype), (z.shape[0],) + Gamma.shape)
    h = jnp.einsum("pn,fnr->fpr", C.astype(lhs.dtype), jnp.linalg.solve(lhs, rhs))
    if D is not None:
        h = h + jnp.asarray(D)[None]
    return h


@jax.jit
def pof_frf(plant: Plant, K, tau, freqs_hz, Cz=None, Dz=None):
    """Disturbance-to-sensor frequency response of the sampled-data POF loop.

    The closed loop is periodic (period ``tau``), so it has no single transfer
    function; this returns its time-invariant part (the zeroth harmonic of the
    harmonic transfer function), the gain from a held sinusoid
    ``w_j = e^{j w j Delta} w_hat`` at the fast rate to the component of the fast
    output sequence at the same frequency.

    Lifting over one period with the N held disturbance samples
    ``W_k = [w_{k,0}; ...; w_{k,N-1}]`` in and the N fast outputs
    ``Y_k = [y_{k,0}; ...; y_{k,N-1}]`` out:

        x_{k+1} = A_cl x_k + Bl W_k,     Bl = [Phi^{N-1} Gw, ..., Gw]
        Y_k     = Cl x_k + Dl W_k,       Cl = [C M_0; ...; C M_{N-1}],
        Dl[l, l'] = C Phi^{l-1-l'} Gw  (l' < l), else 0,

    ``H(z) = Cl (z I - A_cl)^{-1} Bl + Dl`` evaluated at ``z = e^{j w tau}``, and

        H_f(w) = (1/N) sum_{l,l'} e^{-j w l Delta} H_{l l'}(e^{j w tau}) e^{j w l' Delta}.

    With ``K = 0`` the lifted system is that of the LTI fast-rate system and
    ``H_f`` equals the ZOH-sampled open-loop FRF ``C (e^{j w Delta} I - Phi)^{-1} Gw``
    exactly.  Frequencies are meaningful up to the fast Nyquist ``1 / (2 Delta)``;
    the output also contains aliased components at ``w + 2 pi k / tau`` that
    ``H_f`` leaves out.

    Args:
        plant: continuous :class:`Plant`.
        K: (N, m, p) gains.  tau: output period, s.  freqs_hz: (F,) Hz.
        Cz, Dz: optional performance output ``z = Cz x + Dz u`` instead of ``y``
            ((r, n), (r, m)).

    Returns:
        (F, p, q) (or (F, r, q)) complex array.
    """
    K = jnp.asarray(K)
    n_sub = K.shape[0]
    dt = tau / n_sub
    phi, gu, gw = _fast_system(plant, tau, n_sub)
    c = plant.C
    n, q = gw.shape
    ms = _lift_maps(phi, gu, c, K)
    a_cl = ms[-1]
    ml = ms[:-1]
    kc = jnp.einsum("lmp,pn->lmn", K, c)
    if Cz is None:
        cz = c
        g = jnp.einsum("ri,lij->lrj", cz, ml)
    else:
        cz = jnp.asarray(Cz)
        g = jnp.einsum("ri,lij->lrj", cz, ml)
        if Dz is not None:
            g = g + jnp.einsum("rm,lmn->lrn", jnp.asarray(Dz), kc)
    pw = _phi_powers(phi, n_sub)  # Phi^0 .. Phi^{N-1}
    pg = jnp.einsum("lij,jq->liq", pw, gw)  # Phi^l Gw, (N, n, q)
    bl = pg[::-1]  # block l' : Phi^{N-1-l'} Gw
    lidx = jnp.arange(n_sub)
    diff = lidx[:, None] - 1 - lidx[None, :]  # l - 1 - l'
    dl = jnp.einsum("ri,abiq->abrq", cz, pg[jnp.clip(diff, 0, n_sub - 1)])
    dl = jnp.where((diff >= 0)[:, :, None, None], dl, 0.0)  # (N, N, r, q)

    om = 2.0 * jnp.pi * jnp.asarray(freqs_hz)
    z = jnp.exp(1j * om * tau)
    rot = jnp.exp(1j * om[:, None] * lidx[None, :] * dt)  # (F, N): e^{j w l Delta}
    # sum_{l'} Bl_{l'} e^{j w l' Delta}: (F, n, q)
    b_eff = jnp.einsum("fl,lnq->fnq", rot, bl.astype(rot.dtype))
    lhs = z[:, None, None] * jnp.eye(n)[None] - a_cl[None]
    xs = jnp.linalg.solve(lhs, b_eff)  # (F, n, q)
    h_state = jnp.einsum("fl,lrn,fnq->frq", jnp.conj(rot), g.astype(rot.dtype), xs)
    h_direct = jnp.einsum("fa,abrq,fb->frq", jnp.conj(rot), dl.astype(rot.dtype), rot)
    return (h_state + h_direct) / n_sub


# ---------------------------------------------------------------------------
# PSD (plotting helper)
# ---------------------------------------------------------------------------


def psd(y, dt, nperseg=None, onesided: bool = True):
    """Welch power spectral density of sampled signals (NumPy/SciPy, not traced).

    Args:
        y: (T,) or (T, p) samples (any array-like).
        dt: sample time, s.
        nperseg: Welch segment length (default ``min(T, 4096)``).
        onesided: one-sided PSD (default; integrates over ``0 .. 1/(2 dt)`` to the
            variance) or two-sided.

    Returns:
        ``(f, P)``: frequencies (F,) in Hz and PSD (F,) or (F, p) in units^2/Hz.
    """
    from scipy import signal

    y = np.asarray(y)
    if nperseg is None:
        nperseg = min(y.shape[0], 4096)
    f, p = signal.welch(y, fs=1.0 / dt, nperseg=nperseg, axis=0,
                        return_onesided=onesided, detrend=False)
    return f, p
