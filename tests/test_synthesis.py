"""Model-based synthesis (jaxplat.control.synthesis): LQG on a 2-mode plant against an independent
SciPy solution, the closed-loop covariance against a time simulation, balanced truncation, the
LQR bound and the margin bookkeeping."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl

from jaxplat.control.compensator import delay_compensator
from jaxplat.control.loop import loop_response, sample_fast
from jaxplat.control.synthesis import (
    H2Weights,
    balanced_truncation,
    gain_margin_of,
    lqg_compensator,
    lqr_bound,
    lqr_gain_response,
    margins,
)
from jaxplat.plant.evalplant import EvalPlant
from jaxplat.plant.statespace import Plant

jax.config.update("jax_enable_x64", True)

TAU, N = 4e-3, 4  # Delta = 1 ms


def _two_mode_plant():
    """Two lightly damped modes (20 and 70 Hz), 2 collocated rate pairs, 3 disturbance forces,
    ``z`` = 2 sensors, 3 'RWA' and 3 'base' rows (the EvalPlant layout, p = 2)."""
    w = 2 * np.pi * np.array([20.0, 70.0])
    z = np.array([0.01, 0.01])
    n = 4
    A = np.zeros((n, n))
    A[:2, 2:] = np.eye(2)
    A[2:, :2] = -np.diag(w**2)
    A[2:, 2:] = -np.diag(2 * z * w)
    B = np.zeros((n, 2))
    B[2:] = [[1.0, 0.3], [-0.4, 1.0]]
    C = np.zeros((2, n))
    C[:, 2:] = B[2:].T  # collocated rates
    E = np.zeros((n, 3))
    E[2:] = [[1.0, 0.5, 0.2], [0.3, -1.0, 0.4]]
    Cz = np.zeros((8, n))
    Cz[:2] = C
    Cz[2:5, :2] = [[1e-3, 0], [0, 1e-3], [5e-4, 5e-4]]
    Cz[5:8, :2] = np.array([[3.0, 1.0], [1.0, 3.0], [2.0, -2.0]]) * 1e2
    scale = np.array([1.0, 1.0, w[0], w[1]])
    plant = Plant(A=jnp.asarray(A), B=jnp.asarray(B), C=jnp.asarray(C), E=jnp.asarray(E))
    empty = jnp.zeros((0, 0))
    return EvalPlant(plant=plant, Cz=jnp.asarray(Cz), Dzu=jnp.zeros((8, 2)), Dzw=jnp.zeros((8, 3)),
                     scale=jnp.asarray(scale), aa_A=empty, aa_B=jnp.zeros((0, 1)), aa_C=jnp.zeros((1, 0)), n_modes=2)


@pytest.fixture(scope="module")
def small():
    ev = _two_mode_plant()
    fs = sample_fast(ev, TAU, N, 1e-2 * np.eye(3), f_band=100.0)
    op = loop_response(fs, delay_compensator(lqg_zero(fs), 0))
    return ev, fs, op


def lqg_zero(fs):
    from jaxplat.control.controllers import dvf_compensator

    return dvf_compensator(0.0, TAU, N, m=2)


def _scipy_lqg(fs, w, z_open, y_open):
    """The textbook construction, written independently: one-step delay as a state, current estimator."""
    s = np.asarray(fs.scale)
    Phi = np.asarray(fs.Phi) * s[None, :] / s[:, None]
    Gam = np.asarray(fs.Gamma) / s[:, None]
    Qd = np.asarray(fs.Qd) / np.outer(s, s)
    C = np.asarray(fs.C) * s[None, :]
    Cz = np.asarray(fs.Cz) * s[None, :]
    n, m = Gam.shape
    p = C.shape[0]
    Aa = np.block([[Phi, Gam], [np.zeros((m, n)), np.zeros((m, m))]])
    Ba = np.vstack([np.zeros((n, m)), np.eye(m)])
    Ca = np.hstack([C, np.zeros((p, m))])
    Cza = np.hstack([Cz, np.zeros((Cz.shape[0], m))])
    wz = np.r_[np.full(p, w.sensors), np.full(3, w.rwa), np.full(3, w.base)] / z_open**2
    Q = Cza.T @ (wz[:, None] * Cza)
    Q[n:, n:] += w.r * np.eye(m)  # the applied (delayed) voltage
    R = 1e-3 * w.r * np.eye(m)
    P = sl.solve_discrete_are(Aa, Ba, Q, R)
    F = np.linalg.solve(R + Ba.T @ P @ Ba, Ba.T @ P @ Aa)
    Wn = sl.block_diag(Qd, w.input_noise * np.eye(m))
    V = np.diag((w.noise * y_open) ** 2)
    S = sl.solve_discrete_are(Aa.T, Ca.T, Wn, V)
    L = S @ Ca.T @ np.linalg.inv(Ca @ S @ Ca.T + V)
    IL = np.eye(n + m) - L @ Ca
    AF = Aa - Ba @ F
    return AF @ IL, AF @ L, -F @ IL, -F @ L


def _lti_closed_loop(fs, Ac, Bc, Cc, Dc):
    """One-step closed loop [x; xc; d] with the delay register d (the applied u)."""
    Phi, Gam, C = (np.asarray(x) for x in (fs.Phi, fs.Gamma, fs.C))
    n, m = Gam.shape
    nc = Ac.shape[0]
    A = np.zeros((n + nc + m, n + nc + m))
    A[:n, :n] = Phi
    A[:n, n + nc:] = Gam
    A[n:n + nc, :n] = Bc @ C
    A[n:n + nc, n:n + nc] = Ac
    A[n + nc:, :n] = Dc @ C
    A[n + nc:, n:n + nc] = Cc
    return A


W_SMALL = H2Weights(base=1.0, rwa=1.0, sensors=0.0, r=1e-2, noise=0.3, input_noise=1.0)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (16 s on the 2-core machine)
def test_lqg_matches_independent_scipy(small):
    ev, fs, op = small
    z_open, y_open = np.asarray(op.z_rms), np.asarray(op.y_rms)
    c = lqg_compensator(fs, W_SMALL, z_open, y_open, N=N, delay=1)
    Ac, Bc, Cc, Dc = _scipy_lqg(fs, W_SMALL, z_open, y_open)
    for got, want in zip((c.Ac[0], c.Bc[0], c.Cc[0], c.Dc[0]), (Ac, Bc, Cc, Dc), strict=True):
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-7, atol=1e-9 * np.abs(want).max())
    # and the closed-loop statistics: the package's periodic covariance vs an LTI Lyapunov solve
    r = loop_response(fs, delay_compensator(c, 1))
    A = _lti_closed_loop(fs, Ac, Bc, Cc, Dc)
    nt = A.shape[0]
    n = fs.Phi.shape[0]
    Qt = np.zeros((nt, nt))
    Qt[:n, :n] = np.asarray(fs.Qd)
    X = sl.solve_discrete_lyapunov(A, Qt)
    Gz = np.zeros((8, nt))
    Gz[:, :n] = np.asarray(fs.Cz)
    # SciPy's Bartels-Stewart in physical coordinates (rho = 0.9987) agrees to ~2e-7
    np.testing.assert_allclose(np.asarray(r.z_rms), np.sqrt(np.diag(Gz @ X @ Gz.T)), rtol=1e-6)
    assert bool(r.stable)
    att = 20 * np.log10(z_open / np.asarray(r.z_rms))
    assert att[5:8].min() > 3.0  # it damps the modes


def test_closed_loop_covariance_against_time_simulation(small):
    ev, fs, op = small
    z_open, y_open = np.asarray(op.z_rms), np.asarray(op.y_rms)
    c = lqg_compensator(fs, W_SMALL, z_open, y_open, N=N, delay=1)
    A = _lti_closed_loop(fs, *(np.asarray(x[0]) for x in (c.Ac, c.Bc, c.Cc, c.Dc)))
    nt, n = A.shape[0], fs.Phi.shape[0]
    Lq = np.linalg.cholesky(np.asarray(fs.Qd) + 1e-300 * np.eye(n))
    rng = np.random.default_rng(0)
    steps, burn = 200_000, 5_000
    noise = rng.standard_normal((steps, n)) @ Lq.T
    x = np.zeros(nt)
    Gz = np.zeros((8, nt))
    Gz[:, :n] = np.asarray(fs.Cz)
    acc = np.zeros(8)
    for j in range(steps):
        x = A @ x
        x[:n] += noise[j]
        if j >= burn:
            z = Gz @ x
            acc += z * z
    sim = np.sqrt(acc / (steps - burn))
    r = loop_response(fs, delay_compensator(c, 1))
    # 195k correlated samples of modes with ~1 s correlation time: a few % statistical error
    np.testing.assert_allclose(sim[2:], np.asarray(r.z_rms)[2:], rtol=0.08)


def _tf(c, zs):
    a, b, cc, d = (np.asarray(x[0]) for x in (c.Ac, c.Bc, c.Cc, c.Dc))
    eye = np.eye(a.shape[0])
    return np.array([cc @ np.linalg.solve(z * eye - a, b) + d for z in zs])


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_rolloff_and_balanced_truncation(small):
    ev, fs, op = small
    z_open, y_open = np.asarray(op.z_rms), np.asarray(op.y_rms)
    w = H2Weights(base=1.0, rwa=1.0, r=1e-2, noise=0.3, input_noise=1.0, rolloff_hz=150.0)
    c = lqg_compensator(fs, w, z_open, y_open, N=N, delay=1)
    n_plant = fs.Phi.shape[0]  # 4 plant + 12 shaping-filter states
    assert c.Ac.shape[1] == n_plant + 2 + 4 + 4  # + delay register + roll-off (estimated, applied)
    assert np.all(np.asarray(c.Dc) == 0)  # strictly proper through the roll-off
    zs = np.exp(2j * np.pi * np.logspace(0, np.log10(0.45 / float(fs.delta)), 60) * float(fs.delta))
    h = _tf(c, zs)
    # the output is the roll-off filter's state: Cc = [0, I (x) [1, 0]]
    cc = np.asarray(c.Cc[0])
    assert np.all(cc[:, :-4] == 0) and np.allclose(cc[:, -4:], np.kron(np.eye(2), [[1.0, 0.0]]))
    full, _ = balanced_truncation(c, c.Ac.shape[1])
    np.testing.assert_allclose(_tf(full, zs), h, rtol=1e-6, atol=1e-9 * np.abs(h).max())
    nu = int(np.sum(np.abs(np.linalg.eigvals(np.asarray(c.Ac[0]))) > 1 + 1e-6))
    k = max(nu, 8)
    red, hsv = balanced_truncation(c, k)
    assert red.Ac.shape[1] == k
    bound = 2 * hsv[k - nu:].sum()
    err = np.abs(_tf(red, zs) - h).max(axis=(1, 2))
    assert err.max() <= bound * (1 + 1e-6) + 1e-12


def test_balanced_truncation_rejects():
    from jaxplat.control.controllers import dvf_compensator, pof_compensator

    with pytest.raises(ValueError, match="time-invariant"):
        balanced_truncation(pof_compensator(np.ones((4, 2, 2)) * np.arange(4)[:, None, None], TAU), 1)
    with pytest.raises(ValueError, match="order"):
        balanced_truncation(dvf_compensator(1.0, TAU, N, m=2), 3)


def test_margins_and_gain_margin(small):
    ev, fs, op = small
    z_open, y_open = np.asarray(op.z_rms), np.asarray(op.y_rms)
    c = lqg_compensator(fs, W_SMALL, z_open, y_open, N=N, delay=1)
    mg = margins(fs, c, 1, scales=(0.5, 1.0, 2.0))
    ref = loop_response(fs, delay_compensator(c, 1))
    assert mg["spectral_radius"][1] == pytest.approx(float(ref.spectral_radius), rel=1e-9)
    assert gain_margin_of((0.5, 0.667, 0.8, 1.0, 1.25, 1.5, 2.0), (0.9,) * 7) == 2.0
    assert gain_margin_of((0.5, 0.667, 0.8, 1.0, 1.25, 1.5, 2.0), (1.1, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9)) == 1.5
    assert gain_margin_of((0.5, 0.8, 1.0, 1.25, 2.0), (0.9, 0.9, 0.9, 1.01, 0.9)) == 1.0
    assert gain_margin_of((0.5, 1.0, 2.0), (0.9, 1.2, 0.9)) == 0.0


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_lqr_bound_small_plant(small):
    ev, fs, op = small
    W = 1e-2 * np.eye(3)
    b = lqr_bound(ev, W, 100.0, 1.0)
    assert b["converged"] and not b["voltage_saturated"]
    assert b["voltage_3sigma_v"] == pytest.approx(1.0, rel=0.01)
    b2 = lqr_bound(ev, W, 100.0, 3.0)
    assert b2["base_force_attenuation_db"] > b["base_force_attenuation_db"] > 0
    # two modes, three forces, two actuators: about 4.3 V already cancels what can be cancelled
    b3 = lqr_bound(ev, W, 100.0, 50.0)
    assert b3["voltage_saturated"] and b3["voltage_3sigma_v"] < 50.0
    # the gain of lqr_gain_response is SciPy's CARE gain on the shaped plant
    z, u, z0 = lqr_gain_response(ev, W, 100.0, b["r"])
    assert np.all(np.asarray(z) < np.asarray(z0) + 1e-12)


def test_montecarlo_from_refuses_bad_directories(tmp_path):
    import json

    from jaxplat.app import config as cfgmod
    from jaxplat.app.studies.common import load_run_controller

    with pytest.raises(cfgmod.ConfigError, match="config.json"):
        load_run_controller(tmp_path)
    # a run of another kind
    (tmp_path / "config.json").write_text(json.dumps({"experiment": {"kind": "paper"}}))
    (tmp_path / "controller.npz").write_bytes(b"")
    with pytest.raises(cfgmod.ConfigError, match="'paper' run"):
        load_run_controller(tmp_path)
    # a controllers run whose controller.npz is not an npz
    (tmp_path / "config.json").write_text(json.dumps({"experiment": {"kind": "controllers"}}))
    with pytest.raises(cfgmod.ConfigError, match="controller.npz: not a readable .npz file"):
        load_run_controller(tmp_path)
    # a robust run without its optimised design
    (tmp_path / "config.json").write_text(json.dumps({"experiment": {"kind": "robust"}}))
    with pytest.raises(cfgmod.ConfigError, match="design.json"):
        load_run_controller(tmp_path)
