"""Algebraic Riccati equations in JAX: discrete (DARE) and continuous (CARE), differentiable.

Both are solved by the structured doubling algorithm (SDA; Chu, Fan, Lin and Wang,
Linear Algebra Appl. 2004-2005): matrix products and ``n x n`` solves only, ``O(n^3)``
per doubling, quadratic convergence, no Schur or QZ decomposition (which JAX can
neither differentiate nor batch well), so both batch under ``vmap`` and run on GPUs.
Derivatives are implicit (``custom_vjp``): the adjoint of a Riccati equation is one
Lyapunov (Stein) equation with the closed-loop matrix, solved by the package's
doubling solvers (:func:`jaxplat.kernels.linalg.dlyap`, :func:`jaxplat.kernels.linalg.clyap`); the
iterations are never differentiated.

Conventions are SciPy's: :func:`dare` is ``scipy.linalg.solve_discrete_are(A, B, Q, R,
s=S)`` and :func:`care` is ``scipy.linalg.solve_continuous_are(A, B, Q, R, s=S)``; the
optimal gains (``u = -K x``) are :func:`dare_gain` and :func:`care_gain`.  docs/synthesis.md
has the measured accuracy on the evaluation plant.

Conditioning.  The doubling converges in any coordinates, but the evaluation plant in
physical coordinates spans 16 orders of magnitude; solve it in the balanced modal
coordinates of the sampling (``x = S x~``, :attr:`jaxplat.control.sampling.FastSystem.scale`), as
:mod:`jaxplat.control.synthesis` does.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..errors import RiccatiInputError
from ..kernels.linalg import clyap, dlyap

__all__ = ["dare", "care", "dare_gain", "care_gain", "RiccatiInputError"]


def _sym(x):
    return 0.5 * (x + x.T)


def _check(A, B, Q, R, S):
    n, m = B.shape if B.ndim == 2 else (None, None)
    bad = (A.ndim != 2 or A.shape != (n, n) or Q.shape != (n, n) or R.shape != (m, m)
           or (S is not None and S.shape != (n, m)))
    if bad:
        raise RiccatiInputError(
            f"Riccati: need A (n, n), B (n, m), Q (n, n), R (m, m), S (n, m); got A {A.shape}, B {B.shape}, "
            f"Q {Q.shape}, R {R.shape}" + ("" if S is None else f", S {S.shape}"))


def _prepare(A, B, Q, R, S):
    A, B, Q, R = (jnp.asarray(x) for x in (A, B, Q, R))
    S = None if S is None else jnp.asarray(S)
    _check(A, B, Q, R, S)
    dtype = jnp.result_type(A, B, Q, R, jnp.float32, *(() if S is None else (S,)))
    S = jnp.zeros(B.shape, dtype) if S is None else S
    return (x.astype(dtype) for x in (A, B, Q, R, S))


def _doubling(a, g, h):
    """SDA iteration from ``(A_0, G_0, H_0)``; returns ``(H_inf, converged)``.

    ``A_{k+1} = A_k (I + G_k H_k)^{-1} A_k``, ``G_{k+1} = G_k + A_k (I + G_k H_k)^{-1} G_k A_k^T``,
    ``H_{k+1} = H_k + A_k^T H_k (I + G_k H_k)^{-1} A_k``.  ``H_k`` converges quadratically to
    the stabilising solution (error ``~ rho_cl^(2^(k+1))``).  Stops when the update of ``H``
    is below ``8 eps ||H||`` (Frobenius) or after 64 doublings (``1 - rho_cl`` at the rounding
    level); ``converged`` is False then, and on a non-finite iterate.
    """
    n = a.shape[0]
    eye = jnp.eye(n, dtype=a.dtype)
    tol = 8 * jnp.finfo(a.dtype).eps

    def cond(c):
        _, _, _, k, rel = c
        return (k < 64) & (rel > tol) & jnp.isfinite(rel)

    def body(c):
        a_, g_, h_, k, _ = c
        w = eye + g_ @ h_
        wa = jnp.linalg.solve(w, a_)
        wg = jnp.linalg.solve(w, g_)
        dh = a_.T @ h_ @ wa
        h_n = _sym(h_ + dh)
        rel = jnp.linalg.norm(dh) / jnp.maximum(jnp.linalg.norm(h_n), jnp.finfo(a.dtype).tiny)
        return a_ @ wa, _sym(g_ + a_ @ wg @ a_.T), h_n, k + 1, rel

    init = (a, _sym(g), _sym(h), jnp.asarray(0, jnp.int32), jnp.asarray(1.0, a.dtype))
    _, _, h, _, rel = jax.lax.while_loop(cond, body, init)
    return h, rel <= tol


def _no_cross(A, B, Q, R, S):
    """Remove the cross term: ``A - B R^-1 S^T``, ``Q - S R^-1 S^T`` (same solution)."""
    rinv_st = jnp.linalg.solve(R, S.T)
    return A - B @ rinv_st, _sym(Q - S @ rinv_st)


# ----------------------------------------------------------------------------- DARE


def dare_gain(A, B, R, S, P):
    """``K = (R + B^T P B)^-1 (B^T P A + S^T)``: the optimal ``u = -K x`` of the DARE solution ``P``."""
    return jnp.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + S.T)


def _dare_solve(A, B, Q, R, S):
    # a common scale of (Q, R, S) leaves the gain unchanged and scales P: normalising keeps
    # weights such as Q = 1e12 I harmless in the solves of the doubling
    c = jnp.linalg.norm(Q) + jnp.linalg.norm(R)
    a, q = _no_cross(A, B, Q / c, R / c, S / c)
    g = B @ jnp.linalg.solve(R / c, B.T)
    h, ok = _doubling(a, g, q)
    # one Newton (Hewer) step from the doubling's solution, in correction form: with K the
    # gain of P and A_c = A - B K, the step P + E solves E = A_c^T E A_c + Res(P) (a Stein
    # equation, dlyap's doubling).  It removes the doubling's accumulated rounding (relative
    # residual 1e-9 -> 1e-15 on badly scaled random systems, tests); solving for the small
    # correction keeps more digits than solving for P itself
    rn = R / c
    k = dare_gain(a, B, rn, jnp.zeros_like(B), h)
    ac = a - B @ k
    res = a.T @ h @ a - h - a.T @ h @ B @ k + q
    h = h + _sym(dlyap(ac.T, _sym(res)))
    return jnp.where(ok, h * c, jnp.nan)


@jax.custom_vjp
def _dare(A, B, Q, R, S):
    return _dare_solve(A, B, Q, R, S)


def _dare_fwd(A, B, Q, R, S):
    P = _dare_solve(A, B, Q, R, S)
    return P, (A, B, R, S, P)


def _dare_bwd(res, pbar):
    # Implicit differentiation.  At the optimal gain K the DARE reads
    #   P = A_c^T P A_c + Q - S K - K^T S^T + K^T R K,   A_c = A - B K,
    # and K is stationary for the right-hand side (envelope theorem), so
    #   dP = A_c^T dP A_c + M,  M = (dA - dB K)^T P A_c + A_c^T P (dA - dB K) + dQ - dS K - K^T dS^T + K^T dR K.
    # With Y solving the adjoint Stein equation A_c Y A_c^T - Y + sym(Pbar) = 0,
    # <Pbar, dP> = <Y, M>, which gives the cotangents below (Y and P symmetric).
    A, B, R, S, P = res
    K = dare_gain(A, B, R, S, P)
    Ac = A - B @ K
    Y = _sym(dlyap(Ac, _sym(pbar)))
    PAY = P @ Ac @ Y
    return 2 * PAY, -2 * PAY @ K.T, Y, K @ Y @ K.T, -2 * Y @ K.T


_dare.defvjp(_dare_fwd, _dare_bwd)


def dare(A, B, Q, R, S=None):
    """Stabilising solution of the discrete algebraic Riccati equation.

    ``A^T P A - P - (A^T P B + S) (R + B^T P B)^-1 (B^T P A + S^T) + Q = 0``, the LQ problem
    ``x_{k+1} = A x_k + B u_k``, cost ``sum x^T Q x + 2 x^T S u + u^T R u``; same as
    ``scipy.linalg.solve_discrete_are(A, B, Q, R, s=S)``.  Pure JAX (``jit``, ``vmap``,
    reverse-mode ``grad`` by implicit differentiation; not forward mode).

    Args:
        A: (n, n); B: (n, m); Q: (n, n) symmetric PSD (symmetrised); R: (m, m) symmetric PD
            (symmetrised); S: optional (n, m) cross weight.

    Returns:
        P, (n, n) symmetric.  All NaN (value and gradient) when the doubling does not
        converge: ``(A, B)`` not stabilisable, ``(Q, A)`` with unobservable modes on the
        unit circle, or a closed loop within rounding of the unit circle.

    Raises:
        RiccatiInputError: inconsistent shapes.
    """
    A, B, Q, R, S = _prepare(A, B, Q, R, S)
    return _dare(A, B, _sym(Q), _sym(R), S)


# ----------------------------------------------------------------------------- CARE


def care_gain(B, R, S, X):
    """``K = R^-1 (B^T X + S^T)``: the optimal ``u = -K x`` of the CARE solution ``X``."""
    return jnp.linalg.solve(R, B.T @ X + S.T)


def _care_solve(A, B, Q, R, S, shift):
    c = jnp.linalg.norm(Q) + jnp.linalg.norm(R)
    a, h = _no_cross(A, B, Q / c, R / c, S / c)
    g = _sym(B @ jnp.linalg.solve(R / c, B.T))
    n = a.shape[0]
    eye = jnp.eye(n, dtype=a.dtype)
    # SDA-1 (Chu, Fan, Lin 2005): a Cayley transform with shift gamma > 0 turns the CARE
    # A^T X + X A - X G X + H = 0 into the doubling's (A_0, G_0, H_0):
    #   A_g = A - gamma I,  W_g = A_g^T + H A_g^-1 G,  V_g = A_g + G A_g^-T H,
    #   A_0 = I + 2 gamma V_g^-1,  G_0 = 2 gamma A_g^-1 G W_g^-1,  H_0 = 2 gamma W_g^-1 H A_g^-1.
    # gamma: about the geometric mean of A's eigenvalue moduli (as jaxplat.kernels.linalg.clyap), so that
    # a spectrum spread over decades maps as far inside the unit circle as one shift allows.
    if shift is None:
        # stop_gradient: the shift only conditions the transform, X does not depend on it.
        # 1.3 x the geometric mean, not the mean itself: A - gamma I must be nonsingular, and
        # with n = 1 a positive A would sit exactly on the mean (measured: NaN for A = 1.2)
        _, logdet = jnp.linalg.slogdet(jax.lax.stop_gradient(a))
        gam = 1.3 * jnp.exp(logdet / n)
        gam = jnp.where(jnp.isfinite(gam) & (gam > 0), gam, 1.0)
    else:
        gam = jnp.asarray(shift, a.dtype)
    ag = a - gam * eye
    agi_g = jnp.linalg.solve(ag, g)  # A_g^-1 G
    wg = ag.T + h @ agi_g
    vg = ag + g @ jnp.linalg.solve(ag.T, h)
    a0 = eye + 2 * gam * jnp.linalg.inv(vg)
    g0 = 2 * gam * jnp.linalg.solve(wg.T, agi_g.T).T  # A_g^-1 G W_g^-1
    h0 = 2 * gam * jnp.linalg.solve(wg, jnp.linalg.solve(ag.T, h.T).T)  # W_g^-1 H A_g^-1
    x, ok = _doubling(a0, g0, h0)
    # one Newton (Kleinman) step in correction form (see _dare_solve): A_c^T E + E A_c + Res(X) = 0.
    # Measured on the evaluation plant (232 states): relative residual 6.7e-10 after the doubling
    # and a Newton step for X itself (more such steps do not improve it), 5e-11 with the correction
    k = care_gain(B, R / c, jnp.zeros_like(B), x)
    ac = a - B @ k
    res = a.T @ x + x @ a - x @ g @ x + h
    x = x + _sym(clyap(ac.T, _sym(res)))
    return jnp.where(ok, x * c, jnp.nan)


@jax.custom_vjp
def _care(A, B, Q, R, S, shift):
    return _care_solve(A, B, Q, R, S, shift)


def _care_fwd(A, B, Q, R, S, shift):
    X = _care_solve(A, B, Q, R, S, shift)
    return X, (A, B, R, S, X, shift)


def _care_bwd(res, xbar):
    # Implicit differentiation.  At the optimal K = R^-1 (B^T X + S^T), A_c = A - B K:
    #   A_c^T X + X A_c + Q - S K - K^T S^T + K^T R K = 0 (K stationary), so
    #   A_c^T dX + dX A_c + M = 0,  M = (dA - dB K)^T X + X (dA - dB K) + dQ - dS K - K^T dS^T + K^T dR K.
    # With Y solving A_c Y + Y A_c^T + sym(Xbar) = 0: <Xbar, dX> = <Y, M>.
    A, B, R, S, X, shift = res
    K = care_gain(B, R, S, X)
    Ac = A - B @ K
    Y = _sym(clyap(Ac, _sym(xbar)))
    XY = X @ Y
    zero_shift = None if shift is None else jnp.zeros_like(shift)
    return 2 * XY, -2 * XY @ K.T, Y, K @ Y @ K.T, -2 * Y @ K.T, zero_shift


_care.defvjp(_care_fwd, _care_bwd)


def care(A, B, Q, R, S=None, *, shift=None):
    """Stabilising solution of the continuous algebraic Riccati equation.

    ``A^T X + X A - (X B + S) R^-1 (B^T X + S^T) + Q = 0``, the LQ problem ``x' = A x + B u``,
    cost ``int x^T Q x + 2 x^T S u + u^T R u``; same as
    ``scipy.linalg.solve_continuous_are(A, B, Q, R, s=S)``.  Pure JAX (``jit``, ``vmap``,
    reverse-mode ``grad`` by implicit differentiation).

    Args:
        A, B, Q, R, S: as :func:`dare`.
        shift: Cayley shift ``gamma > 0`` (default: ``1.3 |det A'|^(1/n)`` of the cross-term-free
            ``A' = A - B R^-1 S^T``; pass one explicitly when ``A'`` is singular).

    Returns:
        X, (n, n) symmetric; all NaN when the doubling does not converge.
    """
    A, B, Q, R, S = _prepare(A, B, Q, R, S)
    return _care(A, B, _sym(Q), _sym(R), S, None if shift is None else jnp.asarray(shift, A.dtype))
