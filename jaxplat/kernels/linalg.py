"""Differentiable linear-algebra kernels shared by the pipeline.

* :func:`sym_eigh` -- symmetric eigendecomposition whose derivative stays finite
  at exactly repeated eigenvalues (custom JVP; docs/model.md).
* :func:`generalized_eigh` -- ``K phi = lambda M phi`` by Cholesky reduction.
* :func:`dlyap` -- discrete Lyapunov equation ``A X A^T - X + Q = 0`` (SciPy's
  convention) by the squared Smith (doubling) iteration, matrix products only,
  ``O(n^3)``, with an adjoint-equation custom VJP that reuses the forward's
  solution and doubling count.
* :func:`dlyap_spectral` -- the same equation through the eigendecomposition of ``A``,
  returning also ``ln|lambda_i(A)|`` (one ``eig`` for the solution, its adjoint and the
  eigenvalue derivatives; custom VJP; falls back to the doubling where the eigenvectors
  are ill-conditioned).
* :func:`clyap` -- continuous Lyapunov equation ``A X + X A^T + Q = 0`` by a
  Cayley transform to :func:`dlyap`.
* :func:`spectral_radius`.

All functions are pure and work under ``jit``, ``grad`` and ``vmap``.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl

from ..errors import LyapunovInputError

__all__ = ["expm_small", "sym_eigh", "generalized_eigh", "generalized_eigh_lowest", "dlyap", "dlyap_spectral", "clyap",
           "spectral_radius", "DEGENERACY_RTOL", "EIG_RESIDUAL_TOL", "LyapunovInputError"]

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


def _max_doublings(dtype):
    """Doublings after which :func:`dlyap` gives up: ``nmant + 1`` (53 in float64, 24 in float32).

    The stopping test ``||a^(2^k)||^2 <= eps`` needs ``2^(k+1) >= log(1/eps) / (1 - rho)``
    (measured, random 12 x 12 in float64: 8 doublings at ``rho = 0.9``, 18 at 0.9999, 25
    at ``1 - 1e-6``, 45 at ``1 - 1e-12``).  A problem that is still not converged
    after ``2^(nmant+1) = 2 / eps`` terms has ``1 - rho`` at the rounding level: its
    condition number ``~1 / (1 - rho^2)`` exceeds ``1 / eps``, so no digit of X is
    meaningful, and rounding in the repeated squaring can even make the powers of a
    matrix with ``rho = 1`` (a rotation) decay.  Such problems return NaN.
    """
    return jnp.finfo(dtype).nmant + 1


def _check_square(name, x, n=None):
    if x.ndim != 2 or x.shape[0] != x.shape[1] or (n is not None and x.shape[0] != n):
        want = "(n, n)" if n is None else f"({n}, {n})"
        raise LyapunovInputError(f"{name} must be a square matrix of shape {want}; got shape {x.shape}")


def _smith_doubling(a, q):
    """Squared Smith iteration for ``X = a X a^T + q``; returns ``(X, k, converged)``.

    With ``A_0 = a``, ``X_0 = q`` and ``X_{k+1} = X_k + A_k X_k A_k^T``,
    ``A_{k+1} = A_k^2``, ``X_k`` is the partial Smith sum
    ``sum_{j < 2^k} a^j q a^{j,T}`` and ``A_k = a^(2^k)``.  The tail obeys
    ``X - X_k = A_k X A_k^T``, so ``||X - X_k||_2 <= ||A_k||_2^2 ||X||_2``: the loop
    stops at the first ``k`` with ``||A_k||_F^2 <= eps`` (the Frobenius norm bounds
    the 2-norm), i.e. when the tail is below rounding.  The test is on the actual
    powers, not on ``rho``, so transient growth of non-normal matrices is covered.

    Why a ``while_loop`` and not a fixed count: the count needed grows like
    ``log2(log(eps) / log(rho))`` -- 8 doublings at ``rho = 0.9``, 18 at 0.9999, 25
    at ``1 - 1e-6`` (the design loop's ``rho_max``).  A fixed count safe for the
    last case would double the cost of the common ``rho ~ 0.9`` solve; a
    ``while_loop`` costs a scalar test per doubling.  Under ``vmap`` the batched loop
    runs to the slowest member, but members that have converged keep their state
    (JAX's batched ``while`` selects on the per-member predicate), so a member's
    result does not depend on its batch mates (tested to 1e-13).

    The loop also stops when ``||A_k||`` is not finite (``rho > 1``: the powers
    overflow after ``~log2(709 / log(rho))`` doublings) or after
    :func:`_max_doublings` (``rho`` within rounding of 1).  ``converged`` is False in
    both cases.

    ``k`` is the number of doublings done; the adjoint (:func:`_smith_adjoint`) runs
    exactly that many.  The powers ``A_k`` are *not* stored for it: a buffer of
    the powers in the loop carry is selected element-wise
    on every doubling under ``vmap`` (JAX's batched ``while``), which measured 4x
    slower for a batch of 8 at n = 40 (11.5 ms vs 2.9 ms, value and gradient);
    recomputing ``A_{k+1} = A_k^2`` costs one product per doubling, and the
    unbatched timing did not change measurably (docs/batching.md).
    """
    tol = jnp.finfo(a.dtype).eps
    kmax = _max_doublings(a.dtype)

    def nrm2(m):
        return jnp.sum(m * m)

    def cond(c):
        _, _, k, s = c
        return (k < kmax) & (s > tol) & jnp.isfinite(s)

    def body(c):
        x, ak, k, _ = c
        x = x + ak @ x @ ak.T
        ak = ak @ ak
        return x, ak, k + 1, nrm2(ak)

    init = (q, a, jnp.asarray(0, jnp.int32), nrm2(a))
    x, _, k, s = jax.lax.while_loop(cond, body, init)
    return x, k, s <= tol


def _smith_adjoint(a, k, g):
    """``P = sum_{j < 2^k} (a^T)^j g a^j``: ``P_0 = g``, ``P_{i+1} = P_i + A_i^T P_i A_i``."""

    def body(i, c):
        p, ai = c
        return p + ai.T @ p @ ai, ai @ ai

    return jax.lax.fori_loop(0, k, body, (g, a))[0]


@jax.custom_vjp
def dlyap(a, q):
    """Solve the discrete Lyapunov equation ``a X a^T - X + q = 0``.

    Same convention as :func:`scipy.linalg.solve_discrete_lyapunov`.  Squared Smith
    (doubling) iteration, matrix products only, ``O(n^3)`` per doubling
    (``X <- X + A X A^T``, ``A <- A A``; convergence rule in
    :func:`_smith_doubling`).  No LAPACK call, so it batches under ``vmap`` as plain
    matrix products (see ``docs/batching.md``).

    Stability, made explicit.  The series ``X = sum_j a^j q a^{j,T}`` converges iff
    ``rho(a) < 1``.  When it has not converged -- ``rho(a) > 1`` (the powers
    overflow), ``rho(a) = 1``, or ``1 - rho(a)`` at the rounding level (below about
    ``1e-15`` in float64, ``1e-6`` in float32; :func:`_max_doublings`) -- **every
    entry of X is NaN**, and so is the gradient.  Callers detect it with
    ``jnp.isfinite``; :func:`jaxplat.control.pof.pof_cost` then yields NaN, which the
    design loops already treat as a rejected step (they substitute a stable
    stand-in before differentiating, the double-``where`` pattern of
    :func:`jaxplat.control.response.steady_state_covariance`, which gives ``dlyap`` a
    harmless matrix in the unstable branch).  The Kronecker solve used before
    returned a finite, wrong matrix there; NaN is strictly easier to detect.

    Args:
        a: (n, n) state matrix, Schur stable (``rho(a) < 1``).
        q: (n, n) right-hand side (need not be symmetric).

    Returns:
        X, (n, n).  Residual ``||a X a^T - X + q|| / ||X||`` about ``1e-15`` in float64
        up to ``rho = 0.9999`` (tests/test_linalg.py).

    Raises:
        LyapunovInputError: ``a`` not square or ``q`` not of the same shape.

    Gradient (custom VJP).  Differentiating ``a X a^T - X + q = 0`` gives
    ``dX = dlyap(a, da X a^T + a X da^T + dq)``.  For a cotangent ``Xbar``, with the
    adjoint ``P`` solving ``a^T P a - P + Xbar = 0`` (``P = sum_j (a^T)^j Xbar a^j``,
    the transposed series, summed by the same doublings
    ``P <- P + A_k^T P A_k``, ``A_k = a^(2^k)``, for the forward pass's count ``k``),

        <Xbar, dX> = <P, da X a^T + a X da^T + dq>
                   = <P a X^T + P^T a X, da> + <P, dq>,

    i.e. ``qbar = P`` and ``abar = P a X^T + P^T a X``.  The forward pass stops
    when the tail ``a^(2^k)`` is below rounding; the adjoint series has the same
    tail ``A_k^T P A_k``, so the same count ``k`` is sufficient for it.
    """
    x, _ = _dlyap_fwd(a, q)
    return x


def _lyapunov_inputs(a, q):
    """``(a, q, dtype)``: both checked square (``q`` of ``a``'s size) and cast to one float dtype."""
    a = jnp.asarray(a)
    q = jnp.asarray(q)
    _check_square("a", a)
    _check_square("q", q, a.shape[0])
    dtype = jnp.result_type(a, q, jnp.float32)
    return a.astype(dtype), q.astype(dtype), dtype


def _dlyap_fwd(a, q):
    a, q, dtype = _lyapunov_inputs(a, q)
    x, k, ok = _smith_doubling(a, q)
    x = jnp.where(ok, x, jnp.nan)
    return x, (a, x, k)


def _dlyap_bwd(res, xbar):
    a, x, k = res
    p = _smith_adjoint(a, k, xbar.astype(a.dtype))
    abar = p @ a @ x.T + p.T @ a @ x
    return abar, p


dlyap.defvjp(_dlyap_fwd, _dlyap_bwd)


#: Relative residual ``||a X a^T - X + q||_F / ||X||_F`` above which :func:`dlyap_spectral`
#: rejects its eigendecomposition solution and solves by doubling instead.
EIG_RESIDUAL_TOL = 1e-9


def _eig_parts(a):
    """``(lam, V, Vi)`` of ``a = V diag(lam) Vi`` (complex)."""
    lam, v = jnp.linalg.eig(a)
    return lam, v, jnp.linalg.inv(v)


def _eig_solve(lam, v, vi, q):
    """``X = V [(Vi q Vi^H) / (1 - lam_i conj(lam_j))] V^H`` (real part): ``a X a^T - X + q = 0``."""
    qt = vi @ q.astype(vi.dtype) @ jnp.conj(vi).T
    xt = qt / (1.0 - lam[:, None] * jnp.conj(lam)[None, :])
    return jnp.real(v @ xt @ jnp.conj(v).T)


@jax.custom_vjp
def dlyap_spectral(a, q):
    """``a X a^T - X + q = 0`` by the eigendecomposition of ``a``, and ``ln|lambda_i(a)|``.

    With ``a = V diag(lam) V^-1`` (LAPACK ``geev``; complex), ``Qt = V^-1 q V^-H`` and
    ``X = V [Qt_ij / (1 - lam_i conj(lam_j))] V^H``: one ``eig``, one inverse and a few
    complex products, against :func:`dlyap`'s ``log2(1 / (1 - rho))`` doublings of three
    products each.  The same decomposition gives the adjoint solve and the eigenvalue
    derivatives, so a loop's H2 cost and its decay rates cost one ``eig`` together.

    Guard: if the relative residual ``||a X a^T - X + q||_F / ||X||_F`` exceeds
    :data:`EIG_RESIDUAL_TOL` (ill-conditioned eigenvectors: near-defective ``a``) or is not
    finite, ``X`` is solved by :func:`dlyap`'s doubling instead (and its adjoint likewise).
    ``rho(a) >= 1``: ``X`` is NaN, as :func:`dlyap`.

    Args:
        a: (n, n) real; q: (n, n) real.

    Returns:
        ``(X (n, n), log_modulus (n,))``, ``log_modulus_i = ln|lambda_i(a)|`` in LAPACK's order
        (floored at ``ln(tiny)``; ``-ln|lambda| / Delta`` is the decay rate of a loop sampled at
        ``Delta``).

    Gradient (custom VJP).  ``X``: as :func:`dlyap` -- the adjoint ``P`` solves
    ``a^T P a - P + Xbar = 0``; since ``a^T = U diag(lam) U^-1`` with ``U = V^-T``,
    ``P = U [(U^-1 Xbar U^-H)_ij / (1 - lam_i conj(lam_j))] U^H``, and
    ``abar = P a X^T + P^T a X``, ``qbar = P``.  ``log_modulus``: first-order perturbation
    ``d lam_i = (V^-1 da V)_ii`` (simple eigenvalues), ``d ln|lam_i| = Re(d lam_i / lam_i)``,
    so a cotangent ``g`` adds ``Re(V diag(g / lam) V^-1)^T`` to ``abar``.  Eigenvalues at
    ``|lam| <= tiny`` (a delay register's exact zeros) contribute nothing.
    """
    return _dlyap_spectral_fwd(a, q)[0]


def _dlyap_spectral_fwd(a, q):
    a, q, dtype = _lyapunov_inputs(a, q)
    lam, v, vi = _eig_parts(a)
    mod = jnp.abs(lam)
    tiny = jnp.finfo(dtype).tiny
    logmod = jnp.log(jnp.maximum(mod, tiny))
    stable = jnp.max(mod) < 1.0
    xe = _eig_solve(lam, v, vi, q)
    nx = jnp.sqrt(jnp.sum(xe * xe))
    res = a @ xe @ a.T - xe + q
    ok = jnp.isfinite(nx) & (jnp.sqrt(jnp.sum(res * res)) <= EIG_RESIDUAL_TOL * jnp.maximum(nx, tiny))

    def doubling(_):
        x, k, conv = _smith_doubling(a, q)
        return jnp.where(conv, x, jnp.nan), k

    x, k = jax.lax.cond(ok, lambda _: (xe, jnp.asarray(0, jnp.int32)), doubling, None)
    x = jnp.where(stable, x, jnp.nan)
    return (x, logmod), (a, x, lam, v, vi, ok, k)


def _dlyap_spectral_bwd(res, cts):
    a, x, lam, v, vi, ok, k = res
    xbar, gbar = cts
    xbar = xbar.astype(a.dtype)
    # adjoint solve with the transposed decomposition (U = Vi^T, U^-1 = V^T)
    p = jax.lax.cond(ok, lambda _: _eig_solve(lam, vi.T, v.T, xbar), lambda _: _smith_adjoint(a, k, xbar), None)
    abar = p @ a @ x.T + p.T @ a @ x
    tiny = jnp.finfo(a.dtype).tiny
    pos = jnp.abs(lam) > tiny
    coef = jnp.where(pos, gbar.astype(lam.dtype) / jnp.where(pos, lam, 1.0), 0.0)
    abar = abar + jnp.real((v * coef[None, :]) @ vi).T
    return abar, p


dlyap_spectral.defvjp(_dlyap_spectral_fwd, _dlyap_spectral_bwd)


def clyap(a, q):
    """Solve the continuous Lyapunov equation ``a X + X a^T + q = 0`` (``a`` Hurwitz).

    Same convention as :func:`scipy.linalg.solve_continuous_lyapunov` with ``-q``.
    Cayley transform to a discrete equation solved by :func:`dlyap`: with a
    shift ``s > 0``, ``M = (s I - a)^-1`` and ``A_d = M (s I + a)``,

        (sI + a) X (sI + a)^T - (sI - a) X (sI - a)^T = 2 s (a X + X a^T) = -2 s q,

    so ``A_d X A_d^T - X + 2 s M q M^T = 0``.  ``rho(A_d) < 1`` iff ``a`` is Hurwitz.
    The shift is the geometric mean of the eigenvalue moduli, ``|det a|^(1/n)``
    (from the LU factors; a spectrum spread over decades still gives
    ``rho(A_d)`` as far below 1 as one shift allows).  One ``n x n`` LU
    solve plus :func:`dlyap`, ``O(n^3)``; differentiable through both (JAX's
    ``solve`` rule and :func:`dlyap`'s VJP).  A non-Hurwitz ``a`` gives NaN, as
    :func:`dlyap`.

    Args:
        a: (n, n) Hurwitz state matrix.
        q: (n, n) right-hand side.

    Returns:
        X, (n, n).
    """
    a = jnp.asarray(a)
    q = jnp.asarray(q)
    _check_square("a", a)
    _check_square("q", q, a.shape[0])
    n = a.shape[0]
    eye = jnp.eye(n, dtype=a.dtype)
    # stop_gradient: s only scales the transform; X does not depend on it, so its
    # derivative must not be propagated (it would be an exact zero computed
    # through slogdet's LU, i.e. rounding noise).
    _, logdet = jnp.linalg.slogdet(jax.lax.stop_gradient(a))
    s = jnp.exp(logdet / n)
    s = jnp.where(jnp.isfinite(s) & (s > 0), s, 1.0)
    lhs = s * eye - a
    m_q = jnp.linalg.solve(lhs, jnp.concatenate([s * eye + a, q], axis=1))
    a_d = m_q[:, :n]
    mq = m_q[:, n:]  # M q
    q_d = 2.0 * s * jnp.linalg.solve(lhs, mq.T).T  # 2 s M q M^T
    return dlyap(a_d, q_d)


def spectral_radius(a):
    """Largest eigenvalue modulus of a square matrix (not differentiable at ties)."""
    return jnp.max(jnp.abs(jnp.linalg.eigvals(a)))


def expm_small(x):
    """``e^x`` by the degree-12 Taylor polynomial, for ``||x||_1 <= 0.25`` (scaling done by the caller).

    Paterson-Stockmeyer evaluation (``x^2, x^3, x^4`` and three Horner steps in
    ``x^4``): six matrix products, and a derivative that is plain matrix-product AD
    (``jax.scipy.linalg.expm`` differentiates through a Frechet derivative of twice
    the size and compiles every Pade degree it might select).  Truncation error:
    ``||R|| <= ||x||^13 / 13! * e^||x|| <= 3.1e-18`` at ``||x|| = 0.25``, below float64
    round-off; tests/test_loop.py compares the fast sampling built on it with SciPy's
    ``expm``.  Not guarded: a caller that does not scale ``x`` gets a wrong answer.
    """
    n = x.shape[-1]
    eye = jnp.eye(n, dtype=x.dtype)
    c = [1.0 / math.factorial(k) for k in range(13)]
    x2 = x @ x
    x3 = x2 @ x
    x4 = x2 @ x2

    def blk(j):
        return c[4 * j] * eye + c[4 * j + 1] * x + c[4 * j + 2] * x2 + c[4 * j + 3] * x3

    return ((c[12] * x4 + blk(2)) @ x4 + blk(1)) @ x4 + blk(0)
