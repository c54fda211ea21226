"""Differentiable linear-algebra kernels shared by the pipeline.

* :func:`sym_eigh` -- symmetric eigendecomposition whose derivative stays finite
  at exactly repeated eigenvalues (custom JVP, DESIGN.md section 3).
* :func:`generalized_eigh` -- ``K phi = lambda M phi`` by Cholesky reduction.
* :func:`dlyap` -- discrete Lyapunov equation ``A X A^T - X + Q = 0`` (SciPy's
  convention) by a Kronecker solve with an adjoint-equation custom VJP.
* :func:`spectral_radius`.

All functions are pure and work under ``jit``, ``grad`` and ``vmap``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl

__all__ = ["sym_eigh", "generalized_eigh", "generalized_eigh_lowest", "dlyap", "spectral_radius", "DEGENERACY_RTOL"]

#: Relative gap below which two eigenvalues are treated as one cluster.
DEGENERACY_RTOL = 1e-8


def _separated(w, gap):
    """Mask of eigenvalue pairs that are *not* one cluster (see :func:`sym_eigh`)."""
    pair = jnp.maximum(jnp.abs(w)[:, None], jnp.abs(w)[None, :])
    floor = 1e3 * jnp.finfo(w.dtype).eps * jnp.max(jnp.abs(w))
    thresh = jnp.maximum(DEGENERACY_RTOL * pair, floor)
    return jnp.abs(gap) > jnp.maximum(thresh, jnp.finfo(w.dtype).tiny)


@jax.custom_jvp
def sym_eigh(a):
    """Eigen-decomposition of a symmetric matrix, degenerate-safe derivative.

    Args:
        a: (n, n) symmetric matrix.

    Returns:
        ``(w, v)``: ascending eigenvalues (n,) and orthonormal eigenvectors as
        columns (n, n), ``a = v diag(w) v^T``.

    Derivative (custom JVP).  With ``a = V diag(w) V^T`` and ``S = V^T da V``
    (symmetrised),

        dw = diag(S),    dV = V (F o S),   F_ij = 1 / (w_j - w_i)  (i != j).

    ``F_ij`` is set to zero when ``|w_i - w_j| <= DEGENERACY_RTOL * max(|w_i|, |w_j|)``
    (or below a rounding floor ``1e3 eps max|w|``): the threshold is relative to the
    pair itself, so well-separated small eigenvalues are never merged because the
    spectrum also holds huge ones.
    Inside a cluster of (numerically) equal eigenvalues the individual
    eigenvectors are not differentiable functions of ``a`` -- any rotation of
    the cluster's basis is an equally valid answer -- and JAX's stock rule
    returns NaN/inf there.  Dropping those terms gives the derivative of *one*
    valid basis, so every quantity that depends only on the cluster's
    subspace (the projector ``V_c V_c^T``, a reduced model's transfer function,
    H2 norms, RMS responses, the cluster's eigenvalue sum) has its exact
    derivative.  The individual eigenvalue derivatives inside a cluster are
    the diagonal of ``V_c^T da V_c`` in the returned basis (their sum is exact).
    """
    w, v = jnp.linalg.eigh(a)
    return w, v


@sym_eigh.defjvp
def _sym_eigh_jvp(primals, tangents):
    (a,), (da,) = primals, tangents
    w, v = sym_eigh(a)
    da = 0.5 * (da + da.T)
    s = v.T @ da @ v
    gap = w[None, :] - w[:, None]  # gap[i, j] = w_j - w_i
    ok = _separated(w, gap)
    # double-where: the inner where keeps 1/gap finite where it is discarded,
    # so no NaN/inf leaks into the reverse pass.
    f = jnp.where(ok, 1.0 / jnp.where(ok, gap, 1.0), 0.0)
    dw = jnp.diagonal(s)
    dv = v @ (f * s)
    return (w, v), (dw, dv)


def generalized_eigh(k, m):
    """Solve ``k phi = lambda m phi`` for symmetric ``k`` and SPD ``m``.

    Cholesky reduction ``m = L L^T``, ``A = L^-1 k L^-T``, ``A u = lambda u``,
    ``phi = L^-T u``; the modes are mass-normalised (``phi^T m phi = I``).

    Args:
        k: (n, n) symmetric stiffness-like matrix.
        m: (n, n) symmetric positive-definite mass-like matrix.

    Returns:
        ``(lam, phi)``: ascending eigenvalues (n,) and mass-normalised modes (n, n).
    """
    chol = jnp.linalg.cholesky(m)
    x = jsl.solve_triangular(chol, k, lower=True)  # L^-1 k
    a = jsl.solve_triangular(chol, x.T, lower=True)  # L^-1 (L^-1 k)^T = L^-1 k L^-T
    a = 0.5 * (a + a.T)
    lam, u = sym_eigh(a)
    phi = jsl.solve_triangular(chol.T, u, lower=False)
    return lam, phi


def _inverse_eigh(k, m):
    chol = jnp.linalg.cholesky(k)
    x = jsl.solve_triangular(chol, m, lower=True)
    b = jsl.solve_triangular(chol, x.T, lower=True)
    b = 0.5 * (b + b.T)
    mu, u = jnp.linalg.eigh(b)
    mu, u = mu[::-1], u[:, ::-1]  # descending mu = ascending lambda
    # mu > 0 for SPD m; the double where keeps 1/mu finite (and NaN-free in gradients)
    ok = mu > 0
    mu_safe = jnp.where(ok, mu, 1.0)
    lam = jnp.where(ok, 1.0 / mu_safe, jnp.inf)
    phi = jsl.solve_triangular(chol.T, u, lower=False) / jnp.sqrt(mu_safe)[None, :]
    return lam, phi


@jax.custom_jvp
def generalized_eigh_lowest(k, m):
    """``k phi = lambda m phi`` solved through the inverse problem, accurate at the low end.

    A dense symmetric eigensolver has an *absolute* error of about
    ``eps * max|lambda|``.  Frame models have a huge spread (axial modes of short
    segments reach omega^2 ~ 1e16 when beams are subdivided), so the lowest
    modes -- the ones that matter -- would lose up to 1e-4 of relative accuracy
    in :func:`generalized_eigh`.  Here ``k = L L^T`` (k must be SPD: no rigid-body
    modes), ``B = L^-1 m L^-T``, ``B u = mu u`` with ``mu = 1 / lambda``; the
    largest ``mu`` (lowest modes) now carry an error of ``eps * mu_max``, i.e.
    full relative accuracy.  ``phi = L^-T u / sqrt(mu)`` is mass-normalised.

    Derivative (custom JVP, Nelson's form for mass-normalised modes).  With
    ``G = phi^T dk phi`` and ``H = phi^T dm phi``,

        dlambda_i = G_ii - lambda_i H_ii,
        dphi_i = sum_{j not in c(i)} phi_j (G_ji - lambda_i H_ji) / (lambda_i - lambda_j)
                 - 1/2 sum_{j in c(i)} phi_j H_ji,

    where ``c(i)`` is the cluster of eigenvalues equal to ``lambda_i`` (same rule as
    :func:`sym_eigh`).  The within-cluster term keeps ``phi^T m phi = I`` to first
    order; the arbitrary rotation inside a cluster is set to zero, so every
    quantity that depends only on a whole cluster's (mass-normalised) subspace gets
    its exact derivative.

    Returns:
        ``(lam, phi)`` ascending, as :func:`generalized_eigh`.  A non-SPD ``k``
        (a mechanism) gives NaN, which callers check.
    """
    return _inverse_eigh(k, m)


@generalized_eigh_lowest.defjvp
def _gen_eigh_lowest_jvp(primals, tangents):
    k, m = primals
    dk, dm = tangents
    lam, phi = generalized_eigh_lowest(k, m)
    dk = 0.5 * (dk + dk.T)
    dm = 0.5 * (dm + dm.T)
    g = phi.T @ dk @ phi
    h = phi.T @ dm @ phi
    gap = lam[None, :] - lam[:, None]  # gap[j, i] = lambda_i - lambda_j
    ok = _separated(lam, gap)
    inv = jnp.where(ok, 1.0 / jnp.where(ok, gap, 1.0), 0.0)  # double where
    coef = jnp.where(ok, (g - h * lam[None, :]) * inv, -0.5 * h)  # coef[j, i]
    dlam = jnp.diagonal(g) - lam * jnp.diagonal(h)
    dphi = phi @ coef
    return (lam, phi), (dlam, dphi)


def _dlyap_solve(a, q):
    n = a.shape[0]
    big = jnp.eye(n * n, dtype=a.dtype) - jnp.kron(a, a)
    x = jnp.linalg.solve(big, q.reshape(-1))
    return x.reshape(n, n)


@jax.custom_vjp
def dlyap(a, q):
    """Solve the discrete Lyapunov equation ``a X a^T - X + q = 0``.

    Same convention as :func:`scipy.linalg.solve_discrete_lyapunov`.  A dense
    Kronecker solve, ``(I - a (x) a) vec(X) = vec(q)``: exact and fast for the
    small systems of this package (n <= ~30).  ``a`` must be Schur stable
    (spectral radius < 1); otherwise the result is not a Gramian (check with
    :func:`spectral_radius`).

    Args:
        a: (n, n) state matrix.
        q: (n, n) right-hand side.

    Returns:
        X, (n, n).

    Gradient (custom VJP).  Differentiating, ``dX = dlyap(a, da X a^T + a X da^T + dq)``.
    With the adjoint ``Y = dlyap(a^T, Xbar)``, i.e. ``a^T Y a - Y + Xbar = 0``,

        qbar = Y,      abar = Y a X^T + Y^T a X.
    """
    return _dlyap_solve(a, q)


def _dlyap_fwd(a, q):
    x = _dlyap_solve(a, q)
    return x, (a, x)


def _dlyap_bwd(res, xbar):
    a, x = res
    y = _dlyap_solve(a.T, xbar)
    abar = y @ a @ x.T + y.T @ a @ x
    return abar, y


dlyap.defvjp(_dlyap_fwd, _dlyap_bwd)


def spectral_radius(a):
    """Largest eigenvalue modulus of a square matrix (not differentiable at ties)."""
    return jnp.max(jnp.abs(jnp.linalg.eigvals(a)))
