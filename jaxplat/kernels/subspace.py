"""Partial generalised eigensolver: subspace iteration with an implicit VJP.

An alternative to :func:`jaxplat.kernels.linalg.generalized_eigh_lowest` for large meshes
(``O(n^2 p)`` per iteration after one Cholesky factorisation), selected by
``eigensolver="subspace"`` in :func:`jaxplat.plant.statespace.projected_plant`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl

from .linalg import DEGENERACY_RTOL

__all__ = ["subspace_eigh"]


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

    A partial alternative to :func:`jaxplat.kernels.linalg.generalized_eigh_lowest` for large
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
    :func:`jaxplat.kernels.linalg.sym_eigh`, and ``-phi_i^T dM phi_i / 2`` along ``phi_i``) and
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

