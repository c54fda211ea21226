"""Test oracle: the POF loop's stationary covariance by lifting the plant over one period.

This was jaxplat's own implementation of ``steady_state_covariance`` (the paper path)
before the package kept one sampled-loop stack: now the paper's POF runs through
``pof_compensator`` -> the one fast-rate sampling (``jaxplat.control.sampling.fast_system``)
-> the one periodic covariance (``jaxplat.control.loop.periodic_covariance``).  The
lifted form below is an independent derivation of the same statistics on the plant's
states only (``M_l``, ``A_cl = M_N``, Eq. 54; ``dlyap`` on ``n`` states instead of the
``n + p`` of plant and register), so the tests compare the two.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxplat.control.response import CovarianceResult
from jaxplat.control.sampling import zoh
from jaxplat.kernels.linalg import dlyap, spectral_radius
from jaxplat.plant.statespace import Plant


def _fast_system(plant: Plant, dt):
    """``Phi, Gamma_u, Gamma_w`` of the plant sampled at ``dt`` (one expm)."""
    m = plant.B.shape[1]
    phi, g = zoh(plant.A, jnp.concatenate([plant.B, plant.E], axis=1), dt)
    return phi, g[:, :m], g[:, m:]


def _intensity_matrix(w, q, dtype):
    w = jnp.asarray(w, dtype=dtype)
    if w.ndim == 0:
        return w * jnp.eye(q, dtype=dtype)
    if w.ndim == 1:
        return jnp.diag(w)
    return w


def _lift_maps(phi, gu, c, k):
    """``M_l`` for l = 0..N (``(N+1, n, n)``); ``M_N = A_cl`` (Eq. 54)."""
    n = phi.shape[0]

    def step(mm, kl):
        nxt = phi @ mm + gu @ kl @ c
        return nxt, mm

    m_last, ms = jax.lax.scan(step, jnp.eye(n, dtype=phi.dtype), k)
    return jnp.concatenate([ms, m_last[None]], axis=0)


def _sqrt_pos(v):
    pos = v > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, v, 1.0)), 0.0)


@jax.jit
def steady_state_covariance_lifted(plant: Plant, K, tau, W, Cz=None, Dz=None) -> CovarianceResult:
    """Exact stationary covariance of the POF loop under held white noise.

    Same model as :func:`simulate_pof`.  With ``Phi, Gamma, Gamma_w`` the plant
    sampled at ``Delta = tau / N``, ``M_l`` as in the module docstring and the
    noise accumulated since ``k tau``

        S_0 = 0,   S_{l+1} = Phi S_l Phi^T + Gamma_w (W / Delta) Gamma_w^T,

    the period map is ``x_{k+1} = A_cl x_k + noise`` with ``A_cl = M_N``
    (Eq. 54) and noise covariance ``Q_tau = S_N = sum_l Phi^{N-1-l} Gamma_w
    (W/Delta) Gamma_w^T Phi^{N-1-l, T}``.  Then

        X_0 = dlyap(A_cl, Q_tau)                   (A X A^T - X + Q = 0)
        P_l = M_l X_0 M_l^T + S_l                  state at k tau + l Delta
        cov(y_l) = C P_l C^T,  cov(u_l) = K_l C X_0 C^T K_l^T,
        z_l = Cz x_l + Dz u_l = (Cz M_l + Dz K_l C) x_k + Cz n_l.

    RMS values are over the fast instants (time average of the N sub-instant
    variances); peaks are ``3 sigma`` at the worst sub-instant (a Gaussian
    ~99.7 % bound, not a maximum).

    Stability: if ``A_cl`` has spectral radius >= 1 there is no stationary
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
    n_sub = K.shape[0]
    dt = tau / n_sub
    phi, gu, gw = _fast_system(plant, dt)
    dtype = phi.dtype
    c = plant.C
    n = phi.shape[0]
    wmat = _intensity_matrix(W, gw.shape[1], dtype)
    qd = gw @ (wmat / dt) @ gw.T
    qd = 0.5 * (qd + qd.T)

    ms = _lift_maps(phi, gu, c, K)  # (N+1, n, n)
    a_cl = ms[-1]

    def noise_step(s, _):
        return phi @ s @ phi.T + qd, s

    q_tau, ss = jax.lax.scan(noise_step, jnp.zeros((n, n), dtype=dtype), None, length=n_sub)
    q_tau = 0.5 * (q_tau + q_tau.T)

    # stop_gradient: rho only selects the stable branch below; eigvals' derivative is
    # undefined where eigenvalue moduli tie (conjugate pairs always do), so it must not
    # enter the gradient.  CovarianceResult.spectral_radius is therefore not differentiable.
    rho = spectral_radius(jax.lax.stop_gradient(a_cl))
    stable = rho < 1.0
    a_safe = jnp.where(stable, a_cl, jnp.zeros_like(a_cl))
    x0 = dlyap(a_safe, q_tau)
    x0 = 0.5 * (x0 + x0.T)

    ml = ms[:-1]  # (N, n, n)
    p_l = jnp.einsum("lij,jk,lmk->lim", ml, x0, ml) + ss
    y_l = jnp.einsum("pi,lij,qj->lpq", c, p_l, c)
    kc = jnp.einsum("lmp,pn->lmn", K, c)  # K_l C
    u_l = jnp.einsum("lmi,ij,lkj->lmk", kc, x0, kc)

    def stats(cov_l):
        var_l = jnp.diagonal(cov_l, axis1=1, axis2=2)  # (N, r)
        cov = jnp.mean(cov_l, axis=0)
        rms = _sqrt_pos(jnp.diagonal(cov))
        peak = 3.0 * _sqrt_pos(jnp.max(var_l, axis=0))
        return cov, rms, peak, _sqrt_pos(var_l)

    y_cov, y_rms, y_peak, _ = stats(y_l)
    _, u_rms, u_peak, u_rms_l = stats(u_l)

    z_cov = z_rms = z_peak = None
    if Cz is not None:
        cz = jnp.asarray(Cz, dtype=dtype)
        g = jnp.einsum("ri,lij->lrj", cz, ml)
        if Dz is not None:
            g = g + jnp.einsum("rm,lmn->lrn", jnp.asarray(Dz, dtype=dtype), kc)
        z_l = jnp.einsum("lri,ij,lsj->lrs", g, x0, g) + jnp.einsum("ri,lij,sj->lrs", cz, ss, cz)
        z_cov, z_rms, z_peak, _ = stats(z_l)

    inf = jnp.asarray(jnp.inf, dtype=dtype)

    def guard(v):
        return None if v is None else jnp.where(stable, v, inf)

    return CovarianceResult(
        state_cov=guard(p_l),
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
