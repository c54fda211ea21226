"""Tests of jaxplat.control.pof: closed loop, DLQR, lifted cost, gradients, design, baselines."""

import warnings

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import scipy.signal
from jax.test_util import check_grads

from jaxplat.control.pof import (
    best_dvf_gain,
    closed_loop,
    design_pof,
    dlqr,
    dvf_gains,
    held_input_weights,
    least_squares_gain,
    pof_cost,
    state_feedback_lqr,
    tau_state_feedback,
)
from jaxplat.control.sampling import sample
from jaxplat.kernels.linalg import dlyap, spectral_radius
from jaxplat.plant.statespace import Plant

TAU = 5e-4  # s
N = 4
# The paper's weights (Sec. 5.3), sized for the toy plant (6 states, 2 inputs).
Q = 1e12 * np.eye(6)
R = 0.5 * np.eye(2)


@pytest.fixture
def setup(toy_plant):
    sys = sample(toy_plant, TAU, N)
    F, _ = tau_state_feedback(sys, Q, R)
    K0 = least_squares_gain(sys, F, toy_plant.C)
    return toy_plant, sys, F, K0


def _exact_substep(plant, dt):
    A, B = np.asarray(plant.A), np.asarray(plant.B)
    n, m = B.shape
    blk = np.zeros((n + m, n + m))
    blk[:n, :n], blk[:n, n:] = A, B
    ex = scipy.linalg.expm(blk * dt)
    return ex[:n, :n], ex[:n, n:]


# ----------------------------------------------------------------------------- closed loop


def test_closed_loop_matches_fast_rate_simulation(setup):
    """Eq. 54 against stepping the exact plant N times per tau with u held per sub-interval."""
    plant, sys, _, K0 = setup
    K = np.asarray(K0) * (1.0 + 0.3 * np.random.default_rng(0).normal(size=K0.shape))
    phi, gam = _exact_substep(plant, TAU / N)
    C = np.asarray(plant.C)
    x0 = np.random.default_rng(1).normal(size=6) * np.r_[1e-8 * np.ones(3), 1e-5 * np.ones(3)]
    x = x0.copy()
    for _ in range(3):
        y = C @ x  # sampled at k tau, held for the whole period
        for l in range(N):
            x = phi @ x + gam @ (K[l] @ y)
    a_cl = np.asarray(closed_loop(sys, jnp.asarray(K), plant.C))
    ref = np.linalg.matrix_power(a_cl, 3) @ x0
    np.testing.assert_allclose(ref, x, rtol=1e-8, atol=1e-10 * np.abs(x).max())
    # The explicit sum of Eq. 54.
    phi_j = np.asarray(sys.Phi)
    expl = np.linalg.matrix_power(phi_j, N) + sum(
        np.linalg.matrix_power(phi_j, N - 1 - l) @ np.asarray(sys.Gamma) @ K[l] @ C for l in range(N)
    )
    np.testing.assert_allclose(a_cl, expl, rtol=1e-10, atol=1e-10 * np.abs(expl).max())


# ----------------------------------------------------------------------------- dlyap / dlqr


def _stable_matrix(seed, n=5, rho=0.9):
    a = np.random.default_rng(seed).normal(size=(n, n))
    return a * rho / np.max(np.abs(np.linalg.eigvals(a)))


def test_dlyap_against_scipy_and_fd():
    a = _stable_matrix(0)
    q = np.random.default_rng(1).normal(size=(5, 5))
    q = q @ q.T
    np.testing.assert_allclose(dlyap(a, q), scipy.linalg.solve_discrete_lyapunov(a, q), rtol=1e-10,
                               atol=1e-12)
    check_grads(dlyap, (jnp.asarray(a), jnp.asarray(q)), order=1, modes=("rev",), eps=1e-6,
                atol=1e-7, rtol=1e-7)


def test_dlqr_against_control(setup):
    _, sys, _, _ = setup
    phi, gtau = np.asarray(sys.Phi_tau), np.asarray(sys.Gamma_tau)
    F, P = dlqr(phi, gtau, Q, R)
    Kc, Sc, _ = control.dlqr(phi, gtau, Q, R)
    np.testing.assert_allclose(F, Kc, rtol=1e-8, atol=1e-9 * np.abs(Kc).max())
    np.testing.assert_allclose(P, Sc, rtol=1e-8, atol=1e-9 * np.abs(Sc).max())
    assert spectral_radius(phi - gtau @ F) < 1.0
    # With a cross term (the exactly lifted weights of the tau system).
    qt, rt, st = (np.asarray(x) for x in held_input_weights(sys, Q, R))
    F, P = dlqr(phi, gtau, qt, rt, st)
    Kc, Sc, _ = control.dlqr(phi, gtau, qt, rt, st)
    np.testing.assert_allclose(F, Kc, rtol=1e-8, atol=1e-9 * np.abs(Kc).max())
    np.testing.assert_allclose(P, Sc, rtol=1e-8, atol=1e-9 * np.abs(Sc).max())


def test_dlqr_small_random_system():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(4, 4))
    b = rng.normal(size=(4, 2))
    q, r = np.diag([1.0, 2.0, 3.0, 4.0]), np.array([[1.0, 0.2], [0.2, 0.5]])
    F, P = jax.jit(dlqr)(a, b, q, r)
    Kc, Sc, _ = control.dlqr(a, b, q, r)
    np.testing.assert_allclose(F, Kc, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(P, Sc, rtol=1e-9, atol=1e-10)


def test_held_input_weights_brute_force(setup):
    _, sys, _, _ = setup
    qt, rt, st = (np.asarray(x) for x in held_input_weights(sys, Q, R))
    rng = np.random.default_rng(4)
    x0 = rng.normal(size=6) * 1e-6
    u = rng.normal(size=2)
    phi, gam = np.asarray(sys.Phi), np.asarray(sys.Gamma)
    x, ref = x0.copy(), 0.0
    for _ in range(N):
        ref += x @ Q @ x + u @ R @ u
        x = phi @ x + gam @ u
    val = x0 @ qt @ x0 + 2 * x0 @ st @ u + u @ rt @ u
    np.testing.assert_allclose(val, ref, rtol=1e-11)


# ----------------------------------------------------------------------------- cost


def _simulated_cost(sys, K, C, x0s, F=None, P_dev=None, periods=1500):
    """sum over fast steps of x^T Q x + u^T R u (+ deviation) from each column of x0s."""
    phi, gam = np.asarray(sys.Phi), np.asarray(sys.Gamma)
    K, C = np.asarray(K), np.asarray(C)
    x = np.array(x0s, dtype=float)
    total = 0.0
    ref_cl = None if F is None else np.asarray(sys.Phi_tau) - np.asarray(sys.Gamma_tau) @ F
    for _ in range(periods):
        y = C @ x
        start = x.copy()
        for l in range(N):
            u = K[l] @ y
            total += np.sum(x * (Q @ x)) + np.sum(u * (R @ u))
            x = phi @ x + gam @ u
        if P_dev is not None:
            dev = x - ref_cl @ start
            total += np.sum(dev * (P_dev @ dev))
    assert np.max(np.abs(x)) < 1e-12 * np.max(np.abs(x0s))  # the tail is negligible
    return total


def test_pof_cost_equals_simulation_identity(setup):
    """X0 = I: the cost is the sum of the costs from the n unit initial states."""
    plant, sys, _, K0 = setup
    J = float(pof_cost(K0, sys, plant.C, Q, R))
    ref = _simulated_cost(sys, K0, plant.C, np.eye(6))
    np.testing.assert_allclose(J, ref, rtol=1e-9)


def test_pof_cost_equals_simulation_with_deviation_and_X0(setup):
    plant, sys, F, K0 = setup
    F = np.asarray(F)
    rng = np.random.default_rng(5)
    L = rng.normal(size=(6, 6)) * np.r_[1e-8 * np.ones(3), 1e-5 * np.ones(3)][:, None]
    X0 = L @ L.T
    P_dev = 3.0 * Q
    J = float(pof_cost(K0, sys, plant.C, Q, R, F=F, P_dev=P_dev, X0=X0))
    ref = _simulated_cost(sys, K0, plant.C, L, F=F, P_dev=P_dev)
    np.testing.assert_allclose(J, ref, rtol=1e-9)
    # The deviation term only adds.
    assert J > float(pof_cost(K0, sys, plant.C, Q, R, X0=X0))


def test_pof_cost_gradient_central_differences(setup):
    plant, sys, F, K0 = setup
    P_dev = Q

    def f(K):
        return pof_cost(K, sys, plant.C, Q, R, F=F, P_dev=P_dev)

    g = np.asarray(jax.jit(jax.grad(f))(K0))
    fj = jax.jit(f)
    K0n = np.asarray(K0)
    fd = np.zeros_like(K0n)
    for idx in np.ndindex(K0n.shape):
        h = 1e-5 * max(abs(K0n[idx]), 1.0)
        kp, km = K0n.copy(), K0n.copy()
        kp[idx] += h
        km[idx] -= h
        fd[idx] = (float(fj(jnp.asarray(kp))) - float(fj(jnp.asarray(km)))) / (2 * h)
    scale = np.abs(fd).max()
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-6 * scale)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_pof_cost_gradient_wrt_plant(toy_plant):
    """Differentiable through sample (expm) and dlyap: d J / d (actuator scale)."""
    K = dvf_gains(N, 2, 2, 300.0)

    def f(s):
        p = Plant(A=toy_plant.A, B=s * toy_plant.B, C=toy_plant.C, E=toy_plant.E)
        return pof_cost(K, sample(p, TAU, N), p.C, Q, R)

    g = jax.jit(jax.grad(f))(1.0)
    h = 1e-6
    fj = jax.jit(f)
    fd = (fj(1.0 + h) - fj(1.0 - h)) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-6)


@pytest.mark.timeout(120)
def test_pof_cost_vmap_over_gains(setup):
    plant, sys, _, K0 = setup
    scales = jnp.linspace(0.5, 1.5, 5)
    Ks = scales[:, None, None, None] * K0[None]
    batch = jax.vmap(lambda K: pof_cost(K, sys, plant.C, Q, R))(Ks)
    loop = np.array([float(pof_cost(K, sys, plant.C, Q, R)) for K in Ks])
    np.testing.assert_allclose(batch, loop, rtol=1e-12)


# ----------------------------------------------------------------------------- design


@pytest.mark.slow
def test_design_pof_toy_plant(setup):
    plant, sys, F, K0 = setup
    res = design_pof(sys, plant.C, Q, R)
    assert bool(res.stable)
    assert float(res.spectral_radius) < 1.0
    assert res.K.shape == (N, 2, 2)
    np.testing.assert_allclose(res.K0, K0, rtol=1e-10)
    np.testing.assert_allclose(res.F, F, rtol=1e-10)
    j0 = float(pof_cost(K0, sys, plant.C, Q, R))
    np.testing.assert_allclose(res.cost_start, j0, rtol=1e-10)
    assert float(res.cost) < j0
    np.testing.assert_allclose(res.cost, pof_cost(res.K, sys, plant.C, Q, R), rtol=1e-12)
    # Full-state LQR at the fast rate bounds every POF cost from below.
    _, P_lqr = state_feedback_lqr(plant, TAU / N, Q, R)
    assert float(np.trace(P_lqr)) < float(res.cost)
    # Stationary point: the relative gradient is tiny.
    g = jax.grad(pof_cost)(res.K, sys, plant.C, Q, R)
    assert float(jnp.linalg.norm(g) * jnp.linalg.norm(res.K) / res.cost) < 1e-6
    assert np.all(np.isfinite(res.history))
    # Optimised POF beats the best direct velocity feedback with the same cost.
    dvf = best_dvf_gain(sys, plant.C, Q, R)
    assert float(res.cost) < float(dvf.cost)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_design_pof_invariant_to_weight_scale(setup):
    """Q = 1e12 I / R = 0.5 I and the same weights divided by 1e12 give the same gains."""
    plant, sys, _, _ = setup
    a = design_pof(sys, plant.C, Q, R)
    b = design_pof(sys, plant.C, Q * 1e-12, R * 1e-12)
    np.testing.assert_allclose(b.K, a.K, rtol=1e-5, atol=1e-5 * np.abs(a.K).max())
    np.testing.assert_allclose(b.cost * 1e12, a.cost, rtol=1e-8)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (10 s on the 2-core machine)
def test_design_pof_stabilises_an_unstable_start(setup):
    """A reference gain of the wrong sign makes K0 destabilising; phase 0 recovers."""
    plant, sys, F, _ = setup
    res = design_pof(sys, plant.C, Q, R, F=-F)
    assert float(res.rho_start) > 1.0
    assert not np.isfinite(float(res.cost_start))
    assert bool(res.stable) and float(res.spectral_radius) < 1.0
    assert np.isfinite(float(res.cost))


def test_design_pof_reports_failure(setup):
    """An unstable plant that the sensors cannot see: stable=False, cost=inf, a warning."""
    plant, _, _, _ = setup
    bad = Plant(A=plant.A + 1.0 * jnp.eye(6), B=plant.B, C=0.0 * plant.C, E=plant.E)
    sys = sample(bad, TAU, N)
    with pytest.warns(RuntimeWarning, match="no stabilising POF gain"):
        res = design_pof(sys, bad.C, Q, R)
    assert not bool(res.stable)
    assert float(res.spectral_radius) >= 1.0
    assert np.isinf(float(res.cost))


def test_design_pof_from_plant_checks_sampling(toy_plant):
    with pytest.raises(ValueError, match="N=2"):
        design_pof(toy_plant, Q=Q, R=R, tau=TAU, N=2)
    with pytest.raises(ValueError, match="Q"):
        design_pof(toy_plant, tau=TAU, N=N)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = design_pof(toy_plant, Q=Q, R=R)  # tau, N from choose_tau_N
    assert bool(res.stable) and res.K.shape == (4, 2, 2)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_design_pof_vmap_over_sampling(toy_plant):
    """The whole design is one traced program: vmap it over two output-sampling periods."""
    taus = jnp.array([TAU, 0.8 * TAU])
    systems = jax.vmap(lambda t: sample(toy_plant, t, N))(taus)
    batch = jax.vmap(lambda s: design_pof(s, toy_plant.C, Q, R, check=False))(systems)
    assert np.all(np.asarray(batch.stable))
    for i, t in enumerate(np.asarray(taus)):
        one = design_pof(sample(toy_plant, float(t), N), toy_plant.C, Q, R)
        np.testing.assert_allclose(batch.cost[i], one.cost, rtol=1e-6)


# ----------------------------------------------------------------------------- baselines


def test_state_feedback_lqr_matches_control(toy_plant):
    dt = TAU / N
    F, P = state_feedback_lqr(toy_plant, dt, Q, R)
    A, B, C = (np.asarray(x) for x in (toy_plant.A, toy_plant.B, toy_plant.C))
    phi, gam, *_ = scipy.signal.cont2discrete((A, B, C, np.zeros((2, 2))), dt)
    Kc, Sc, _ = control.dlqr(phi, gam, Q, R)
    np.testing.assert_allclose(F, Kc, rtol=1e-7, atol=1e-8 * np.abs(Kc).max())
    np.testing.assert_allclose(P, Sc, rtol=1e-7, atol=1e-8 * np.abs(Sc).max())


def test_dvf_gains():
    K = dvf_gains(3, 2, 2, 5.0)
    assert K.shape == (3, 2, 2)
    np.testing.assert_allclose(K[1], -5.0 * np.eye(2))
    np.testing.assert_allclose(dvf_gains(2, 2, 2, jnp.array([1.0, 2.0]))[0], -np.diag([1.0, 2.0]))
    with pytest.raises(ValueError, match="collocated"):
        dvf_gains(2, 2, 3, 1.0)


@pytest.mark.timeout(120)
def test_best_dvf_gain(setup):
    plant, sys, _, _ = setup
    res = best_dvf_gain(sys, plant.C, Q, R)
    assert bool(res.stable) and float(res.spectral_radius) < 1.0 and float(res.g) > 0.0
    finite = np.asarray(res.grid_cost)[np.isfinite(np.asarray(res.grid_cost))]
    np.testing.assert_allclose(res.cost, finite.min())
    open_loop = pof_cost(jnp.zeros((N, 2, 2)), sys, plant.C, Q, R)
    assert float(res.cost) < float(open_loop)
    np.testing.assert_allclose(res.cost, pof_cost(res.K, sys, plant.C, Q, R), rtol=1e-12)
    # Positive feedback (g < 0) does not help; large g goes unstable (cost inf on the grid).
    assert not np.all(np.isfinite(np.asarray(res.grid_cost)))
