"""A SciPy re-analysis of one platform on the realistic plant, as a controls engineer writes it.

The reference side of ``benchmarks/run.py``'s ``realistic`` section.  It shares no
numerical code with jaxplat (``tests/test_benchmarks.py`` checks that it imports nothing
from it) and takes plain NumPy arrays:

1. **plant build** (:func:`modal_plant`): the FE model, its constraints and *every*
   mode (``scipy.linalg.eigh``) with the piezo actuator and sensor modal matrices:
   ``scipy_reference.reduced_plant`` with all modes;
2. **fast sampling** (:func:`sample`) of the continuous loop plant (the evaluation plant
   with its AA filters and the band-limit filter of the disturbance, given as arrays),
   in the balanced modal coordinates ``x = S xt`` (modal rates scaled by omega):
   ZOH by one ``scipy.linalg.expm`` of ``[[A, B], [0, 0]] Delta`` and the exact noise
   covariance over a step by Van Loan's ``expm([[-A, E W E^T], [0, A^T]] Delta)``;
3. **closed loop** (:func:`closed_loop_stats`) with a time-invariant compensator at the
   fast rate and ``d`` steps of computation delay (a shift register): its stationary
   covariance by ``scipy.linalg.solve_discrete_lyapunov`` (for a time-invariant loop the
   periodic covariance at every fast instant is this one), the RMS of the outputs, and the
   spectral radius and slowest decay rate over one output period at 1x and ``margin`` x
   the gains from ``numpy.linalg.eigvals`` of the one-step closed loop.  The Lyapunov
   solve is the squared Smith (doubling) iteration stopped at convergence:
   ``solve_discrete_lyapunov`` (bilinear) is fast but inaccurate on these loops
   (:func:`stein`).

Run it with one BLAS thread (``benchmarks/run.py`` pins it) for the comparison.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy_reference as sr

__all__ = ["modal_plant", "sample", "delayed", "stein", "closed_loop_stats", "evaluate"]


def modal_plant(p, n_sub: int = 1, n_modes: int | None = None) -> dict:
    """Every mode of the FE model (``n_modes=None``) and the modal input/output matrices."""
    n = n_modes
    if n is None:
        K, M, _, _, xyz, nn = sr.assemble(p, n_sub)
        n = sr.constrain(p, K, M, xyz, nn)[0].shape[0]
    return sr.reduced_plant(p, n, n_sub)


def sample(A, B, E, W, scale, delta):
    """``(Phi, Gamma, Qd)`` at ``delta``: exact ZOH and the exact covariance of continuous
    white noise of intensity ``W`` into ``E`` over one step, in balanced coordinates."""
    s = np.asarray(scale, dtype=float)
    At = A * s[None, :] / s[:, None]
    Bt = B / s[:, None]
    Et = E / s[:, None]
    n, m = B.shape
    blk = np.zeros((n + m, n + m))
    blk[:n, :n], blk[:n, n:] = At, Bt
    ex = sla.expm(blk * delta)
    phi, gam = ex[:n, :n], ex[:n, n:]
    vl = np.zeros((2 * n, 2 * n))
    vl[:n, :n], vl[:n, n:], vl[n:, n:] = -At, Et @ W @ Et.T, At.T
    ev = sla.expm(vl * delta)
    qd = ev[n:, n:].T @ ev[:n, n:]
    qd = 0.5 * (qd + qd.T)
    return phi * s[:, None] / s[None, :], gam * s[:, None], qd * s[:, None] * s[None, :]


def delayed(Ac, Bc, Cc, Dc, steps: int):
    """The compensator with its output delayed by ``steps`` fast steps (shift register)."""
    if steps == 0:
        return Ac, Bc, Cc, Dc
    nc, p = Bc.shape
    m = Cc.shape[0]
    nd = m * steps
    A = np.zeros((nc + nd, nc + nd))
    A[:nc, :nc], A[nc:nc + m, :nc] = Ac, Cc
    A[nc + m:, nc:nc + nd - m] = np.eye(nd - m)
    B = np.zeros((nc + nd, p))
    B[:nc], B[nc:nc + m] = Bc, Dc
    C = np.zeros((m, nc + nd))
    C[:, nc + nd - m:] = np.eye(m)
    return A, B, C, np.zeros((m, p))


def _closed(phi, gam, C, Ac, Bc, Cc, Dc):
    n, nc = phi.shape[0], Ac.shape[0]
    A = np.zeros((n + nc, n + nc))
    A[:n, :n] = phi + gam @ Dc @ C
    A[:n, n:] = gam @ Cc
    A[n:, :n] = Bc @ C
    A[n:, n:] = Ac
    return A


def stein(A, Q, method: str = "doubling", tol: float = 1e-15, max_iter: int = 64):
    """``X = A X A^T + Q`` for a Schur-stable ``A``.

    ``method="doubling"`` (the reference): the squared Smith iteration ``X <- X + A_k X A_k^T``,
    ``A_{k+1} = A_k^2``, stopped when the increment is below ``tol`` of ``X``.
    ``method="bilinear"``: ``scipy.linalg.solve_discrete_lyapunov(A, Q)`` (SciPy's choice for
    n > 10), which is *not* accurate on these near-critical loops: measured relative residuals
    2e-4 (PPF) and 2e-2 (robust LQG) in physical coordinates, 6e-8 (PPF) in the balanced ones,
    where the doubling reaches 2e-15 (docs/performance.md).
    """
    if method == "bilinear":
        return sla.solve_discrete_lyapunov(A, Q)
    if method != "doubling":
        raise ValueError(f"method must be 'doubling' or 'bilinear', got {method!r}")
    X, Ak = Q.copy(), A.copy()
    for _ in range(max_iter):
        D = Ak @ X @ Ak.T
        X = X + D
        if np.linalg.norm(D) <= tol * np.linalg.norm(X):
            break
        Ak = Ak @ Ak
    return X


def closed_loop_stats(phi, gam, qd, C, Cz, Dzu, comp, delay: int, N: int, tau: float, scale, margin: float = 2.0,
                      method: str = "doubling"):
    """Stationary statistics of the fast-rate loop with the (undelayed) compensator ``comp``.

    Args:
        comp: ``(Ac, Bc, Cc, Dc)`` of the compensator (time-invariant), before the delay.
        scale: (n_s,) balancing of the first plant states (eigenvalues and the Lyapunov
            solve are taken there).
        method: the Lyapunov solver (:func:`stein`).

    Returns:
        dict ``z_rms``, ``u_rms``, ``y_rms``, ``spectral_radius`` (over one output period),
        ``spectral_radius_2x``, ``decay`` and ``decay_2x`` (slowest decay rate, 1/s).
    """
    Ac, Bc, Cc, Dc = delayed(*comp, delay)
    n, nc = phi.shape[0], Ac.shape[0]
    A = _closed(phi, gam, C, Ac, Bc, Cc, Dc)
    s = np.concatenate([np.asarray(scale, float), np.ones(n + nc - len(scale))])

    def radius(a):
        lam = np.linalg.eigvals(a * s[None, :] / s[:, None])
        r = float(np.max(np.abs(lam)))
        return r**N, -np.log(r) * N / tau

    rho, dec = radius(A)
    rho2, dec2 = radius(_closed(phi, gam, C, Ac, Bc, margin * Cc, margin * Dc))
    Q = np.zeros((n + nc, n + nc))
    Q[:n, :n] = qd
    # in balanced coordinates: physical ones span ~16 orders of magnitude (Phi's entries up
    # to 1e8 with every mode)
    ss = s[:, None] * s[None, :]
    Xt = stein(A * (s[None, :] / s[:, None]), Q / ss, method) if rho < 1.0 else None
    X = None if Xt is None else Xt * ss
    gu = np.hstack([Dc @ C, Cc])
    gz = np.hstack([Cz, np.zeros((Cz.shape[0], nc))]) + Dzu @ gu
    gy = np.hstack([C, np.zeros((C.shape[0], nc))])

    def rms(g):
        if X is None:
            return np.full(g.shape[0], np.inf)
        return np.sqrt(np.maximum(np.einsum("ri,ij,rj->r", g, X, g), 0.0))

    return dict(z_rms=rms(gz), u_rms=rms(gu), y_rms=rms(gy), spectral_radius=rho, spectral_radius_2x=rho2,
                decay=dec, decay_2x=dec2)


def evaluate(p, n_sub, loop_plant: dict, comp, delay: int, N: int, tau: float, margin: float = 2.0,
             build: bool = True, method: str = "doubling") -> dict:
    """Plant build (``build``), fast sampling and the closed-loop statistics of one platform.

    ``loop_plant``: arrays ``A, B, E, C, Cz, Dzu, W, scale`` of the continuous loop plant
    (evaluation plant with AA filters, shaped disturbance) and ``delta``.
    """
    out = {}
    if build:
        out["modal"] = modal_plant(p, n_sub)
    lp = loop_plant
    phi, gam, qd = sample(lp["A"], lp["B"], lp["E"], lp["W"], lp["scale"], lp["delta"])
    out.update(closed_loop_stats(phi, gam, qd, lp["C"], lp["Cz"], lp["Dzu"], comp, delay, N, tau, lp["scale"],
                                 margin, method))
    out["Phi"], out["Gamma"], out["Qd"] = phi, gam, qd
    return out
