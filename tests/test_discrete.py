"""Tests of jaxplat.control.sampling: ZOH, Van Loan, lifting, controllability index, sampling checks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.signal
from conftest import assert_trees_allclose

from jaxplat.control.sampling import (
    SampledSystem,
    lifted_matrices,
    sample,
    zoh,
    zoh_noise_covariance,
)
from jaxplat.control.sampling_rule import (
    check_sampling,
    choose_tau_N,
    controllability_index,
    pathological_sampling,
)
from jaxplat.plant.statespace import Plant

TAU = 5e-4  # s, about 10 samples per period of the toy plant's 198 Hz mode
N = 4


def _np(plant):
    return tuple(np.asarray(x) for x in (plant.A, plant.B, plant.C, plant.E))


def test_zoh_matches_cont2discrete(toy_plant):
    A, B, C, E = _np(toy_plant)
    for dt in (1e-5, TAU / N, TAU):
        phi, gam = zoh(A, B, dt)
        ref = scipy.signal.cont2discrete((A, B, C, np.zeros((C.shape[0], B.shape[1]))), dt)
        np.testing.assert_allclose(phi, ref[0], rtol=1e-12, atol=1e-12 * np.abs(ref[0]).max())
        np.testing.assert_allclose(gam, ref[1], rtol=1e-10, atol=1e-12 * np.abs(ref[1]).max())
        _, gw = zoh(A, E, dt)
        ref_w = scipy.signal.cont2discrete((A, E, C, np.zeros((C.shape[0], E.shape[1]))), dt)
        np.testing.assert_allclose(gw, ref_w[1], rtol=1e-10, atol=1e-12 * np.abs(ref_w[1]).max())


def test_zoh_grad_dt(toy_plant):
    """Reverse mode through expm: d/d dt <W, Gamma(dt)> = <W, e^{A dt} B> exactly."""
    A, B = toy_plant.A, toy_plant.B
    Wt = jnp.asarray(np.random.default_rng(1).normal(size=B.shape))
    g = jax.jit(jax.grad(lambda dt: jnp.sum(Wt * zoh(A, B, dt)[1])))(TAU)
    ref = np.sum(np.asarray(Wt) * (scipy.linalg.expm(np.asarray(A) * TAU) @ np.asarray(B)))
    np.testing.assert_allclose(g, ref, rtol=1e-8)


def test_van_loan_against_quadrature(toy_plant):
    A, _, _, E = _np(toy_plant)
    W = np.array([[2.0, 0.3], [0.3, 0.5]])
    dt = 2e-4

    def integrand(s):
        ea = scipy.linalg.expm(A * s)
        return ea @ E @ W @ E.T @ ea.T

    ref, _ = scipy.integrate.quad_vec(integrand, 0.0, dt, epsabs=0.0, epsrel=1e-12)
    qd = np.asarray(zoh_noise_covariance(A, E, W, dt))
    np.testing.assert_allclose(qd, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())
    np.testing.assert_allclose(qd, qd.T)
    assert np.linalg.eigvalsh(qd).min() > -1e-12 * np.abs(qd).max()


def test_van_loan_small_dt_limit(toy_plant):
    A, _, _, E = _np(toy_plant)
    W = np.eye(2)
    dt = 1e-8
    qd = np.asarray(zoh_noise_covariance(A, E, W, dt))
    np.testing.assert_allclose(qd, E @ W @ E.T * dt, rtol=1e-4, atol=1e-6 * dt)


def test_sampled_system_fields(toy_plant):
    sys = sample(toy_plant, TAU, N)
    A, B, _, E = _np(toy_plant)
    assert isinstance(sys, SampledSystem) and sys.N == N
    n, m = B.shape
    assert sys.Gamma_lift.shape == (n, N * m)
    assert sys.Gamma_w_lift.shape == (n, N * E.shape[1])
    np.testing.assert_allclose(sys.delta, TAU / N)
    np.testing.assert_allclose(sys.Phi_tau, scipy.linalg.expm(A * TAU), rtol=1e-10, atol=1e-10)
    # u held over all of tau: Gamma_tau is the ZOH input matrix over tau.
    phi_t, gam_t = zoh(A, B, TAU)
    np.testing.assert_allclose(sys.Gamma_tau, gam_t, rtol=1e-9, atol=1e-12 * np.abs(gam_t).max())
    # Lifted blocks: block l = Phi^{N-1-l} Gamma.
    phi, gam = np.asarray(sys.Phi), np.asarray(sys.Gamma)
    for l in range(N):
        blk = np.linalg.matrix_power(phi, N - 1 - l) @ gam
        np.testing.assert_allclose(sys.Gamma_lift[:, l * m:(l + 1) * m], blk, rtol=1e-10,
                                   atol=1e-14)
    np.testing.assert_allclose(sys.Gamma_lift.reshape(n, N, m).sum(axis=1), sys.Gamma_tau,
                               rtol=1e-10, atol=1e-14)


def test_lifted_input_matches_fast_simulation(toy_plant):
    """x((k+1) tau) = Phi_tau x + Gamma_lift U, against stepping the exact plant N times."""
    sys = sample(toy_plant, TAU, N)
    A, B, _, E = _np(toy_plant)
    rng = np.random.default_rng(0)
    n, m, q = A.shape[0], B.shape[1], E.shape[1]
    x0 = rng.normal(size=n) * 1e-6
    U = rng.normal(size=(N, m))
    Wd = rng.normal(size=(N, q))
    blk = np.zeros((n + m + q, n + m + q))
    blk[:n, :n], blk[:n, n:n + m], blk[:n, n + m:] = A, B, E
    ex = scipy.linalg.expm(blk * TAU / N)
    x = x0.copy()
    for l in range(N):
        x = ex[:n, :n] @ x + ex[:n, n:n + m] @ U[l] + ex[:n, n + m:] @ Wd[l]
    lifted = sys.Phi_tau @ x0 + sys.Gamma_lift @ U.reshape(-1) + sys.Gamma_w_lift @ Wd.reshape(-1)
    np.testing.assert_allclose(lifted, x, rtol=1e-9, atol=1e-12 * np.abs(x).max())


def test_sample_is_a_pytree_and_jits(toy_plant):
    sys = sample(toy_plant, TAU, N)
    leaves, treedef = jax.tree_util.tree_flatten(sys)
    assert len(leaves) == 9  # N is static metadata
    sys2 = jax.jit(sample, static_argnums=2)(toy_plant, TAU, N)
    assert_trees_allclose(sys, sys2, rtol=1e-12, atol=1e-300)
    # vmap over tau
    taus = jnp.array([TAU, 0.7 * TAU])
    batch = jax.vmap(lambda t: sample(toy_plant, t, N))(taus)
    assert batch.Phi.shape == (2, 6, 6) and batch.N == N
    np.testing.assert_allclose(batch.Phi_tau[1], sample(toy_plant, 0.7 * TAU, N).Phi_tau,
                               rtol=1e-12, atol=1e-12)


def test_lifted_matrices_N1():
    phi = jnp.array([[0.9, 0.1], [0.0, 0.8]])
    gam = jnp.array([[0.0], [1.0]])
    pn, gh, gl = lifted_matrices(phi, gam, 1)
    np.testing.assert_allclose(pn, phi)
    np.testing.assert_allclose(gh, gam)
    np.testing.assert_allclose(gl, gam)


# ----------------------------------------------------------------------------- index


def test_controllability_index_hand_cases():
    # Chain of integrators driven at the end: index n.
    shift = np.diag([1.0, 1.0], k=1)
    assert controllability_index(shift, np.array([[0.0], [0.0], [1.0]])) == 3
    # Full-rank input: index 1.
    assert controllability_index(np.diag([1.0, 2.0, 3.0]), np.eye(3)) == 1
    # Distinct eigenvalues, one input touching all modes: index n.
    assert controllability_index(np.diag([1.0, 2.0, 3.0]), np.ones((3, 1))) == 3
    # Two inputs on a 3-state diagonal system: index 2.
    gam = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    assert controllability_index(np.diag([1.0, 2.0, 3.0]), gam) == 2
    # Bad state scaling must not change the answer.
    T = np.diag([1e-9, 1.0, 1e3])
    assert controllability_index(np.linalg.inv(T) @ np.diag([1.0, 2.0, 3.0]) @ T,
                                 np.linalg.inv(T) @ gam) == 2


def test_controllability_index_uncontrollable():
    with pytest.raises(ValueError, match="not controllable"):
        controllability_index(np.eye(3), np.array([[1.0], [0.0], [0.0]]))
    # Repeated eigenvalue with a single input.
    with pytest.raises(ValueError, match="not controllable"):
        controllability_index(np.diag([0.5, 0.5]), np.array([[1.0], [1.0]]))


def test_toy_plant_index(toy_plant):
    sys = sample(toy_plant, TAU, N)
    assert controllability_index(sys.Phi, sys.Gamma) == 3  # n = 6, m = 2
    assert controllability_index(sys.Phi_tau, sys.Gamma) == 3


# ----------------------------------------------------------------------------- checks


def _first_mode_half_period(plant):
    lam = np.linalg.eigvals(np.asarray(plant.A))
    wd = np.min(np.abs(lam.imag[lam.imag > 0]))
    return np.pi / wd


def test_pathological_sampling_report(toy_plant):
    rep = pathological_sampling(toy_plant.A, TAU)
    assert not rep.pathological and rep.pairs == () and rep.margin > 1e-3
    tau_bad = _first_mode_half_period(toy_plant)
    rep = pathological_sampling(toy_plant.A, tau_bad)
    assert rep.pathological
    assert any(abs(k) == 1 for _, _, k in rep.pairs)
    rep2 = pathological_sampling(toy_plant.A, 2 * tau_bad)
    assert rep2.pathological and any(abs(k) == 2 for _, _, k in rep2.pairs)


def test_pathological_equal_real_parts_only():
    # Two modes with different real parts never collide exactly.
    A = np.diag([-1.0, -2.0])
    assert not pathological_sampling(A, 1.0).pathological
    # A repeated eigenvalue is not a sampling artefact.
    assert not pathological_sampling(np.diag([-1.0, -1.0]), 1.0).pathological


def test_check_sampling_ok(toy_plant):
    assert check_sampling(toy_plant, TAU, N) == 3
    assert check_sampling(toy_plant, TAU, 3) == 3


def test_check_sampling_raises_for_small_N(toy_plant):
    with pytest.raises(ValueError, match=r"N=2 .*controllability index nu=3"):
        check_sampling(toy_plant, TAU, 2)
    with pytest.raises(ValueError, match="N=0"):
        check_sampling(toy_plant, TAU, 0)


def test_check_sampling_raises_for_pathological_tau(toy_plant):
    tau_bad = _first_mode_half_period(toy_plant)
    with pytest.raises(ValueError, match=r"tau=.* pathological"):
        check_sampling(toy_plant, tau_bad, 8)
    with pytest.raises(ValueError, match="tau="):
        check_sampling(toy_plant, -1.0, 4)


def test_check_sampling_uncontrollable_plant(toy_plant):
    bad = Plant(A=toy_plant.A, B=jnp.zeros_like(toy_plant.B), C=toy_plant.C, E=toy_plant.E)
    with pytest.raises(ValueError, match="not controllable"):
        check_sampling(bad, TAU, 4)


def test_choose_tau_N(toy_plant):
    tau, n = choose_tau_N(toy_plant)
    lam = np.linalg.eigvals(np.asarray(toy_plant.A))
    wmax = np.max(np.abs(lam.imag))
    np.testing.assert_allclose(tau, 2 * np.pi / (10 * wmax))
    assert n == 4 and isinstance(n, int)
    assert check_sampling(toy_plant, tau, n) <= n
    tau2, n2 = choose_tau_N(toy_plant, samples_per_period=3.0, n_min=1)
    assert n2 == 3  # raised to the controllability index
    assert not pathological_sampling(toy_plant.A, tau2).pathological
    with pytest.raises(ValueError, match="samples_per_period"):
        choose_tau_N(toy_plant, samples_per_period=2.0)


def test_lifted_noise_covariance_is_the_noise_accumulated_over_one_period(toy_plant):
    from jaxplat.control.sampling import lifted_noise_covariance

    sys = sample(toy_plant, TAU, 4)
    W = np.diag([2.0, 0.5])
    phi, gw = np.asarray(sys.Phi), np.asarray(sys.Gamma_w)
    s = np.zeros_like(phi)
    for _ in range(4):  # S_{l+1} = Phi S_l Phi^T + Gw (W / Delta) Gw^T
        s = phi @ s @ phi.T + gw @ (W / float(sys.delta)) @ gw.T
    np.testing.assert_allclose(np.asarray(lifted_noise_covariance(sys, W)), s, rtol=1e-10, atol=1e-14 * np.max(s))
