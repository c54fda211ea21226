"""The realistic sampled loop (jaxplat.control.loop): sampling, compensator form, closed loop, statistics."""

import dataclasses

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl

from jaxplat.control.compensator import Compensator, delay_compensator, scale_compensator
from jaxplat.control.controllers import dvf_compensator, pof_compensator, ppf_compensator
from jaxplat.control.loop import closed_loop_periodic, loop_frf, loop_response, sample_fast
from jaxplat.control.response import steady_state_covariance
from jaxplat.errors import SamplingError
from jaxplat.plant.evalplant import EvalPlant
from jaxplat.plant.statespace import Plant, modal_plant

TAU, N = 5e-4, 4


def _ev(plant, omega, cz=None):
    """EvalPlant around a modal plant (no AA filter, no static correction)."""
    n, m = plant.B.shape
    q = plant.E.shape[1]
    cz = plant.C if cz is None else cz
    r = cz.shape[0]
    return EvalPlant(plant=plant, Cz=jnp.asarray(cz), Dzu=jnp.zeros((r, m)), Dzw=jnp.zeros((r, q)),
                     scale=jnp.concatenate([jnp.ones(n // 2), jnp.asarray(omega)]),
                     aa_A=jnp.zeros((0, 0)), aa_B=jnp.zeros((0, 1)), aa_C=jnp.zeros((1, 0)), n_modes=n // 2)


@pytest.fixture
def toy():
    omega = 2 * np.pi * np.array([46.0, 76.0, 198.0])
    zeta = np.array([0.005, 0.005, 0.01])
    b = 1e-4 * np.array([[2.0, -3.0], [7.7, 7.7], [1.0, -17.0]])
    c = 1e2 * b.T / 1e-4 * 0.5  # collocated: C proportional to B^T
    e = 0.3 * np.array([[1.0, 0.2], [0.1, 1.0], [0.5, -0.4]])
    return modal_plant(jnp.asarray(omega), jnp.asarray(zeta), jnp.asarray(b), jnp.asarray(c), jnp.asarray(e)), omega


def test_sample_fast_matches_scipy_expm_and_van_loan(toy):
    plant, omega = toy
    W = 0.02 * np.eye(2)
    fs = sample_fast(_ev(plant, omega), TAU, N, W, shaped=False)
    A, B, E = (np.asarray(x) for x in (plant.A, plant.B, plant.E))
    dt = TAU / N
    n, m = B.shape
    blk = np.zeros((n + m, n + m))
    blk[:n, :n], blk[:n, n:] = A, B
    ex = sl.expm(blk * dt)
    np.testing.assert_allclose(fs.Phi, ex[:n, :n], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(fs.Gamma, ex[:n, n:], rtol=1e-10, atol=1e-14 * np.max(np.abs(ex[:n, n:])))
    vl = np.zeros((2 * n, 2 * n))
    vl[:n, :n], vl[:n, n:], vl[n:, n:] = -A, E @ W @ E.T, A.T
    ev = sl.expm(vl * dt)
    qd = ev[n:, n:].T @ ev[:n, n:]
    np.testing.assert_allclose(fs.Qd, qd, rtol=1e-9, atol=1e-12 * np.max(np.abs(qd)))


def test_sample_fast_stiff_modes_match_per_mode_exponentials():
    # 688 kHz-like modes with Rayleigh-like heavy damping: ||A Delta|| ~ 1e9, where a plain
    # expm of the physical block loses the small entries; the oracle is the exact 2x2
    # exponential of each mode, taken in the mode's own balanced coordinates.
    omega = np.array([2 * np.pi * 46.0, 2 * np.pi * 8e3, 2 * np.pi * 2e5, 4.3e6])
    zeta = np.array([0.005, 0.005, 0.5, 40.0])
    b = np.array([[1e-4], [3e-3], [1e-2], [1e-1]])
    plant = modal_plant(jnp.asarray(omega), jnp.asarray(zeta), jnp.asarray(b), jnp.asarray(b.T),
                        jnp.asarray(b))
    dt = 1.27e-4 / 4
    fs = sample_fast(_ev(plant, omega), 1.27e-4, 4, 1.0, shaped=False)
    r = len(omega)
    for i, (w, z) in enumerate(zip(omega, zeta, strict=True)):
        # closed form: e^{M t} = e^{-sigma t} [C I + S (M + sigma I)], (M + sigma I)^2 = -d I,
        # d = w^2 (1 - z^2); Gamma = M^-1 (Phi - I) [0; b] = [(1 - e (C + sigma S)) / w^2, e S] b
        sig = z * w
        d = w**2 * (1 - z**2)
        if d > 0:
            k = np.sqrt(d)
            eC, eS = np.exp(-sig * dt) * np.cos(k * dt), np.exp(-sig * dt) * np.sin(k * dt) / k
        else:  # overdamped: sigma - kappa = w^2 / (sigma + kappa) without cancellation
            k = np.sqrt(-d)
            slow, fast = np.exp(-(w**2 / (sig + k)) * dt), np.exp(-(sig + k) * dt)
            eC, eS = 0.5 * (slow + fast), 0.5 * (slow - fast) / k
        phi_i = np.array([[eC + sig * eS, eS], [-(w**2) * eS, eC - sig * eS]])
        gam_i = np.array([(1 - (eC + sig * eS)) / w**2, eS]) * b[i, 0]
        idx = [i, r + i]
        row = np.abs(phi_i).max(axis=1, keepdims=True)  # rows differ by w in units
        np.testing.assert_allclose(np.asarray(fs.Phi)[np.ix_(idx, idx)] / row, phi_i / row, rtol=1e-8,
                                   atol=1e-12, err_msg=f"mode {i}")
        # in the mode's balanced units [eta, eta_dot / w] (the errors are relative to that norm)
        bal = np.array([1.0, 1.0 / w])
        gb = gam_i * bal
        np.testing.assert_allclose(np.asarray(fs.Gamma)[idx, 0] * bal, gb, rtol=1e-8,
                                   atol=1e-12 * np.max(np.abs(gb)), err_msg=f"mode {i}")
    assert np.all(np.isfinite(np.asarray(fs.Qd)))


def test_sample_fast_raises_instead_of_nan(toy):
    plant, omega = toy
    bad = Plant(A=plant.A.at[0, 0].set(jnp.nan), B=plant.B, C=plant.C, E=plant.E)
    with pytest.raises(SamplingError, match="non-finite"):
        sample_fast(_ev(bad, omega), TAU, N, 1.0, shaped=False, k=4)
    with pytest.raises(ValueError, match="noise"):
        sample_fast(_ev(plant, omega), TAU, N, 1.0, noise="white")


def _simulate(fs, comp, x0, xc0, steps, noise=None):
    """Direct time simulation of the loop from the compensator equations (NumPy)."""
    Phi, Gam, C = (np.asarray(a) for a in (fs.Phi, fs.Gamma, fs.C))
    Ac, Bc, Cc, Dc = (np.asarray(a) for a in (comp.Ac, comp.Bc, comp.Cc, comp.Dc))
    x, xc = np.array(x0, float), np.array(xc0, float)
    us = []
    for j in range(steps):
        lidx = j % comp.N
        y = C @ x
        u = Cc[lidx] @ xc + Dc[lidx] @ y
        xc = Ac[lidx] @ xc + Bc[lidx] @ y
        x = Phi @ x + Gam @ u + (0 if noise is None else noise[j])
        us.append(u)
    return x, xc, np.array(us)


@pytest.mark.parametrize("delay", [0, 1, N])
def test_monodromy_matches_direct_time_simulation(toy, delay):
    plant, omega = toy
    fs = sample_fast(_ev(plant, omega), TAU, N, 1.0, shaped=False)
    rng = np.random.default_rng(0)
    K = jnp.asarray(rng.normal(size=(N, 2, 2)) * 0.3)
    comp = delay_compensator(pof_compensator(K, TAU), delay)
    _, mono = closed_loop_periodic(fs, comp)
    n, nc = fs.Phi.shape[0], comp.n_states
    for col in range(n + nc):
        xi = np.zeros(n + nc)
        xi[col] = 1.0
        x, xc, _ = _simulate(fs, comp, xi[:n], xi[n:], N)
        np.testing.assert_allclose(np.asarray(mono)[:, col], np.r_[x, xc], rtol=1e-12, atol=1e-12)
    if delay:
        assert np.all(np.asarray(comp.Dc) == 0)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (6 s on the 2-core machine)
def test_delay_shifts_the_output_by_whole_steps(toy):
    plant, omega = toy
    fs = sample_fast(_ev(plant, omega), TAU, N, 1.0, shaped=False)
    comp = ppf_compensator(1e3, 60.0, 0.3, TAU, N, p=2)
    fs0 = dataclasses.replace(fs, Phi=fs.Phi * 0, Gamma=fs.Gamma * 0)  # only the compensator's response
    x0 = np.asarray(jnp.linalg.pinv(fs.C) @ jnp.ones(2))
    _, _, u0 = _simulate(fs0, comp, x0, np.zeros(comp.n_states), 6)
    dly = delay_compensator(comp, 2)
    _, _, u2 = _simulate(fs0, dly, x0, np.zeros(dly.n_states), 6)
    np.testing.assert_allclose(u2[2:], u0[:-2], rtol=1e-12, atol=1e-15)
    assert np.all(u2[:2] == 0)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (10 s on the 2-core machine)
def test_pof_special_case_matches_response_module(toy):
    # zero latency, held noise, unshaped: the same model as response.steady_state_covariance
    plant, omega = toy
    W = 0.02 * np.eye(2)
    cz = jnp.concatenate([plant.C, jnp.eye(6)[:2]], axis=0)
    fs = sample_fast(_ev(plant, omega, cz), TAU, N, W, shaped=False, noise="held")
    K = -jnp.broadcast_to(jnp.eye(2) * 0.05, (N, 2, 2)) * jnp.asarray([1.0, 0.7, 1.2, 0.9])[:, None, None]
    res = loop_response(fs, pof_compensator(K, TAU))
    ref = steady_state_covariance(plant, K, TAU, W, Cz=cz)
    assert bool(res.stable) and bool(ref.stable)
    np.testing.assert_allclose(res.z_rms, ref.output_rms, rtol=1e-8)
    np.testing.assert_allclose(res.u_peak, ref.actuator_peak, rtol=1e-8)
    np.testing.assert_allclose(res.u_rms, ref.actuator_rms, rtol=1e-8)


@pytest.mark.slow
def test_loop_response_unstable_is_inf_and_gradient_matches_fd(toy):
    plant, omega = toy
    fs = sample_fast(_ev(plant, omega), TAU, N, 0.02 * np.eye(2))
    res = loop_response(fs, delay_compensator(dvf_compensator(1e4, TAU, N, m=2), 1))
    assert not bool(res.stable) and np.all(np.isinf(np.asarray(res.z_rms)))

    def f(g):
        r = loop_response(fs, delay_compensator(dvf_compensator(g, TAU, N, m=2), 1))
        return jnp.sum(r.z_rms**2)

    g0, h = 0.02, 1e-7
    assert bool(loop_response(fs, delay_compensator(dvf_compensator(g0, TAU, N, m=2), 1)).stable)
    np.testing.assert_allclose(jax.grad(f)(g0), (f(g0 + h) - f(g0 - h)) / (2 * h), rtol=1e-5)
    # gain margin check: scaling the compensator is scaling the gain
    c = dvf_compensator(g0, TAU, N, m=2)
    np.testing.assert_allclose(scale_compensator(c, 2.0).Dc, dvf_compensator(2 * g0, TAU, N, m=2).Dc)


def test_loop_response_against_monte_carlo():
    # an independent check of the stationary statistics: 64 noisy simulations of the loop
    omega = 2 * np.pi * np.array([46.0, 76.0, 198.0])
    b = 1e-4 * np.array([[2.0, -3.0], [7.7, 7.7], [1.0, -17.0]])
    e = 0.3 * np.array([[1.0, 0.2], [0.1, 1.0], [0.5, -0.4]])
    plant = modal_plant(jnp.asarray(omega), jnp.full(3, 0.05), jnp.asarray(b), jnp.asarray(50 * b.T / 1e-4),
                        jnp.asarray(e))
    fs = sample_fast(_ev(plant, omega), TAU, N, 0.02 * np.eye(2), shaped=False)
    g = 0.01
    res = loop_response(fs, delay_compensator(dvf_compensator(g, TAU, N, m=2), 1))
    rng = np.random.default_rng(3)
    L = np.linalg.cholesky(np.asarray(fs.Qd) + 1e-30 * np.eye(6))
    Phi, Gam, C = (np.asarray(a) for a in (fs.Phi, fs.Gamma, fs.C))
    chains, burn, steps = 64, 3000, 20000
    x = np.zeros((6, chains))
    u = np.zeros((2, chains))
    acc = np.zeros(2)
    for j in range(burn + steps):
        y = C @ x
        if j >= burn:
            acc += np.mean(y**2, axis=1)
        x = Phi @ x + Gam @ u + L @ rng.normal(size=(6, chains))
        u = -g * y  # the one-step-delayed DVF: u_j = -g y_{j-1}
    rms = np.sqrt(acc / steps)
    np.testing.assert_allclose(rms, np.asarray(res.y_rms), rtol=0.05)


def test_compensator_shapes_and_type():
    c = Compensator(Ac=jnp.zeros((3, 2, 2)), Bc=jnp.zeros((3, 2, 4)), Cc=jnp.zeros((3, 5, 2)),
                    Dc=jnp.zeros((3, 5, 4)), tau=jnp.asarray(1e-3))
    assert c.N == 3 and c.n_states == 2
    d = delay_compensator(c, 2)
    assert d.n_states == 2 + 10 and d.Dc.shape == (3, 5, 4)
    with pytest.raises(ValueError, match="steps"):
        delay_compensator(c, -1)


def test_loop_frf_matches_python_control_feedback(toy):
    plant, omega = toy
    fs = sample_fast(_ev(plant, omega), TAU, N, 1.0, shaped=False)
    g = 0.02
    comp = dvf_compensator(g, TAU, N, m=2)
    dt = TAU / N
    Phi, Gam, Gw, C = (np.asarray(x) for x in (fs.Phi, fs.Gamma, fs.Gamma_w, fs.C))
    A = Phi + Gam @ (-g * np.eye(2)) @ C  # u_j = -g y_j closed by hand
    freqs = np.array([10.0, 46.0, 80.0, 300.0])
    h = np.asarray(loop_frf(fs, comp, freqs))
    ref = control.ss(A, Gw, C, np.zeros((2, 2)), dt)
    for i, f in enumerate(freqs):
        np.testing.assert_allclose(h[i], ref(np.exp(2j * np.pi * f * dt)), rtol=1e-9)
    with pytest.raises(ValueError, match="time-invariant"):
        loop_frf(fs, pof_compensator(jnp.asarray(np.random.default_rng(0).normal(size=(N, 2, 2))), TAU), freqs)


@pytest.fixture(scope="module")
def paper_full():
    from dataclasses import replace

    from jaxplat.design import paper_design
    from jaxplat.plant.statespace import reduced_plant

    d = paper_design()
    d = d.replace(damping=replace(d.damping, model="modal"))
    return d, reduced_plant(d, f_max_hz=np.inf)


def _dc(A, B, C, D):
    return -np.asarray(C) @ np.linalg.solve(np.asarray(A), np.asarray(B)) + np.asarray(D)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (7 s on the 2-core machine)
def test_static_correction_restores_the_dc_gain_of_the_full_plant(paper_full):
    from jaxplat.plant.evalplant import evaluation_plant

    d, full = paper_full
    ref = evaluation_plant(d, full=full)  # every mode, nothing to correct
    assert ref.n_modes == full.n_modes and np.all(np.asarray(ref.Dzu) == 0)
    g_ref = _dc(ref.plant.A, ref.plant.B, ref.Cz, ref.Dzu)[8:]
    w_ref = _dc(ref.plant.A, ref.plant.E, ref.Cz, ref.Dzw)[8:]
    ev = evaluation_plant(d, n_modes=6, full=full)
    g = _dc(ev.plant.A, ev.plant.B, ev.Cz, ev.Dzu)[8:]
    np.testing.assert_allclose(g[:3], g_ref[:3], rtol=1e-9, atol=1e-9 * np.max(np.abs(g_ref[:3])))
    # the piezo loads are self-equilibrated: no static force reaches the base (N/V)
    assert np.max(np.abs(g[3:])) < 1e-12 and np.max(np.abs(g_ref[3:])) < 1e-12
    np.testing.assert_allclose(w_ref[3:], np.eye(3), atol=1e-9)  # statics: the load reaches the base
    np.testing.assert_allclose(_dc(ev.plant.A, ev.plant.E, ev.Cz, ev.Dzw)[8:], w_ref, rtol=1e-9,
                               atol=1e-9 * np.max(np.abs(w_ref)))
    bare = evaluation_plant(d, n_modes=6, full=full, static=False)
    err = np.max(np.abs(_dc(bare.plant.A, bare.plant.B, bare.Cz, bare.Dzu)[8:11] - g_ref[:3]))
    assert err > 1e-3 * np.max(np.abs(g_ref[:3]))  # measured 1.7 % of the DC gain at 6 modes


def test_aa_filter_and_export_arrays(paper_full):
    from jaxplat.plant.evalplant import aa_filter, evaluation_plant, plant_eval_arrays

    a, b, c = aa_filter(2, 2000.0)
    h = lambda f: (c @ np.linalg.solve(2j * np.pi * f * np.eye(2) - a, b)).item()  # noqa: E731
    np.testing.assert_allclose(abs(h(1e-3)), 1.0, rtol=1e-9)
    np.testing.assert_allclose(abs(h(2000.0)), 1 / np.sqrt(2), rtol=1e-9)
    with pytest.raises(ValueError, match="f_cut_hz"):
        aa_filter(2, -1.0)
    d, full = paper_full
    ev = evaluation_plant(d, n_modes=6, full=full, aa_order=2, aa_cut_hz=2000.0)
    out = plant_eval_arrays(ev, 5e-4)
    assert out["A"].shape == (12 + 16, 12 + 16) and out["C"].shape == (8, 28)
    assert out["Cz"].shape == (14, 28) and out["Dz"].shape == (14, 8 + 3)
    # filter_* is the disturbance shaping filter (3 channels x 4th order); the AA filter is inside A
    assert out["filter_A"].shape == (12, 12) and out["filter_C"].shape == (3, 12)
    assert out["aa_A"].shape == (2, 2) and out["noise_psd"].shape == (3, 3)
    assert out["z_names"][8:] == ["rwa_x", "rwa_y", "rwa_z", "base_fx", "base_fy", "base_fz"]
    # the sensor rows of C read the filter; at DC both the filtered and the raw rate signal
    # vanish (the rate correction through the filter included: C_a B_a = 0), to round-off
    # of the signal's size at 100 Hz
    s = 2j * np.pi * 100.0
    h100 = np.max(np.abs(np.asarray(ev.plant.C) @ np.linalg.solve(s * np.eye(28) - np.asarray(ev.plant.A),
                                                                    np.asarray(ev.plant.B))))
    np.testing.assert_allclose(_dc(ev.plant.A, ev.plant.B, ev.plant.C, np.zeros((8, 8))), 0.0, atol=1e-12 * h100)
    np.testing.assert_allclose(_dc(ev.plant.A, ev.plant.B, ev.Cz[:8], np.zeros((8, 8))), 0.0, atol=1e-12 * h100)


def test_z_slices_match_the_names_of_the_performance_outputs():
    from jaxplat.plant.evalplant import Z_NAMES, z_reference, z_slices

    p = 8
    names = tuple(f"sensor_{i + 1}" for i in range(p)) + Z_NAMES
    zs = z_slices(p)
    assert names[zs.sensors] == names[:p]
    assert names[zs.rwa] == ("rwa_x", "rwa_y", "rwa_z")
    assert names[zs.base] == ("base_fx", "base_fy", "base_fz")
    ref = z_reference(np.arange(p + 6.0), p)
    assert np.array_equal(np.concatenate([ref["sensors"], ref["rwa"], ref["base"]]), np.arange(p + 6.0))
