"""Tests of jaxplat.kernels.linalg's Lyapunov solvers: dlyap (squared Smith) and clyap (Cayley).

Oracles: SciPy's ``solve_discrete_lyapunov`` / ``solve_continuous_lyapunov`` (Schur
based), the Kronecker formula ``(I - A (x) A) vec X = vec Q`` differentiated by JAX's
own ``solve`` rule (an independent derivative), and central finite differences.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads

from jaxplat.kernels.linalg import LyapunovInputError, clyap, dlyap


def _stable(rng, n, rho):
    """Random dense (non-normal) matrix scaled to spectral radius ``rho``."""
    a = rng.standard_normal((n, n))
    return a * (rho / np.max(np.abs(np.linalg.eigvals(a))))


def _rel_residual(a, x, q):
    return np.linalg.norm(a @ x @ a.T - x + q) / np.linalg.norm(x)


def _kron_dlyap(a, q):
    """Reference: the dense Kronecker solve (differentiable by JAX's solve rule)."""
    n = a.shape[0]
    big = jnp.eye(n * n, dtype=a.dtype) - jnp.kron(a, a)
    return jnp.linalg.solve(big, q.reshape(-1)).reshape(n, n)


_fwd = jax.jit(dlyap)


# ----------------------------------------------------------------------------- forward


@pytest.mark.parametrize("n", [6, 12, 24, 40])
@pytest.mark.parametrize("rho", [0.5, 0.99, 0.999, 0.9999])
def test_dlyap_residual_and_scipy(n, rho):
    rng = np.random.default_rng(100 * n + int(1e4 * rho))
    a = _stable(rng, n, rho)
    b = rng.standard_normal((n, 3))
    q = b @ b.T
    x = np.asarray(_fwd(jnp.asarray(a), jnp.asarray(q)))
    xs = scipy.linalg.solve_discrete_lyapunov(a, q)
    res, res_scipy = _rel_residual(a, x, q), _rel_residual(a, xs, q)
    assert res <= 1e-10, (res, res_scipy)
    # Both solvers are backward stable; their difference is bounded by the
    # equation's condition number times the residuals.  Estimate it by the
    # amplification of the residual of the SciPy solution (exact for small n):
    # ||X - Xs|| <= ||(I - A (x) A)^-1|| (||r|| + ||r_s||).
    if n <= 12:
        kinv = np.linalg.norm(np.linalg.inv(np.eye(n * n) - np.kron(a, a)), 2)
        bound = kinv * (res + res_scipy) * np.linalg.norm(x) * 1.01
        assert np.linalg.norm(x - xs) <= bound + 1e-300
    else:
        np.testing.assert_allclose(x, xs, rtol=0, atol=1e-8 * np.abs(xs).max() / (1 - rho))


def test_dlyap_non_normal_transient():
    """||A^j|| grows to ~500 before it decays: the stopping test is on the powers."""
    a = np.array([[0.5, 1e3], [0.0, 0.5]])
    q = np.eye(2)
    x = np.asarray(_fwd(jnp.asarray(a), jnp.asarray(q)))
    xs = scipy.linalg.solve_discrete_lyapunov(a, q)
    np.testing.assert_allclose(x, xs, rtol=1e-12)


def test_dlyap_nonsymmetric_q_and_zero_a():
    rng = np.random.default_rng(3)
    a = _stable(rng, 7, 0.8)
    q = rng.standard_normal((7, 7))
    x = np.asarray(_fwd(jnp.asarray(a), jnp.asarray(q)))
    np.testing.assert_allclose(x, scipy.linalg.solve_discrete_lyapunov(a, q), rtol=1e-11, atol=1e-12)
    z = np.asarray(_fwd(jnp.zeros((7, 7)), jnp.asarray(q)))
    np.testing.assert_array_equal(z, q)


def test_dlyap_float32():
    rng = np.random.default_rng(4)
    a = _stable(rng, 10, 0.99).astype(np.float32)
    q = np.eye(10, dtype=np.float32)
    x = _fwd(jnp.asarray(a), jnp.asarray(q))
    assert x.dtype == jnp.float32
    xs = scipy.linalg.solve_discrete_lyapunov(a.astype(np.float64), q.astype(np.float64))
    assert _rel_residual(a.astype(np.float64), np.asarray(x, np.float64), q) <= 1e-5
    np.testing.assert_allclose(x, xs, rtol=0, atol=1e-3 * np.abs(xs).max())


# ----------------------------------------------------------------------------- rho >= 1


@pytest.mark.parametrize("rho", [1.0001, 1.5, 10.0])
def test_dlyap_unstable_is_all_nan(rho):
    rng = np.random.default_rng(5)
    a = jnp.asarray(_stable(rng, 6, rho))
    x = _fwd(a, jnp.eye(6))
    assert bool(jnp.all(jnp.isnan(x)))
    g = jax.grad(lambda a_: jnp.trace(dlyap(a_, jnp.eye(6))))(a)
    assert not bool(jnp.any(jnp.isfinite(g)))


def test_dlyap_marginal_rotation_is_nan():
    """rho = 1 exactly (an orthogonal matrix): the powers never decay."""
    t = 0.3
    a = jnp.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    assert bool(jnp.all(jnp.isnan(_fwd(a, jnp.eye(2)))))


def test_dlyap_very_close_to_one_converges():
    """rho = 1 - 1e-12 needs ~45 doublings, inside the float64 limit of 53."""
    r = 1.0 - 1e-12
    a = jnp.diag(jnp.array([r, 0.3]))
    x = _fwd(a, jnp.eye(2))
    np.testing.assert_allclose(np.diag(np.asarray(x)), [1.0 / (1.0 - r * r), 1.0 / (1 - 0.09)], rtol=1e-4)


def test_dlyap_shape_errors():
    with pytest.raises(LyapunovInputError, match="a must be a square"):
        dlyap(jnp.ones((2, 3)), jnp.ones((2, 2)))
    with pytest.raises(ValueError, match=r"q must be .*\(3, 3\).*\(2, 2\)"):
        dlyap(jnp.eye(3), jnp.eye(2))


# ----------------------------------------------------------------------------- gradients


def test_dlyap_vjp_finite_differences():
    rng = np.random.default_rng(6)
    a = jnp.asarray(_stable(rng, 5, 0.9))
    q = jnp.asarray(rng.standard_normal((5, 5)))
    check_grads(dlyap, (a, q), order=1, modes=("rev",), eps=1e-6, atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize("rho", [0.6, 0.999])
def test_dlyap_vjp_matches_kronecker_formula(rho):
    rng = np.random.default_rng(7)
    n = 6
    a = jnp.asarray(_stable(rng, n, rho))
    b = rng.standard_normal((n, 2))
    q = jnp.asarray(b @ b.T)
    w = jnp.asarray(rng.standard_normal((n, n)))

    def loss(solver):
        return lambda a_, q_: jnp.sum(w * solver(a_, q_)) + jnp.sum(solver(a_, q_) ** 2) * 1e-3

    ga, gq = jax.grad(loss(dlyap), argnums=(0, 1))(a, q)
    ka, kq = jax.grad(loss(_kron_dlyap), argnums=(0, 1))(a, q)
    np.testing.assert_allclose(ga, ka, rtol=1e-8, atol=1e-8 * float(jnp.abs(ka).max()))
    np.testing.assert_allclose(gq, kq, rtol=1e-8, atol=1e-8 * float(jnp.abs(kq).max()))


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (8 s on the 2-core machine)
def test_dlyap_jit_vmap_grad():
    rng = np.random.default_rng(8)
    n, batch = 9, 5
    rhos = np.linspace(0.3, 0.9999, batch)  # different doubling counts in one batch
    A = jnp.asarray(np.stack([_stable(rng, n, r) for r in rhos]))
    Q = jnp.asarray(np.stack([np.eye(n)] * batch))

    def loss(a, q):
        return jnp.log(jnp.trace(dlyap(a, q)))

    vg = jax.jit(jax.vmap(jax.value_and_grad(loss, argnums=(0, 1))))
    vals, (gA, gQ) = vg(A, Q)
    for i in range(batch):
        v1, (ga1, gq1) = jax.value_and_grad(loss, argnums=(0, 1))(A[i], Q[i])
        np.testing.assert_allclose(vals[i], v1, rtol=1e-13)
        np.testing.assert_allclose(gA[i], ga1, rtol=1e-10, atol=1e-12 * float(jnp.abs(ga1).max()))
        np.testing.assert_allclose(gQ[i], gq1, rtol=1e-10, atol=1e-12 * float(jnp.abs(gq1).max()))
    # a stable member next to an unstable one keeps its value
    A2 = A.at[0].set(A[0] * 2.0 / 0.3)
    X2 = jax.jit(jax.vmap(dlyap))(A2, Q)
    assert bool(jnp.all(jnp.isnan(X2[0])))
    np.testing.assert_allclose(X2[1:], jax.vmap(dlyap)(A[1:], Q[1:]), rtol=1e-13)


# ----------------------------------------------------------------------------- properties


@settings(max_examples=30, deadline=None)
@given(n=st.integers(1, 14), rho=st.floats(0.0, 0.999), seed=st.integers(0, 2**31 - 1),
       scale=st.floats(1e-3, 1e3))
def test_dlyap_properties(n, rho, seed, scale):
    rng = np.random.default_rng(seed)
    a = _stable(rng, n, rho) if rho > 0 else np.zeros((n, n))
    b = rng.standard_normal((n, n)) * scale
    q = b @ b.T
    q2 = rng.standard_normal((n, n))
    x = np.asarray(_fwd(jnp.asarray(a), jnp.asarray(q)))
    x2 = np.asarray(_fwd(jnp.asarray(a), jnp.asarray(q2)))
    x12 = np.asarray(_fwd(jnp.asarray(a), jnp.asarray(q + 2.0 * q2)))
    assert _rel_residual(a, x, q) <= 1e-10
    # symmetric PSD q -> symmetric PSD X (the Smith sum of PSD terms)
    np.testing.assert_allclose(x, x.T, rtol=0, atol=1e-12 * np.abs(x).max())
    assert np.linalg.eigvalsh(0.5 * (x + x.T)).min() >= -1e-11 * np.abs(x).max()
    # X >= q (every further term is PSD)
    assert np.linalg.eigvalsh(x - q).min() >= -1e-11 * np.abs(x).max()
    # linear in q
    np.testing.assert_allclose(x12, x + 2.0 * x2, rtol=0, atol=1e-10 * np.abs(x12).max())


# ----------------------------------------------------------------------------- clyap


def _modal_plant(omegas, zeta):
    """Block-diagonal lightly damped modes in scaled coordinates ``[omega q, qdot]``."""
    blocks = [np.array([[0.0, w], [-w, -2 * zeta * w]]) for w in omegas]
    return scipy.linalg.block_diag(*blocks)


@pytest.mark.parametrize("case", ["dense", "modal_spread"])
def test_clyap_vs_scipy_and_kronecker(case):
    rng = np.random.default_rng(9)
    if case == "dense":
        n = 8
        a = rng.standard_normal((n, n))
        a = a - (np.max(np.linalg.eigvals(a).real) + 0.5) * np.eye(n)
    else:
        # 10 Hz .. 10 kHz, zeta = 0.01, mildly coupled: a structural spectrum over three
        # decades (rho of the Cayley map ~0.9994, the hard case for one shift).
        n = 10
        t = np.eye(n) + 0.1 * rng.standard_normal((n, n))
        a = t @ _modal_plant(2 * np.pi * np.logspace(1, 4, n // 2), 0.01) @ np.linalg.inv(t)
    b = rng.standard_normal((n, 2))
    q = b @ b.T
    x = np.asarray(jax.jit(clyap)(jnp.asarray(a), jnp.asarray(q)))
    xk = np.linalg.solve(np.kron(a, np.eye(n)) + np.kron(np.eye(n), a), -q.reshape(-1)).reshape(n, n)
    r = np.linalg.norm(a @ x + x @ a.T + q) / (2 * np.linalg.norm(a) * np.linalg.norm(x))
    assert r <= 1e-12
    np.testing.assert_allclose(x, xk, rtol=0, atol=1e-9 * np.abs(xk).max())
    xs = scipy.linalg.solve_continuous_lyapunov(a, -q)  # Bartels-Stewart
    np.testing.assert_allclose(x, xs, rtol=0, atol=1e-9 * np.abs(xs).max())


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (7 s on the 2-core machine)
def test_clyap_grad_and_unstable():
    rng = np.random.default_rng(10)
    a = rng.standard_normal((4, 4))
    a = jnp.asarray(a - (np.max(np.linalg.eigvals(a).real) + 1.0) * np.eye(4))
    q = jnp.asarray(np.eye(4))
    check_grads(clyap, (a, q), order=1, modes=("rev",), eps=1e-6, atol=1e-6, rtol=1e-6)
    assert bool(jnp.all(jnp.isnan(clyap(-a, q))))
