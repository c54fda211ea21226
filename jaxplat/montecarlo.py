"""Monte Carlo robustness studies, batched over samples and sharded over devices.

What a sample is
----------------
Sample ``i`` of a study with seed ``s`` draws its parameters from the key
``fold_in(PRNGKey(s), i)`` (:func:`sample_key`), so sample ``i`` is the same
whatever the number of samples, the chunk size or the number of devices.  The
scatter model (:class:`Scatter`, all draws independent):

* multiplicative, ``x * exp(sigma z)`` with ``z ~ N(0, 1)`` (log-normal, relative
  standard deviation ~ ``sigma``): aluminium E (G follows with the same factor: the
  Poisson ratio is kept) and density; PZT E (and G), density and d31; the Rayleigh
  damping coefficients (one common factor); the RWA mass and each of its three
  inertias;
* additive, uniform on ``[-tol, +tol]`` (manufacturing tolerance bands): the
  aluminium thickness and width of each of the 20 beams, the PZT layer thickness
  of each of the 8 pairs, and every vertical (4 x 3) and horizontal (4 x 2)
  segment length.

The default sigmas and tolerances are engineering assumptions (documented in
docs/montecarlo.md), not measured data.

What is computed per sample (:func:`evaluate_design`)
-----------------------------------------------------
Assembly, constraints, the generalised eigenproblem (full, or the partial
subspace solver :func:`subspace_eigh`), the 6-mode reduced plant (Eq. 39-47) and
the exact stationary covariance of the POF loop under the disturbance
(:func:`jaxplat.response.steady_state_covariance`; ``jaxplat run montecarlo`` uses
the paper run's band-limited force, the Butterworth shaping filter ``filt``, so a
nominal sample reproduces ``jaxplat run paper`` exactly), open loop and
closed loop with POF gains ``K``: sensor attenuation (dB), RWA-centroid
translation attenuation, closed-loop spectral radius and stability.  The
controller is fixed (robustness of a given design: ``tau``, ``N`` and ``K`` of
the nominal design) or re-designed for every sample (``controller="redesign"``,
:func:`jaxplat.pof.design_pof` on the sample's plant; expensive).

Covariance statistics do not depend on a disturbance seed.  Seeds enter only
through the optional short time simulation of the first few samples
(:func:`time_simulation_check`), which compares the simulated attenuation of a
white-noise realisation (seed ``fold_in(fold_in(PRNGKey(disturbance_seed), i), 1)``)
with the covariance value.

Batching and devices (:func:`run_batched`)
------------------------------------------
The samples are processed in chunks (bounded memory); each chunk is a 1-D array of
sample indices sharded over all devices with a 1-D :class:`jax.sharding.Mesh`
(axis ``"samples"``) and :class:`~jax.sharding.NamedSharding`, and
:func:`jax.shard_map` runs the per-device part: ``lax.map(..., batch_size=1)``
(default), ``vmap``, or (``strategy="loop"``) a Python loop of jitted calls on
one device.  The default is forced by a deadlock, not only chosen by speed
(docs/performance.md, :func:`measure_strategies`): jaxlib 0.10's CPU LAPACK kernels
(Cholesky, triangular solve, eigh, LU) fan a *batched* call out over the intra-op
thread pool and block waiting for it, so two batched LAPACK calls running at once
(two devices, or two independent ops of one program) can occupy every pool thread
and wait forever -- the hang DESIGN.md sec. 3 records for ``jit(vmap(grad(...)))``.
Reproduced here (docs/montecarlo.md, docs/performance.md): on one device
``lax.map(batch_size=8)`` hung in one benchmark run and ``batch_size=4`` in the next,
a ``vmap`` of the optimisation loop hung at 0 % CPU, and ``batch_size=1`` never hung.
With batch size 1 every LAPACK call has a batch of one and runs inline.  Sample ``i``
gives the same results on 1 and 4 devices to ~1e-12 relative (tested).

Never silently hung: a watchdog thread reports a chunk (or the compilation) that
runs longer than ``watchdog_s`` and, with ``timeout_s``, dumps every thread's
traceback and ends the process with status 124 (an XLA computation cannot be
interrupted from Python).  A progress bar goes to stderr (``progress=False`` to
silence it).  Multi-host: see docs/montecarlo.md (``jax.distributed``).

Nothing here enables float64.
"""

from __future__ import annotations

import dataclasses
import faulthandler
import functools
import json
import logging
import math
import os
import sys
import threading
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from . import config as cfgmod
from .config import Field, extend_schema
from .design import PZT, RWA, Aluminium, Damping, Design
from .io import json_safe
from .linalg import DEGENERACY_RTOL, generalized_eigh_lowest

__all__ = [
    "Scatter",
    "sample_key",
    "sample_design",
    "subspace_eigh",
    "modal_model",
    "evaluate_design",
    "make_sample_fn",
    "run_batched",
    "measure_strategies",
    "statistics",
    "MonteCarloStudy",
    "run_study",
    "time_simulation_check",
    "run_montecarlo",
    "DEFAULTS",
    "set_blas_threads",
]

log = logging.getLogger("jaxplat")

# --------------------------------------------------------------------------- scatter model


@dataclasses.dataclass(frozen=True)
class Scatter:
    """Independent parameter scatter (module docstring).

    Relative (log-normal) sigmas: ``aluminium_E``, ``aluminium_rho``, ``pzt_E``,
    ``pzt_rho``, ``pzt_d31``, ``damping``, ``rwa_mass``, ``rwa_inertia``.
    Absolute uniform tolerances (m, half-width of the band): ``thickness_tol``
    and ``width_tol`` (aluminium, each of the 20 beams), ``pzt_thickness_tol``
    (each of the 8 pairs), ``length_tol`` (each vertical and horizontal segment).
    """

    aluminium_E: float = 0.01
    aluminium_rho: float = 0.005
    pzt_E: float = 0.05
    pzt_rho: float = 0.02
    pzt_d31: float = 0.10
    thickness_tol: float = 5e-5
    width_tol: float = 5e-5
    pzt_thickness_tol: float = 2.5e-5
    length_tol: float = 1e-4
    damping: float = 0.20
    rwa_mass: float = 0.02
    rwa_inertia: float = 0.05

    def scaled(self, factor: float) -> Scatter:
        """Every sigma and tolerance times ``factor`` (0 gives the nominal design)."""
        return Scatter(**{f.name: getattr(self, f.name) * float(factor) for f in dataclasses.fields(self)})


def sample_key(seed: int, i):
    """Key of sample ``i`` (int or traced int32) of a study with ``seed``."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), i)


def sample_design(nominal: Design, key, scatter: Scatter) -> Design:
    """One random design around ``nominal`` (pure JAX: works under jit/vmap/lax.map).

    Every variate is drawn even when its sigma is 0, so changing one sigma does not
    change the others' draws.
    """
    ks = jax.random.split(key, 12)
    dt = nominal.aluminium.E.dtype

    def ln(k, s, shape=()):
        return jnp.exp(s * jax.random.normal(k, shape, dtype=dt))

    def un(k, tol, x):
        return x + tol * jax.random.uniform(k, jnp.shape(x), dtype=dt, minval=-1.0, maxval=1.0)

    al, pz = nominal.aluminium, nominal.pzt
    fa = ln(ks[0], scatter.aluminium_E)
    fp = ln(ks[2], scatter.pzt_E)
    aluminium = Aluminium(E=al.E * fa, G=al.G * fa, rho=al.rho * ln(ks[1], scatter.aluminium_rho))
    pzt = PZT(E=pz.E * fp, G=pz.G * fp, rho=pz.rho * ln(ks[3], scatter.pzt_rho),
              d31=pz.d31 * ln(ks[4], scatter.pzt_d31))
    g = nominal.geometry
    kl = jax.random.split(ks[5])
    geometry = dataclasses.replace(g, vertical_lengths=un(kl[0], scatter.length_tol, g.vertical_lengths),
                                   horizontal_lengths=un(kl[1], scatter.length_tol, g.horizontal_lengths))
    s = nominal.sections
    sections = dataclasses.replace(s, thickness=un(ks[6], scatter.thickness_tol, s.thickness),
                                   width=un(ks[7], scatter.width_tol, s.width))
    piezo = dataclasses.replace(nominal.piezo,
                                thickness=un(ks[8], scatter.pzt_thickness_tol, nominal.piezo.thickness))
    fd = ln(ks[9], scatter.damping)
    damping = Damping(stiffness_coef=nominal.damping.stiffness_coef * fd,
                      mass_coef=nominal.damping.mass_coef * fd)
    r = nominal.rwa
    rwa = RWA(mass=r.mass * ln(ks[10], scatter.rwa_mass),
              inertia=r.inertia * ln(ks[11], scatter.rwa_inertia, (3,)))
    return dataclasses.replace(nominal, aluminium=aluminium, pzt=pzt, geometry=geometry,
                               sections=sections, piezo=piezo, damping=damping, rwa=rwa)


# --------------------------------------------------------------------------- partial eigensolver


def _subspace_forward(K, M, k, p, iters):
    """All ``p`` Ritz pairs of ``K phi = lam M phi`` by subspace iteration on the inverse problem.

    With ``K = L L^T`` the operator ``B = L^-1 M L^-T`` (never formed: two triangular
    solves and one product with M per application) has eigenvalues ``mu = 1/lam``;
    block power iteration on ``p`` vectors with QR re-orthonormalisation converges to
    the ``k`` largest ``mu`` at the rate ``lam_k / lam_{p+1}`` per iteration, followed
    by a Rayleigh-Ritz step.  Returns ascending ``lam`` (p,), mass-normalised ``phi``
    (n, p) and the Cholesky factor.
    """
    n = K.shape[0]
    dt = K.dtype
    L = jnp.linalg.cholesky(K)

    def apply_b(Y):
        X = jsl.solve_triangular(L.T, Y, lower=False)
        return jsl.solve_triangular(L, M @ X, lower=True)

    Y0 = jax.random.normal(jax.random.PRNGKey(0), (n, p), dtype=dt)
    Y0, _ = jnp.linalg.qr(Y0)

    def body(_, Y):
        Q, _ = jnp.linalg.qr(apply_b(Y))
        return Q

    Y = jax.lax.fori_loop(0, iters, body, Y0)
    BY = apply_b(Y)
    H = Y.T @ BY
    mu, V = jnp.linalg.eigh(0.5 * (H + H.T))
    mu, V = mu[::-1], V[:, ::-1]
    ok = mu > 0
    mu_safe = jnp.where(ok, mu, 1.0)
    lam = jnp.where(ok, 1.0 / mu_safe, jnp.inf)
    phi = jsl.solve_triangular(L.T, Y @ V, lower=False) / jnp.sqrt(mu_safe)[None, :]
    return lam, phi, L


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3, 4, 5))
def _subspace_eigh(K, M, k, p, iters, adj_iters):
    lam, phi, _ = _subspace_forward(K, M, k, p, iters)
    return lam[:k], phi[:, :k]


def _subspace_fwd(K, M, k, p, iters, adj_iters):
    lam, phi, L = _subspace_forward(K, M, k, p, iters)
    return (lam[:k], phi[:, :k]), (L, K, M, lam, phi)


def _subspace_bwd(k, p, iters, adj_iters, res, cot):
    L, K, M, lam_all, phi_all = res
    lam, phi = lam_all[:k], phi_all[:, :k]
    lam_bar, phi_bar = cot
    # within the retained set (F_ij = 1 / (lam_i - lam_j), zero inside a cluster)
    D = lam[:, None] - lam[None, :]
    scale = jnp.maximum(jnp.abs(lam[:, None]), jnp.abs(lam[None, :]))
    ok = jnp.abs(D) > DEGENERACY_RTOL * scale
    F = jnp.where(ok, 1.0 / jnp.where(ok, D, 1.0), 0.0)
    G = phi_bar.T @ phi  # G[i, j] = phibar_i . phi_j
    X = (G * F).T
    # inside a cluster (and on the diagonal) only the symmetric part of phi_j^T M dphi_i is
    # defined: -phi_j^T dM phi_i / 2 (from the M-orthonormality); the rotation part is dropped
    Hm = (G * jnp.where(ok, 0.0, 1.0)).T
    Kb = phi @ (jnp.diag(lam_bar) + X) @ phi.T
    Mb = -phi @ (jnp.diag(lam_bar * lam) + X * lam[None, :] + 0.5 * Hm) @ phi.T

    # Out of the retained subspace: a_i, M-orthogonal to the retained modes, with
    # (K - lam_i M) a_i = P^T phibar_i.  Split a = Ye c + r over the other p - k Ritz
    # vectors Ye (Ritz values th) and the M-complement r of all p; block Gauss-Seidel:
    # c = (Ye^T b - (K Ye)^T r) / (th - lam) exactly (Ye^T K Ye = diag th), then one
    # preconditioned Richardson step on P^T (K - lam M) r = P^T t, t = b - (K - lam M) Ye c,
    # whose rate is ~ lam_i / lam_{p+1} (not lam_i / lam_{k+1}).
    Ye, th = phi_all[:, k:], lam_all[k:]
    KYe, MYe = K @ Ye, M @ Ye
    Y = phi_all

    def pt_k(v):
        return v - M @ (phi @ (phi.T @ v))

    def pn_all(v):
        return v - Y @ (Y.T @ (M @ v))

    def pt_all(v):
        return v - M @ (Y @ (Y.T @ v))

    def kinv(v):
        return jsl.cho_solve((L, True), v)

    b = pt_k(phi_bar)
    den = th[:, None] - lam[None, :]

    def step(r):
        c = (Ye.T @ b - KYe.T @ r) / den
        t = b - KYe @ c + (MYe @ c) * lam[None, :]
        # preconditioned Richardson on the projected equation (exact at convergence even
        # when the last Ritz vectors of the block are not converged)
        res = t - K @ r + (M @ r) * lam[None, :]
        return c, r + pn_all(kinv(pt_all(res)))

    r0 = jnp.zeros_like(b)
    r = jax.lax.fori_loop(0, adj_iters, lambda _, r: step(r)[1], r0)
    c, r = step(r)
    a = Ye @ c + r
    Kb = Kb - a @ phi.T
    Mb = Mb + (a * lam[None, :]) @ phi.T
    return 0.5 * (Kb + Kb.T), 0.5 * (Mb + Mb.T)


_subspace_eigh.defvjp(_subspace_fwd, _subspace_bwd)


def subspace_eigh(K, M, k: int, *, p: int | None = None, iters: int = 12, adj_iters: int | None = None):
    """Lowest ``k`` eigenpairs of ``K phi = lam M phi`` (K SPD) by subspace iteration.

    A partial alternative to :func:`jaxplat.linalg.generalized_eigh_lowest` for large
    meshes: ``O(n^2 p)`` per iteration after one Cholesky factorisation, instead of a
    full ``O(n^3)`` eigendecomposition.

    Args:
        K: (n, n) SPD stiffness.  M: (n, n) SPD mass.
        k: modes returned (static).
        p: block size (static), default ``max(2 k, k + 8)``; convergence per iteration
            is ``lam_k / lam_{p+1}`` (0.016 for the platform: 198 Hz vs 1587 Hz).
        iters: block iterations (static).
        adj_iters: iterations of the adjoint solve in the gradient (default ``2 iters``).

    Returns:
        ``(lam, phi)``: ascending (k,) eigenvalues and mass-normalised modes (n, k).

    Gradient (custom VJP, implicit / Rayleigh-Ritz): with the retained pairs
    ``(lam_i, phi_i)`` treated as exact, ``dlam_i = phi_i^T (dK - lam_i dM) phi_i``;
    ``dphi_i`` is split into its part in the retained subspace (the usual
    ``1 / (lam_i - lam_j)`` terms, dropped inside a cluster of equal eigenvalues as in
    :func:`jaxplat.linalg.sym_eigh`, and ``-phi_i^T dM phi_i / 2`` along ``phi_i``) and
    its M-orthogonal complement, obtained from the adjoint equation
    ``(K - lam_i M) a_i = P^T phibar_i`` on the complement, solved with the Cholesky
    factor: the other ``p - k`` Ritz vectors are handled exactly (Galerkin) and the rest
    by a fixed point that converges at the rate ``lam_i / lam_{p+1}`` (block Gauss-Seidel
    between the two).  Exact for subspace-invariant objectives when no cluster is split
    (keep pairs whole) and the iterations have converged.
    """
    k = int(k)
    p = max(2 * k, k + 8) if p is None else int(p)
    p = min(p, K.shape[0])
    adj = 2 * int(iters) if adj_iters is None else int(adj_iters)
    return _subspace_eigh(K, M, k, p, int(iters), adj)


# --------------------------------------------------------------------------- per-sample model


def modal_model(design: Design, n_modes: int = 6, eigensolver: str = "full"):
    """Reduced modal plant of a (possibly traced) design, without the concrete checks.

    Same model as :func:`jaxplat.statespace.reduced_plant` (Eq. 39-47) but lean (no
    base-force output), with a choice of eigensolver, and written in a **basis-invariant**
    form: with the retained (mass-normalised) modes Phi,
    ``K_r = Phi^T K Phi``, ``M_r = Phi^T M Phi``, ``C_r = a K_r + b M_r`` (Rayleigh) and
    ``A = [[0, I], [-M_r^-1 K_r, -M_r^-1 C_r]]``, ``B = [0; M_r^-1 Phi^T h]``,
    ``E = [0; M_r^-1 Phi^T B_f]``, ``C = [0, P^T Phi]``.  The values equal the diagonal
    form (``K_r = diag(omega^2)``, ``M_r = I`` to round-off), but the derivative is exact
    at exactly repeated eigenvalues in *every* direction: the diagonal form weights each
    member of a pair by its own eigenvalue, whose derivative in a symmetry-breaking
    direction depends on the arbitrary basis inside the pair (the within-pair terms that
    any eigh derivative must drop), while ``Phi^T K Phi`` only depends on the subspace
    (tested against finite differences in tests/test_montecarlo.py).

    Returns:
        ``(plant, omega, Cz_rwa)``: :class:`~jaxplat.statespace.Plant` (2 n_modes states),
        (n_modes,) rad/s, (6, 2 n_modes) RWA-centroid displacement output.
    """
    from .constraints import constrained_matrices
    from .piezo import actuator_matrix, sensor_matrix
    from .statespace import Plant

    K, M, T, cmap = constrained_matrices(design)
    if eigensolver == "full":
        lam, phi = generalized_eigh_lowest(K, M)
        lam, phi = lam[:n_modes], phi[:, :n_modes]
    elif eigensolver == "subspace":
        lam, phi = subspace_eigh(K, M, n_modes)
    else:
        raise ValueError(f"eigensolver must be 'full' or 'subspace', got {eigensolver!r}")
    omega = jnp.sqrt(lam)
    r = n_modes
    Kr = phi.T @ K @ phi
    Mr = phi.T @ M @ phi
    Kr, Mr = 0.5 * (Kr + Kr.T), 0.5 * (Mr + Mr.T)
    Cr = design.damping.stiffness_coef * Kr + design.damping.mass_coef * Mr
    h = actuator_matrix(design, T)
    Pm = sensor_matrix(design, T)
    node1 = cmap.master_dofs
    rhs = jnp.concatenate([Kr, Cr, phi.T @ h, phi[node1[:3], :].T], axis=1)
    sol = jnp.linalg.solve(Mr, rhs)
    mk, mc_, bm, em = sol[:, :r], sol[:, r:2 * r], sol[:, 2 * r:2 * r + h.shape[1]], sol[:, 2 * r + h.shape[1]:]
    z = jnp.zeros((r, r), dtype=phi.dtype)
    A = jnp.block([[z, jnp.eye(r, dtype=phi.dtype)], [-mk, -mc_]])
    B = jnp.concatenate([jnp.zeros_like(bm), bm], axis=0)
    E = jnp.concatenate([jnp.zeros_like(em), em], axis=0)
    cm = Pm.T @ phi
    C = jnp.concatenate([jnp.zeros_like(cm), cm], axis=1)
    Cz = jnp.concatenate([phi[node1, :], jnp.zeros((6, r), dtype=phi.dtype)], axis=1)
    return Plant(A=A, B=B, C=C, E=E), omega, Cz


def evaluate_design(design: Design, K, tau, W, n_modes: int = 6, eigensolver: str = "full",
                    controller: str = "fixed", Q=None, R=None, redesign_steps: int = 100,
                    redesign_lbfgs_steps: int = 50, filt=None) -> dict:
    """Open- vs closed-loop stationary statistics of one design (pure JAX).

    Args:
        design: the platform (may be traced).
        K: (N, m, p) POF gains of the fixed controller (also the shape/N of a re-design).
        tau: output period, s.  W: (3, 3) disturbance intensity, N^2 s (of the white
            noise that drives ``filt`` when a filter is given).
        filt: optional :class:`~jaxplat.disturbance.ShapingFilter` (the paper run's
            band limit, :func:`~jaxplat.disturbance.band_limit_filter`); ``None``: the
            force at node 1 is white with intensity ``W``.
        controller: ``"fixed"`` (use K) or ``"redesign"`` (design_pof on this plant with
            Q, R, the lifted disturbance covariance as X0; needs Q and R).

    Returns:
        dict of arrays: ``attenuation_db`` (8,), ``min_attenuation_db``,
        ``rwa_attenuation_db`` (3,: x, y, z translation of the RWA centroid),
        ``stable``, ``spectral_radius``, ``frequencies_hz`` (n_modes,),
        ``sensor_rms_open``/``sensor_rms_closed`` (8,), ``actuator_peak_v`` (8,).
        Unstable closed loops give ``-inf`` attenuation.
    """
    from .response import attenuation_db, steady_state_covariance

    plant, omega, Cz = modal_model(design, n_modes, eigensolver)
    if filt is not None:  # band-limited disturbance: state [x, x_f], as pipeline.PaperProblem.shaped
        from .disturbance import shaped_plant

        plant = shaped_plant(plant, filt)
        Cz = jnp.concatenate([Cz, jnp.zeros((Cz.shape[0], filt.Af.shape[0]), dtype=Cz.dtype)], axis=1)
    if controller == "redesign":
        from .discrete import sample
        from .pof import design_pof

        sys_ = sample(plant, tau, K.shape[0])
        Nn = K.shape[0]
        X0 = sys_.Gamma_w_lift @ jnp.kron(jnp.eye(Nn, dtype=W.dtype), W / sys_.delta) @ sys_.Gamma_w_lift.T
        K = design_pof(sys_, plant.C, Q, R, X0=X0, steps=redesign_steps,
                       lbfgs_steps=redesign_lbfgs_steps, check=False).K
    elif controller != "fixed":
        raise ValueError(f"controller must be 'fixed' or 'redesign', got {controller!r}")
    Cz3 = Cz[:3]
    op = steady_state_covariance(plant, jnp.zeros_like(K), tau, W, Cz3)
    cl = steady_state_covariance(plant, K, tau, W, Cz3)
    att = attenuation_db(op.sensor_rms, cl.sensor_rms)
    return dict(
        attenuation_db=att,
        min_attenuation_db=jnp.min(att),
        rwa_attenuation_db=attenuation_db(op.output_rms, cl.output_rms),
        stable=cl.stable,
        spectral_radius=cl.spectral_radius,
        frequencies_hz=omega / (2 * jnp.pi),
        sensor_rms_open=op.sensor_rms,
        sensor_rms_closed=cl.sensor_rms,
        actuator_peak_v=cl.actuator_peak,
    )


def make_sample_fn(nominal: Design, K, tau, W, scatter: Scatter, seed: int = 0, **kw):
    """``fn(i) -> evaluate_design(sample_design(nominal, sample_key(seed, i), scatter), ...)``."""
    K = jnp.asarray(K)
    W = jnp.asarray(W)

    def fn(i):
        d = sample_design(nominal, sample_key(seed, i), scatter)
        return evaluate_design(d, K, tau, W, **kw)

    return fn


# --------------------------------------------------------------------------- BLAS threads


def set_blas_threads(n: int = 1) -> list:
    """Set the thread count of every loaded OpenBLAS (NumPy's and SciPy's) at run time.

    jaxlib's CPU LAPACK kernels (Cholesky, eigh, LU, ...) call SciPy's OpenBLAS.  On a
    small, oversubscribed machine (2 cores shared with other jobs) its worker threads
    stall for ~140 ms per call (measured: a 144 x 144 LU took 0.16 ms with 1 thread and a
    140-ms median with the default) -- a Monte Carlo over many small problems wants 1
    thread.  Equivalent to starting the process with ``OPENBLAS_NUM_THREADS=1``.
    Linux only (finds the libraries in ``/proc/self/maps``); elsewhere returns ``[]``.

    Returns:
        The ``library:symbol`` pairs that were called.
    """
    import ctypes

    try:
        with open("/proc/self/maps") as f:
            paths = {ln.split()[-1] for ln in f if "/" in ln and "openblas" in ln.rsplit("/", 1)[-1].lower()}
    except OSError:
        return []
    done = []
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for sym in ("scipy_openblas_set_num_threads", "scipy_openblas_set_num_threads64_",
                    "openblas_set_num_threads", "openblas_set_num_threads64_"):
            fn = getattr(lib, sym, None)
            if fn is not None:
                fn(ctypes.c_int(int(n)))
                done.append(f"{os.path.basename(path)}:{sym}")
                break
    return done


# --------------------------------------------------------------------------- progress and watchdog


class _Progress:
    """A one-line progress bar on stderr (no dependency); silent when disabled."""

    def __init__(self, total: int, label: str, enabled: bool = True, stream=None):
        self.total, self.label, self.enabled = int(total), label, bool(enabled)
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()

    def update(self, done: int, note: str = ""):
        if not self.enabled:
            return
        frac = done / max(self.total, 1)
        width = 24
        fill = int(round(frac * width))
        el = time.perf_counter() - self.t0
        rate = done / el if el > 0 else 0.0
        eta = (self.total - done) / rate if rate > 0 else float("nan")
        line = (f"{self.label} [{'#' * fill}{'.' * (width - fill)}] {done}/{self.total} "
                f"{rate:.1f}/s ETA {eta:.0f} s {note}").rstrip()
        self.stream.write(("\r" + line) if self.tty else (line + "\n"))
        self.stream.flush()

    def close(self):
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()


class _Watchdog:
    """Reports a phase that runs too long; with ``timeout_s``, dumps tracebacks and exits 124."""

    def __init__(self, warn_s: float | None, timeout_s: float | None, label: str):
        self.warn_s, self.timeout_s, self.label = warn_s, timeout_s, label
        self._phase, self._t0, self._warned = None, None, 0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = None
        if warn_s or timeout_s:
            self._thread = threading.Thread(target=self._run, name="jaxplat-watchdog", daemon=True)
            self._thread.start()

    def phase(self, name: str | None):
        with self._lock:
            self._phase, self._t0, self._warned = name, time.perf_counter(), 0

    def _run(self):
        while not self._stop.wait(0.5):
            with self._lock:
                name, t0, warned = self._phase, self._t0, self._warned
            if name is None:
                continue
            el = time.perf_counter() - t0
            if self.timeout_s and el > self.timeout_s:
                sys.stderr.write(f"\njaxplat: {self.label}: {name} exceeded timeout_s={self.timeout_s:g} s; "
                                 "dumping tracebacks and exiting (status 124). A batched XLA computation "
                                 "at 0% CPU is the hang of DESIGN.md sec. 3: use strategy='map'.\n")
                sys.stderr.flush()
                faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
                os._exit(124)
            if self.warn_s and el > self.warn_s * (warned + 1):
                log.warning("%s: %s still running after %.0f s (watchdog; if the CPU is idle this is "
                            "the batched-XLA hang of DESIGN.md sec. 3)", self.label, name, el)
                with self._lock:
                    if self._phase == name:
                        self._warned = warned + 1

    def close(self):
        self._stop.set()


# --------------------------------------------------------------------------- batched runner


def _jaxlib_version() -> str:
    import jaxlib

    return getattr(jaxlib, "__version__", "0")


def _lapack_batch_deadlock_risk() -> bool:
    """jaxlib 0.10.0 .. 0.11.0 fan batched CPU LAPACK calls out over the intra-op pool and block."""
    try:
        v = tuple(int(x) for x in _jaxlib_version().split(".")[:3])
    except ValueError:
        return True
    return (0, 10, 0) <= v < (0, 11, 1)


def _to_host(tree):
    if jax.process_count() > 1:  # pragma: no cover - multi-host only
        from jax.experimental import multihost_utils

        return jax.tree_util.tree_map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))
    return jax.tree_util.tree_map(np.asarray, jax.device_get(tree))


def run_batched(fn, n: int, *, chunk: int = 64, strategy: str = "map", batch_size: int = 1,
                devices=None, progress: bool = True, label: str = "montecarlo",
                watchdog_s: float | None = 120.0, timeout_s: float | None = None):
    """Evaluate ``fn(i)`` for ``i = 0 .. n-1`` in chunks sharded over devices.

    Args:
        fn: ``fn(i) -> PyTree of arrays`` for an int32 scalar ``i`` (pure JAX).
        n: number of samples.
        chunk: samples per device per chunk (a chunk holds ``chunk * n_devices`` samples).
            Memory per device is bounded by one chunk whatever the device count.  Sample
            ``i`` is the same on any number of devices; its results agree to round-off
            (~1e-12 relative: XLA compiles the partitioned and the 1-device programs with
            different fusion orders), tested on 1 vs 4 devices.
        strategy: ``"map"`` (``lax.map(fn, idx, batch_size=batch_size)`` on each device's
            shard), ``"vmap"`` (``vmap(fn)`` on each shard) or ``"loop"`` (Python loop of a
            jitted ``fn``, first device only).
        batch_size: inner vectorisation width of ``"map"``.
        devices: devices to use (default ``jax.devices()``: all of them, every process).
        progress: progress bar on stderr.
        watchdog_s: warn when the compilation or a chunk runs longer (None: off).
        timeout_s: dump tracebacks and exit the process (status 124) past this (None: off).

    Returns:
        ``(out, timing)``: ``out`` the PyTree of NumPy arrays with leading axis n (sample
        order), ``timing`` a dict with ``compile_s``, ``run_s`` (after compilation),
        ``chunk_s`` (list), ``devices``, ``chunk``, ``strategy``, ``batch_size``.
    """
    n = int(n)
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if (strategy == "vmap" or (strategy == "map" and int(batch_size) > 1)) and _lapack_batch_deadlock_risk():
        log.warning("%s: strategy=%s%s batches LAPACK calls; jaxlib %s can deadlock on them (docs/montecarlo.md); "
                    "the watchdog will report it", label, strategy,
                    f"(batch_size={batch_size})" if strategy == "map" else "", _jaxlib_version())
    devices = list(jax.devices() if devices is None else devices)
    nd = len(devices)
    wd = _Watchdog(watchdog_s, timeout_s, label)
    bar = _Progress(n, label, progress)
    outs = []
    chunk_s = []
    try:
        if strategy == "loop":
            f = jax.jit(fn)
            wd.phase("compile")
            t0 = time.perf_counter()
            compiled = f.lower(jnp.int32(0)).compile()
            compile_s = time.perf_counter() - t0
            t1 = time.perf_counter()
            done = 0
            while done < n:
                m = min(chunk, n - done)
                wd.phase(f"samples {done}-{done + m - 1}")
                tc = time.perf_counter()
                part = [compiled(jnp.int32(i)) for i in range(done, done + m)]
                part = jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *part)
                chunk_s.append(time.perf_counter() - tc)
                outs.append(part)
                done += m
                bar.update(done)
            run_s = time.perf_counter() - t1
            nd_used = 1
            chunk_used = int(chunk)
        elif strategy in ("map", "vmap"):
            chunk_used = max(1, int(chunk)) * nd  # the per-device program is the same for any nd
            mesh = Mesh(np.asarray(devices), ("samples",))
            sh = NamedSharding(mesh, P("samples"))
            bs = int(batch_size)

            def local(idx):
                if strategy == "vmap":
                    return jax.vmap(fn)(idx)
                if bs <= 1:  # a plain scan: no vmap of the LAPACK calls at all
                    return jax.lax.map(fn, idx)
                return jax.lax.map(fn, idx, batch_size=min(bs, idx.shape[0]))

            prog = jax.jit(jax.shard_map(local, mesh=mesh, in_specs=P("samples"), out_specs=P("samples"),
                                         check_vma=False))
            wd.phase("compile")
            t0 = time.perf_counter()
            compiled = prog.lower(jax.ShapeDtypeStruct((chunk_used,), jnp.int32, sharding=sh)).compile()
            compile_s = time.perf_counter() - t0
            t1 = time.perf_counter()
            done = 0
            k = 0
            while done < n:
                m = min(chunk_used, n - done)
                idx = np.minimum(np.arange(done, done + chunk_used), n - 1).astype(np.int32)
                arr = jax.make_array_from_callback((chunk_used,), sh, lambda ix, idx=idx: idx[ix])
                wd.phase(f"chunk {k + 1}/{int(math.ceil(n / chunk_used))}")
                tc = time.perf_counter()
                res = _to_host(compiled(arr))
                chunk_s.append(time.perf_counter() - tc)
                outs.append(jax.tree_util.tree_map(lambda x, m=m: x[:m], res))
                done += m
                k += 1
                bar.update(done)
            run_s = time.perf_counter() - t1
            nd_used = nd
        else:
            raise ValueError(f"strategy must be 'map', 'vmap' or 'loop', got {strategy!r}")
    finally:
        wd.phase(None)
        wd.close()
        bar.close()
    out = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, axis=0), *outs)
    timing = dict(compile_s=compile_s, run_s=run_s, chunk_s=chunk_s, devices=nd_used, chunk=chunk_used,
                  strategy=strategy, batch_size=int(batch_size) if strategy == "map" else None)
    return out, timing


def measure_strategies(fn, n: int = 32, batch_sizes=(1, 4, 8), repeats: int = 2, devices=None,
                       include_vmap: bool = True, timeout_s: float | None = None) -> dict:
    """Per-sample time of vmap, lax.map(batch_size=b) and a loop of jitted calls.

    Each strategy is compiled once (``compile_s``) and then run ``repeats`` times over
    ``n`` samples in one chunk; ``per_sample_s`` is the median run time / n.
    """
    res = {}
    cases = [("loop", 1)] + [("map", b) for b in batch_sizes] + ([("vmap", None)] if include_vmap else [])
    for strat, b in cases:
        name = strat if b is None or strat == "loop" else f"map(batch_size={b})"
        times = []
        comp = None
        for _ in range(repeats):
            _, tm = run_batched(fn, n, chunk=n, strategy=strat, batch_size=b or 1, devices=devices,
                                progress=False, watchdog_s=None, timeout_s=timeout_s)
            times.append(tm["run_s"])
            comp = tm["compile_s"] if comp is None else comp
        res[name] = dict(per_sample_s=float(np.median(times)) / n, compile_s=float(comp))
    return res


# --------------------------------------------------------------------------- statistics


def _q(x, qs=(5, 50, 95)):
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        return {f"p{q}": None for q in qs}
    return {f"p{q}": float(np.percentile(x, q)) for q in qs}


def statistics(out: dict) -> dict:
    """Summary statistics of per-sample results (NumPy, deterministic).

    Attenuation quantiles are over the *stable* samples (an unstable closed loop has no
    stationary RMS); ``stable_fraction`` counts all samples, with a 95 % Clopper-Pearson
    interval.
    """
    from scipy import stats as sst

    stable = np.asarray(out["stable"], dtype=bool)
    n = int(stable.size)
    ns = int(stable.sum())
    att = np.asarray(out["attenuation_db"], dtype=np.float64)
    amin = np.min(att, axis=1)
    a_st = amin[stable]
    lo = float(sst.beta.ppf(0.025, ns, n - ns + 1)) if ns > 0 else 0.0
    hi = float(sst.beta.ppf(0.975, ns + 1, n - ns)) if ns < n else 1.0
    per_sensor = [_q(att[stable, j]) for j in range(att.shape[1])]
    worst = None
    if ns:
        iw = int(np.flatnonzero(stable)[np.argmin(a_st)])
        worst = dict(sample=iw, min_attenuation_db=float(amin[iw]),
                     attenuation_db=att[iw].tolist(),
                     spectral_radius=float(out["spectral_radius"][iw]),
                     frequencies_hz=np.asarray(out["frequencies_hz"][iw]).tolist())
    rho = np.asarray(out["spectral_radius"], dtype=np.float64)
    freqs = np.asarray(out["frequencies_hz"], dtype=np.float64)
    return dict(
        samples=n,
        stable_fraction=ns / n,
        stable_fraction_ci95=[lo, hi],
        n_unstable=n - ns,
        attenuation_db_quantiles=_q(a_st),
        attenuation_db_mean=float(np.mean(a_st)) if ns else None,
        attenuation_db_min=float(np.min(a_st)) if ns else None,
        attenuation_db_per_sensor=per_sensor,
        rwa_attenuation_db_quantiles=[_q(np.asarray(out["rwa_attenuation_db"])[stable, j]) for j in range(3)],
        spectral_radius_max=float(np.max(rho)),
        spectral_radius_quantiles=_q(rho, (50, 95, 99)),
        frequencies_hz_quantiles=[_q(freqs[:, j]) for j in range(freqs.shape[1])],
        worst_case=worst,
    )


# --------------------------------------------------------------------------- study


@dataclasses.dataclass(frozen=True)
class MonteCarloStudy:
    """A robustness study: nominal design, fixed controller and scatter.

    ``W`` is the (3, 3) disturbance intensity (N^2 s); ``K`` (N, m, p) POF gains at
    period ``tau``.  ``Q``, ``R`` are needed only with ``controller="redesign"``.
    """

    nominal: Design
    K: jax.Array
    tau: float
    W: jax.Array
    scatter: Scatter = Scatter()
    seed: int = 0
    filt: object = None  # ShapingFilter of the disturbance (None: white force, intensity W)
    n_modes: int = 6
    eigensolver: str = "full"
    controller: str = "fixed"
    Q: jax.Array | None = None
    R: jax.Array | None = None
    redesign_steps: int = 100
    redesign_lbfgs_steps: int = 50

    def sample_fn(self):
        kw = dict(n_modes=self.n_modes, eigensolver=self.eigensolver, controller=self.controller, filt=self.filt)
        if self.controller == "redesign":
            kw.update(Q=self.Q, R=self.R, redesign_steps=self.redesign_steps,
                      redesign_lbfgs_steps=self.redesign_lbfgs_steps)
        return make_sample_fn(self.nominal, self.K, self.tau, self.W, self.scatter, self.seed, **kw)

    def design(self, i: int) -> Design:
        """The design of sample ``i`` (concrete)."""
        return sample_design(self.nominal, sample_key(self.seed, int(i)), self.scatter)


def run_study(study: MonteCarloStudy, n: int, **kw):
    """Run ``n`` samples (keywords: :func:`run_batched`).

    Returns:
        ``(out, stats, timing)``; ``stats`` from :func:`statistics` plus ``devices`` and
        ``throughput_samples_per_s`` (after compilation).
    """
    out, timing = run_batched(study.sample_fn(), n, **kw)
    stats = statistics(out)
    stats["devices"] = timing["devices"]
    stats["throughput_samples_per_s"] = n / timing["run_s"] if timing["run_s"] > 0 else None
    return out, stats, timing


def time_simulation_check(study: MonteCarloStudy, samples, seconds: float = 0.5,
                          disturbance_seed: int = 0, transient_s: float = 0.5) -> dict:
    """Time-simulated vs covariance attenuation for a few samples (fixed controller).

    Sample ``i``'s white-noise realisation uses the key
    ``fold_in(fold_in(PRNGKey(disturbance_seed), i), 1)``; ``seconds`` of simulation
    after ``transient_s`` (0.5 s: the open loop's slowest mode, 46 Hz at 1.8 % damping,
    decays at 8.4 1/s, so its variance transient is down to e^-8 by then).  Returns per-sample attenuations (dB) and the largest
    difference; with 0.5 s it is a statistical check (a few tenths of a dB).
    """
    from .disturbance import band_limited_white_noise, shaped_plant
    from .response import attenuation_db, simulate_pof, steady_state_covariance

    K = jnp.asarray(study.K)
    N = K.shape[0]
    tau = float(study.tau)
    n_per = int(round(seconds / tau))
    n_skip = int(round(transient_s / tau))
    nsteps = (n_per + n_skip) * N
    delta = tau / N
    W = jnp.asarray(study.W)

    @jax.jit
    def one(i):
        d = sample_design(study.nominal, sample_key(study.seed, i), study.scatter)
        plant, _, _ = modal_model(d, study.n_modes, study.eigensolver)
        if study.filt is not None:  # the filter's white input xi drives the augmented plant
            plant = shaped_plant(plant, study.filt)
        key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(disturbance_seed), i), 1)
        w = band_limited_white_noise(key, nsteps, delta, jnp.diag(W))
        ro = simulate_pof(plant, jnp.zeros_like(K), tau, w, store_states=False).y[n_skip * N:]
        rc = simulate_pof(plant, K, tau, w, store_states=False).y[n_skip * N:]
        sim = attenuation_db(jnp.sqrt(jnp.mean(ro**2, 0)), jnp.sqrt(jnp.mean(rc**2, 0)))
        cov = attenuation_db(steady_state_covariance(plant, jnp.zeros_like(K), tau, W).sensor_rms,
                             steady_state_covariance(plant, K, tau, W).sensor_rms)
        return sim, cov

    rows = []
    for i in samples:
        s, c = one(jnp.int32(i))
        rows.append(dict(sample=int(i), simulated_db=np.asarray(s).tolist(), covariance_db=np.asarray(c).tolist()))
    diffs = [abs(a - b) for r in rows for a, b in zip(r["simulated_db"], r["covariance_db"], strict=True)]
    return dict(seconds=seconds, transient_s=transient_s, disturbance_seed=disturbance_seed, samples=rows,
                max_abs_difference_db=float(max(diffs)) if diffs else None)


# --------------------------------------------------------------------------- configuration

#: Effective defaults of the ``[montecarlo]`` keys (the schema registers them without a
#: default so that resolved configs of other experiments do not grow a section).
DEFAULTS = {
    "montecarlo.samples": 256,
    "montecarlo.chunk": 64,
    "montecarlo.batch_size": 1,
    "montecarlo.strategy": "map",
    "montecarlo.controller": "fixed",
    "montecarlo.eigensolver": "full",
    "montecarlo.scale": 1.0,
    "montecarlo.sim_samples": 2,
    "montecarlo.sim_seconds": 8.0,
    "montecarlo.progress": True,
    "montecarlo.watchdog_s": 120.0,
    "montecarlo.timeout_s": 1800.0,
    "montecarlo.redesign_steps": 100,
    "montecarlo.redesign_lbfgs_steps": 50,
    "montecarlo.blas_threads": 1,
}
for _f in dataclasses.fields(Scatter):
    DEFAULTS[f"montecarlo.scatter.{_f.name}"] = _f.default

_SCATTER_DOC = {
    "aluminium_E": "relative (log-normal) sigma of the aluminium E and G",
    "aluminium_rho": "relative sigma of the aluminium density",
    "pzt_E": "relative sigma of the PZT E and G",
    "pzt_rho": "relative sigma of the PZT density",
    "pzt_d31": "relative sigma of d31",
    "thickness_tol": "aluminium thickness tolerance, each beam (uniform +-)",
    "width_tol": "beam width tolerance, each beam (uniform +-)",
    "pzt_thickness_tol": "PZT layer thickness tolerance, each pair (uniform +-)",
    "length_tol": "segment length tolerance, each segment (uniform +-)",
    "damping": "relative sigma of the Rayleigh coefficients (one factor)",
    "rwa_mass": "relative sigma of the RWA mass",
    "rwa_inertia": "relative sigma of each RWA inertia",
}


def _register_schema():
    d = DEFAULTS
    fields = {
        "montecarlo.samples": Field("int", None, lo=1, doc=f"number of samples [{d['montecarlo.samples']}] "
                                                        "(CLI: --samples N)"),
        "montecarlo.chunk": Field("int", None, lo=1, doc="samples per device per chunk (memory bound) "
                                                       f"[{d['montecarlo.chunk']}]"),
        "montecarlo.batch_size": Field("int", None, lo=1, doc="lax.map batch size per device; > 1 risks the "
                                                            "jaxlib 0.10 LAPACK deadlock [1]"),
        "montecarlo.strategy": Field("choice", None, choices=("map", "vmap", "loop"),
                                     doc="batching: lax.map | vmap | loop of jitted calls [map]"),
        "montecarlo.controller": Field("choice", None, choices=("fixed", "redesign"),
                                       doc="nominal POF gains, or re-designed per sample [fixed]"),
        "montecarlo.eigensolver": Field("choice", None, choices=("full", "subspace"),
                                        doc="full eigh or subspace iteration for the lowest modes [full]"),
        "montecarlo.scale": Field("float", None, lo=0.0, doc="factor on every sigma/tolerance (0 = nominal) [1]"),
        "montecarlo.sim_samples": Field("int", None, lo=0, doc="samples re-checked by time simulation [2]"),
        "montecarlo.sim_seconds": Field("float", None, lo=0.0, lo_open=True, unit="s",
                                        doc="simulated time of that check [8]"),
        "montecarlo.progress": Field("bool", None, doc="progress bar on stderr [true]"),
        "montecarlo.watchdog_s": Field("float", None, lo=0.0, unit="s",
                                       doc="warn when a chunk runs longer (0 = off) [120]"),
        "montecarlo.timeout_s": Field("float", None, lo=0.0, unit="s",
                                      doc="dump tracebacks and exit 124 past this per chunk (0 = off) [1800]"),
        "montecarlo.redesign_steps": Field("int", None, lo=0, doc="Adam steps of a per-sample re-design [100]"),
        "montecarlo.redesign_lbfgs_steps": Field("int", None, lo=0, doc="L-BFGS steps of a re-design [50]"),
        "montecarlo.blas_threads": Field("int", None, lo=0, doc="OpenBLAS threads during the run (0 = leave) [1]"),
    }
    for f in dataclasses.fields(Scatter):
        unit = "m" if f.name.endswith("_tol") else ""
        fields[f"montecarlo.scatter.{f.name}"] = Field("float", None, lo=0.0, unit=unit,
                                                        doc=f"{_SCATTER_DOC[f.name]} [{f.default:g}]")
    extend_schema(fields, replace=True)


_register_schema()


def _get(cfg, key):
    v = cfgmod.get(cfg, key)
    return DEFAULTS[key] if v is None else v


def settings_from_config(cfg: dict) -> dict:
    """Every ``[montecarlo]`` setting with defaults filled in (flat dotted keys)."""
    return {k: _get(cfg, k) for k in DEFAULTS}


def scatter_from_config(cfg: dict) -> Scatter:
    sc = Scatter(**{f.name: float(_get(cfg, f"montecarlo.scatter.{f.name}")) for f in dataclasses.fields(Scatter)})
    return sc.scaled(float(_get(cfg, "montecarlo.scale")))


# --------------------------------------------------------------------------- runner





def _histograms(out_dir: Path, out: dict, stats: dict, dpi: int, nominal_att=None):
    from .plot import _figure, _style, save

    att = np.asarray(out["attenuation_db"])
    stable = np.asarray(out["stable"], bool)
    amin = att.min(axis=1)[stable]
    paths = []
    with _style():
        fig = _figure((6.0, 3.6))
        ax = fig.add_subplot(1, 1, 1)
        if amin.size:
            ax.hist(amin, bins=max(10, min(60, int(np.sqrt(amin.size) * 2))), color="#4c6a8a", alpha=0.85)
        q = stats["attenuation_db_quantiles"]
        for name, ls in (("p5", ":"), ("p50", "-"), ("p95", ":")):
            if q[name] is not None:
                ax.axvline(q[name], color="k", ls=ls, lw=1.0, label=f"{name} = {q[name]:.2f} dB")
        if nominal_att is not None:
            ax.axvline(nominal_att, color="#b2182b", lw=1.2, label=f"nominal = {nominal_att:.2f} dB")
        ax.set_xlabel("minimum-over-sensors attenuation (dB)")
        ax.set_ylabel("samples")
        ax.set_title(f"Monte Carlo: {stats['samples']} samples, stable {100 * stats['stable_fraction']:.1f} %")
        ax.legend()
        paths.append(save(fig, out_dir / "hist_min_attenuation.png", dpi))

        fig = _figure((8.0, 4.5))
        axs = fig.subplots(2, 4, sharex=True)
        for j, a in enumerate(axs.ravel()):
            v = att[stable, j]
            if v.size:
                a.hist(v, bins=30, color="#e07b1a", alpha=0.85)
            a.set_title(f"sensor {j + 1}")
            if j >= 4:
                a.set_xlabel("attenuation (dB)")
        fig.suptitle("Attenuation per sensor (stable samples)")
        paths.append(save(fig, out_dir / "hist_attenuation_per_sensor.png", dpi))

        fr = np.asarray(out["frequencies_hz"])
        fig = _figure((8.0, 4.5))
        axs = fig.subplots(2, 3)
        for j, a in enumerate(axs.ravel()[: fr.shape[1]]):
            a.hist(fr[:, j], bins=30, color="#4c6a8a", alpha=0.85)
            a.set_title(f"mode {j + 1}")
            a.set_xlabel("frequency (Hz)")
        fig.suptitle("Natural frequencies")
        paths.append(save(fig, out_dir / "hist_frequencies.png", dpi))

        fig = _figure((6.0, 3.4))
        ax = fig.add_subplot(1, 1, 1)
        ax.hist(np.asarray(out["spectral_radius"]), bins=40, color="#7f7f7f")
        ax.axvline(1.0, color="#b2182b", lw=1.0, label="stability limit")
        ax.set_xlabel("closed-loop spectral radius")
        ax.set_ylabel("samples")
        ax.legend()
        paths.append(save(fig, out_dir / "hist_spectral_radius.png", dpi))
    return paths


def run_montecarlo(cfg: dict, out_dir, quiet: bool = False) -> dict:
    """``jaxplat run montecarlo`` (``--samples N`` = ``--set montecarlo.samples=N``).

    Designs the nominal POF controller exactly as ``jaxplat run paper`` does
    (:func:`jaxplat.pipeline.paper_problem` + ``_design``), then evaluates
    ``montecarlo.samples`` random designs with that controller (or re-designs it per
    sample).  Writes ``summary.json``, ``samples.npz`` and histogram PNGs.
    """
    from . import io
    from .pipeline import _design, evaluate_controller, paper_problem

    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    get = lambda k: cfgmod.get(cfg, k)  # noqa: E731
    s = settings_from_config(cfg)
    if int(s["montecarlo.blas_threads"]) > 0:
        set_blas_threads(int(s["montecarlo.blas_threads"]))
    design = cfgmod.design_from_config(cfg)
    prob = paper_problem(design, n_modes=get("controller.n_modes"), tau=get("controller.tau"),
                         N=get("controller.N"), samples_per_period=get("controller.samples_per_period"),
                         Q=get("controller.Q"), R=get("controller.R"), rms=get("disturbance.rms"),
                         f_max=get("disturbance.f_max"))
    res = _design(prob, 1.0, get("controller.steps"), get("controller.learning_rate"))
    if not bool(res.stable):
        log.warning("montecarlo: the nominal POF design is not stabilising; every sample will be judged "
                    "with it anyway")
    ev = evaluate_controller(prob, res.K)
    t_design = time.perf_counter() - t_start
    log.info("nominal design: attenuation %s dB (%.1f s)", np.round(ev["attenuation_db"], 2), t_design)
    study = MonteCarloStudy(
        nominal=design, K=res.K, tau=prob.tau, W=prob.W, filt=prob.filt, scatter=scatter_from_config(cfg),
        seed=int(get("experiment.seed")), n_modes=int(prob.reduced.n_modes),
        eigensolver=s["montecarlo.eigensolver"], controller=s["montecarlo.controller"],
        Q=prob.Q, R=prob.R, redesign_steps=int(s["montecarlo.redesign_steps"]),
        redesign_lbfgs_steps=int(s["montecarlo.redesign_lbfgs_steps"]))
    n = int(s["montecarlo.samples"])
    samples, stats, timing = run_study(
        study, n, chunk=int(s["montecarlo.chunk"]), strategy=s["montecarlo.strategy"],
        batch_size=int(s["montecarlo.batch_size"]), progress=bool(s["montecarlo.progress"]) and not quiet,
        watchdog_s=float(s["montecarlo.watchdog_s"]) or None, timeout_s=float(s["montecarlo.timeout_s"]) or None)
    log.info("montecarlo: %d samples on %d device(s), %.1f samples/s; stable %.3f; min attenuation "
             "p5/p50/p95 %s dB", n, stats["devices"], stats["throughput_samples_per_s"] or 0.0,
             stats["stable_fraction"], stats["attenuation_db_quantiles"])
    sim = None
    ns = min(int(s["montecarlo.sim_samples"]), n)
    if ns > 0 and study.controller == "fixed":
        sim = time_simulation_check(study, range(ns), float(s["montecarlo.sim_seconds"]),
                                    int(get("disturbance.seed")))
    summary = dict(
        samples=n,
        devices=stats["devices"],
        attenuation_db_quantiles=stats["attenuation_db_quantiles"],
        stable_fraction=stats["stable_fraction"],
        throughput_samples_per_s=stats["throughput_samples_per_s"],
        statistics=stats,
        nominal=dict(attenuation_db=ev["attenuation_db"], min_attenuation_db=float(min(ev["attenuation_db"])),
                     spectral_radius=ev["spectral_radius"], tau=prob.tau, N=prob.N,
                     design_time_s=t_design),
        settings={k: (v if not isinstance(v, float) else float(v)) for k, v in s.items()},
        scatter=dataclasses.asdict(study.scatter),
        seed=int(get("experiment.seed")),
        timing=dict(compile_s=timing["compile_s"], run_s=timing["run_s"], chunk=timing["chunk"],
                    chunks=len(timing["chunk_s"]), strategy=timing["strategy"],
                    batch_size=timing["batch_size"], per_sample_s=timing["run_s"] / n),
        time_simulation_check=sim,
        notes=("Attenuation = 20 log10(open/closed sensor RMS), exact stationary covariance of the "
               "sampled-data POF loop; quantiles over stable samples. Covariance statistics do not "
               "depend on the disturbance seed; time_simulation_check re-simulates the first samples."),
    )
    summary["wall_time_s"] = time.perf_counter() - t_start
    io.save_npz(out / "samples.npz", **{k: np.asarray(v) for k, v in samples.items()})
    if get("output.plots"):
        _histograms(out, samples, stats, int(get("output.dpi")), float(min(ev["attenuation_db"])))
    (out / "summary.json").write_text(json.dumps(json_safe(summary), indent=1, allow_nan=False))
    return summary
