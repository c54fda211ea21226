"""Riccati solvers (jaxplat.control.riccati) against SciPy, their implicit derivatives against
finite differences, batching, and bad inputs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxplat.control.riccati import RiccatiInputError, care, care_gain, dare, dare_gain

jax.config.update("jax_enable_x64", True)


def _system(seed, n, m, discrete):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    if discrete:
        A *= 1.3 / max(abs(np.linalg.eigvals(A)))  # open loop unstable: the solution must stabilise
    B = rng.standard_normal((n, m))
    G = rng.standard_normal((n, n))
    Q = G @ G.T / n + 0.1 * np.eye(n)
    H = rng.standard_normal((m, m))
    R = H @ H.T + 0.5 * np.eye(m)
    S = 0.1 * rng.standard_normal((n, m))
    return A, B, Q, R, S


def _dare_residual(A, B, Q, R, S, P):
    M = A.T @ P @ B + S
    res = A.T @ P @ A - P - M @ np.linalg.solve(R + B.T @ P @ B, M.T) + Q
    return np.linalg.norm(res) / np.linalg.norm(P)


def _care_residual(A, B, Q, R, S, X):
    M = X @ B + S
    res = A.T @ X + X @ A - M @ np.linalg.solve(R, M.T) + Q
    return np.linalg.norm(res) / np.linalg.norm(X)


# a few shapes (each compiles once), many seeds
SHAPES = st.sampled_from([(1, 1), (4, 2), (12, 3)])


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10_000), shape=SHAPES)
@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (11 s on the 2-core machine)
def test_dare_matches_scipy_random(seed, shape):
    n, m = shape
    A, B, Q, R, S = _system(seed, n, m, True)
    P = np.asarray(dare(A, B, Q, R, S))
    Ps = sl.solve_discrete_are(A, B, Q, R, s=S)
    assert _dare_residual(A, B, Q, R, S, P) <= 1e-10
    assert np.linalg.norm(P - Ps) / np.linalg.norm(Ps) <= 1e-8
    K = np.asarray(dare_gain(A, B, R, S, P))
    assert np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1.0  # the stabilising solution


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10_000), shape=SHAPES)
def test_care_matches_scipy_random(seed, shape):
    n, m = shape
    A, B, Q, R, S = _system(seed, n, m, False)
    X = np.asarray(care(A, B, Q, R, S))
    Xs = sl.solve_continuous_are(A, B, Q, R, s=S)
    assert _care_residual(A, B, Q, R, S, X) <= 1e-10
    assert np.linalg.norm(X - Xs) / np.linalg.norm(Xs) <= 1e-8
    K = np.asarray(care_gain(B, R, S, X))
    assert np.max(np.real(np.linalg.eigvals(A - B @ K))) < 0.0


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (7 s on the 2-core machine)
def test_lightly_damped_modal_plant():
    """Modes spread over three decades with 0.5 % damping, in the balanced form the synthesis uses."""
    w = 2 * np.pi * np.array([46.0, 200.0, 1500.0, 20e3, 150e3])
    z = 0.005
    n = 2 * w.size
    A = np.zeros((n, n))
    for i, wi in enumerate(w):
        A[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[0, wi], [-wi, -2 * z * wi]]  # balanced: rates scaled by w
    rng = np.random.default_rng(3)
    B = rng.standard_normal((n, 2))
    C = rng.standard_normal((3, n))
    Q, R, S = C.T @ C, 1e-2 * np.eye(2), np.zeros((n, 2))
    X = np.asarray(care(A, B, Q, R))
    assert _care_residual(A, B, Q, R, S, X) <= 1e-10
    Phi = sl.expm(A * 31.8e-6)
    P = np.asarray(dare(Phi, B * 31.8e-6, Q, R))
    assert _dare_residual(Phi, B * 31.8e-6, Q, R, S, P) <= 1e-10


def _fd_check(f, args, seed):
    rng = np.random.default_rng(seed)
    W = rng.standard_normal(args[0].shape[:1] * 2)

    def loss(*a):
        return jnp.sum(W * f(*a))

    g = jax.grad(loss, argnums=tuple(range(len(args))))(*args)
    for i, x in enumerate(args):
        D = rng.standard_normal(x.shape)
        if i in (2, 3):
            D = D + D.T
        h = 1e-6
        up = list(args)
        dn = list(args)
        up[i] = x + h * D
        dn[i] = x - h * D
        fd = (loss(*up) - loss(*dn)) / (2 * h)
        ad = np.sum(np.asarray(g[i]) * D)
        assert abs(fd - ad) <= 1e-6 * max(abs(fd), 1.0), (i, fd, ad)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (7 s on the 2-core machine)
def test_dare_gradient_finite_differences(seed):
    _fd_check(dare, _system(seed, 5, 2, True), seed)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (8 s on the 2-core machine)
def test_care_gradient_finite_differences(seed):
    _fd_check(care, _system(seed, 5, 2, False), seed)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_vmap_equals_loop():
    systems = [_system(s, 6, 2, True) for s in range(3)]
    stacked = [np.stack(x) for x in zip(*systems, strict=True)]
    Pb = np.asarray(jax.vmap(dare)(*stacked))
    Xb = np.asarray(jax.vmap(care)(*stacked))
    for i, sys_ in enumerate(systems):
        np.testing.assert_allclose(Pb[i], np.asarray(dare(*sys_)), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Xb[i], np.asarray(care(*sys_)), rtol=1e-12, atol=1e-12)


def test_not_stabilisable_gives_nan():
    A = np.diag([1.5, 0.5])  # the unstable mode is not reachable from B
    B = np.array([[0.0], [1.0]])
    P = np.asarray(dare(A, B, np.eye(2), np.eye(1)))
    assert np.all(np.isnan(P))
    X = np.asarray(care(np.diag([1.0, -1.0]), B, np.eye(2), np.eye(1)))
    assert np.all(np.isnan(X))


def test_shapes_are_checked():
    with pytest.raises(RiccatiInputError, match="Q"):
        dare(np.eye(3), np.ones((3, 1)), np.eye(2), np.eye(1))
    with pytest.raises(RiccatiInputError):
        care(np.eye(3), np.ones((3, 1)), np.eye(3), np.eye(1), np.ones((2, 1)))
