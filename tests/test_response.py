"""Tests of jaxplat.control.response: POF time simulation, steady-state covariance, H2, FRF, PSD."""

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla
from scipy import signal

from jaxplat.control.response import (
    attenuation_db,
    frf,
    frf_discrete,
    h2_norm,
    h2_norm_discrete,
    pof_frf,
    psd,
    simulate_pof,
    steady_state_covariance,
)
from jaxplat.kernels.linalg import spectral_radius
from jaxplat.plant.disturbance import band_limited_white_noise, white_noise_intensity
from jaxplat.plant.statespace import Plant

TAU = 1e-3  # output sampling period, s
N_SUB = 4  # sub-intervals, Delta = 0.25 ms
DT = TAU / N_SUB
W0 = float(white_noise_intensity(1.0, 1000.0))  # 5e-4 N^2 s per axis
W = jnp.array([W0, W0])
FREQS = np.array([0.5, 20.0, 46.0, 63.7, 76.0, 150.0, 198.0, 700.0, 1900.0])  # Hz


def dvf_gain(g, n_sub=N_SUB, p=2):
    """Direct velocity feedback, slightly different on each sub-interval:
    K_l = -g (1 + 0.25 l) I (sensors measure modal velocities, collocated-ish)."""
    return jnp.stack([-g * (1.0 + 0.25 * l) * jnp.eye(p) for l in range(n_sub)])


def scipy_zoh(plant, dt):
    """Independent ZOH of (A, [B E]) with scipy's cont2discrete."""
    a = np.asarray(plant.A)
    bw = np.concatenate([np.asarray(plant.B), np.asarray(plant.E)], axis=1)
    phi, g, *_ = signal.cont2discrete((a, bw, np.eye(a.shape[0]), 0.0), dt, method="zoh")
    m = plant.B.shape[1]
    return phi, g[:, :m], g[:, m:]


def ct_ss(plant, inputs="w"):
    b = plant.E if inputs == "w" else plant.B
    return control.ss(np.asarray(plant.A), np.asarray(b), np.asarray(plant.C), 0.0)


# ------------------------------------------------------------------ simulation


def test_open_loop_simulation_matches_dlsim(toy_plant):
    n_steps = 2000
    w = band_limited_white_noise(jax.random.PRNGKey(0), n_steps, DT, W)
    x0 = np.linspace(-1e-6, 1e-6, 6) + np.r_[np.zeros(3), 1e-3 * np.ones(3)]
    k0 = jnp.zeros((N_SUB, 2, 2))
    sim = simulate_pof(toy_plant, k0, TAU, w, x0=jnp.asarray(x0))
    phi, _, gw = scipy_zoh(toy_plant, DT)
    c = np.asarray(toy_plant.C)
    _, y_ref, x_ref = signal.dlsim((phi, gw, c, np.zeros((2, 2)), DT), np.asarray(w), x0=x0)
    scale = np.max(np.abs(y_ref))
    np.testing.assert_allclose(np.asarray(sim.y), y_ref, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(np.asarray(sim.x), x_ref, rtol=0, atol=1e-9 * np.max(np.abs(x_ref)))
    np.testing.assert_array_equal(np.asarray(sim.u), 0.0)
    np.testing.assert_allclose(np.asarray(sim.t), DT * np.arange(n_steps), rtol=1e-14)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (8 s on the 2-core machine)
def test_closed_loop_simulation_matches_numpy_loop(toy_plant):
    n_periods = 300
    k = dvf_gain(30.0)
    w = band_limited_white_noise(jax.random.PRNGKey(1), n_periods * N_SUB, DT, W)
    sim = simulate_pof(toy_plant, k, TAU, w)
    phi, gu, gw = scipy_zoh(toy_plant, DT)
    c, kn, wn = np.asarray(toy_plant.C), np.asarray(k), np.asarray(w)
    x = np.zeros(6)
    ys, us = [], []
    for kk in range(n_periods):
        yk = c @ x
        for l in range(N_SUB):
            u = kn[l] @ yk
            ys.append(c @ x)
            us.append(u)
            x = phi @ x + gu @ u + gw @ wn[kk * N_SUB + l]
    ys, us = np.array(ys), np.array(us)
    np.testing.assert_allclose(np.asarray(sim.y), ys, atol=1e-9 * np.abs(ys).max())
    np.testing.assert_allclose(np.asarray(sim.u), us, atol=1e-9 * np.abs(us).max())
    np.testing.assert_allclose(np.asarray(sim.x_final), x, atol=1e-9 * np.abs(x).max())
    # the held voltage is the same over each period's sub-interval pattern
    np.testing.assert_allclose(np.asarray(sim.u[1]), 1.25 * np.asarray(sim.u[0]), rtol=1e-12)
    # jit with a traced tau, and without stored states
    f = jax.jit(lambda p, kk, t, ww: simulate_pof(p, kk, t, ww, store_states=False))
    sj = f(toy_plant, k, TAU, w)
    assert sj.x is None
    np.testing.assert_allclose(np.asarray(sj.y), np.asarray(sim.y), rtol=1e-12, atol=1e-14)


def test_bad_disturbance_length(toy_plant):
    with pytest.raises(ValueError):
        simulate_pof(toy_plant, jnp.zeros((N_SUB, 2, 2)), TAU, jnp.zeros((10, 2)))


@jax.jit
@jax.vmap
def _one_run_mean_squares(key, plant, k, chol):
    """One simulation started in the stationary distribution x0 ~ N(0, P_0);
    returns the time-mean of y^2 and u^2 (vmapped over keys only)."""
    k1, k2 = jax.random.split(key)
    x0 = chol @ jax.random.normal(k1, (plant.n_states,))
    w = band_limited_white_noise(k2, 20_000 * N_SUB, DT, W)
    s = simulate_pof(plant, k, TAU, w, x0=x0, store_states=False)
    return jnp.mean(s.y**2, axis=0), jnp.mean(s.u**2, axis=0)


def _monte_carlo_rms(plant, k, n_runs, seed, chunk=16):
    """Sensor and actuator RMS pooled over n_runs independent 20 s runs."""
    cov = steady_state_covariance(plant, k, TAU, W)
    chol = jnp.linalg.cholesky(cov.state_cov[0])
    keys = jax.random.split(jax.random.PRNGKey(seed), n_runs)
    vy, vu = [], []
    for i in range(0, n_runs, chunk):
        kk = keys[i:i + chunk]
        bcast = jax.tree_util.tree_map(lambda v, n=kk.shape[0]: jnp.broadcast_to(v, (n,) + v.shape),
                                       (plant, k, chol))
        a, b = _one_run_mean_squares(kk, *bcast)
        vy.append(np.asarray(a))
        vu.append(np.asarray(b))
    vy, vu = np.concatenate(vy), np.concatenate(vu)
    return np.sqrt(vy.mean(0)), np.sqrt(vu.mean(0)), cov


@pytest.mark.timeout(120)
@pytest.mark.parametrize("gain", [0.0, 30.0])
@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_simulation_rms_matches_covariance(toy_plant, gain):
    """64 runs x 20 s = 1280 s of simulated time per case (5.1e6 fast steps).

    The slowest mode (46 Hz, zeta = 0.002, decay time 1.7 s) dominates the
    statistical error: about 0.09 dB (1 sigma) open loop, 0.04 dB closed loop,
    so the 0.5 dB bound is > 5 sigma."""
    k = dvf_gain(gain)
    if gain > 0:
        assert float(steady_state_covariance(toy_plant, k, TAU, W).spectral_radius) < 1.0
    y_sim, u_sim, cov = _monte_carlo_rms(toy_plant, k, n_runs=64, seed=11)
    err_y = 20 * np.log10(y_sim / np.asarray(cov.sensor_rms))
    print(f"gain {gain}: sensor RMS sim/cov error {err_y} dB")
    assert np.all(np.abs(err_y) < 0.5)
    if gain > 0:
        err_u = 20 * np.log10(u_sim / np.asarray(cov.actuator_rms))
        print(f"gain {gain}: actuator RMS sim/cov error {err_u} dB")
        assert np.all(np.abs(err_u) < 0.5)
    else:
        np.testing.assert_array_equal(np.asarray(cov.actuator_rms), 0.0)


# ------------------------------------------------------------------ covariance


def test_covariance_open_loop_continuous_limit_and_h2(toy_plant):
    """Open loop: the held-noise covariance is stationary (P_l the same for all l)
    and, for Delta << mode periods, approaches the continuous Lyapunov solution."""
    tau, n_sub = 2e-4, 2  # Delta = 0.1 ms
    cov = steady_state_covariance(toy_plant, jnp.zeros((n_sub, 2, 2)), tau, W0)
    p = np.asarray(cov.state_cov)
    np.testing.assert_allclose(p[1], p[0], rtol=1e-8, atol=1e-10 * np.abs(p[0]).max())
    a, e, c = (np.asarray(v) for v in (toy_plant.A, toy_plant.E, toy_plant.C))
    x_ct = sla.solve_continuous_lyapunov(a, -W0 * e @ e.T)
    y_ct = c @ x_ct @ c.T
    np.testing.assert_allclose(np.asarray(cov.sensor_cov), y_ct, rtol=1e-2, atol=1e-2 * np.abs(y_ct).max())
    # sum of sensor variances = W0 * ||G_wy||_2^2
    assert float(jnp.sum(cov.sensor_rms**2)) == pytest.approx(W0 * float(h2_norm(toy_plant)) ** 2, rel=1e-2)
    np.testing.assert_allclose(np.asarray(cov.sensor_peak), 3 * np.asarray(cov.sensor_rms), rtol=1e-8)
    assert bool(cov.stable)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (8 s on the 2-core machine)
def test_covariance_output_matrix(toy_plant):
    k = dvf_gain(30.0)
    cov = steady_state_covariance(toy_plant, k, TAU, W)
    assert cov.output_rms is None
    # z = y  and  z = u  reproduce the sensor and actuator statistics
    cz = jnp.concatenate([toy_plant.C, jnp.zeros((2, 6))], axis=0)
    dz = jnp.concatenate([jnp.zeros((2, 2)), jnp.eye(2)], axis=0)
    cz_res = steady_state_covariance(toy_plant, k, TAU, W, Cz=cz, Dz=dz)
    np.testing.assert_allclose(np.asarray(cz_res.output_rms[:2]), np.asarray(cov.sensor_rms), rtol=1e-10)
    np.testing.assert_allclose(np.asarray(cz_res.output_rms[2:]), np.asarray(cov.actuator_rms), rtol=1e-10)
    np.testing.assert_allclose(np.asarray(cz_res.output_cov[:2, :2]), np.asarray(cov.sensor_cov), rtol=1e-10)
    np.testing.assert_allclose(np.asarray(cz_res.output_peak[2:]), np.asarray(cov.actuator_peak), rtol=1e-10)
    # the actuator statistics on each sub-interval scale with the gain pattern
    per = np.asarray(cov.actuator_rms_per_sub)
    np.testing.assert_allclose(per[2] / per[0], 1.5, rtol=1e-10)
    np.testing.assert_allclose(np.asarray(cov.actuator_peak), 3 * per.max(0), rtol=1e-10)
    # DVF attenuates both sensors
    open_ = steady_state_covariance(toy_plant, jnp.zeros_like(k), TAU, W)
    att = attenuation_db(open_.sensor_rms, cov.sensor_rms)
    assert np.all(np.asarray(att) > 5.0)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (7 s on the 2-core machine)
def test_unstable_gain_flagged_not_silent(toy_plant):
    k = dvf_gain(1e3)
    cov = steady_state_covariance(toy_plant, k, TAU, W)
    assert not bool(cov.stable)
    assert float(cov.spectral_radius) > 1.0
    for leaf in (cov.sensor_rms, cov.actuator_rms, cov.sensor_cov, cov.state_cov, cov.sensor_peak):
        assert np.all(np.isposinf(np.asarray(leaf)))

    def loss(kk):
        r = steady_state_covariance(toy_plant, kk, TAU, W)
        return jnp.where(r.stable, jnp.sum(r.sensor_rms**2), 1e6)

    g = jax.grad(loss)(k)
    assert np.all(np.isfinite(np.asarray(g)))


def _objective(plant, k, cz, dz, tau):
    r = steady_state_covariance(plant, k, tau, W, Cz=cz, Dz=dz)
    return jnp.sum(r.sensor_rms**2) + 1e-3 * jnp.sum(r.actuator_rms**2) + jnp.sum(r.output_rms**2)


@pytest.mark.slow
def test_covariance_gradient_finite_differences(toy_plant):
    k = dvf_gain(10.0)
    rng = np.random.default_rng(0)
    cz = jnp.asarray(rng.normal(size=(1, 6))) * jnp.r_[jnp.full(3, 10.0), jnp.ones(3)]
    dz = jnp.asarray(rng.normal(size=(1, 2))) * 0.01
    vg = jax.jit(jax.value_and_grad(_objective, argnums=(0, 1, 2, 3, 4)))
    g_plant, g_k, g_cz, g_dz, g_tau = vg(toy_plant, k, cz, dz, TAU)[1]

    def f(*args):  # the value, from the same compiled function (one compilation)
        return vg(*args)[0]

    def fd(fun, h=1e-6):
        return (fun(h) - fun(-h)) / (2 * h)

    # gains: a random direction and one single entry
    dk = jnp.asarray(rng.normal(size=k.shape))
    num = fd(lambda h: f(toy_plant, k + h * dk, cz, dz, TAU))
    assert float(jnp.sum(g_k * dk)) == pytest.approx(float(num), rel=1e-6)
    e1 = jnp.zeros_like(k).at[2, 1, 0].set(1.0)
    num = fd(lambda h: f(toy_plant, k + h * e1, cz, dz, TAU))
    assert float(g_k[2, 1, 0]) == pytest.approx(float(num), rel=1e-5)
    # plant matrices: relative perturbations of the nonzero entries
    for name in ("A", "B", "C", "E"):
        base = getattr(toy_plant, name)
        d = base * jnp.asarray(rng.normal(size=base.shape))

        def shifted(h, name=name, d=d):
            p = Plant(**{**{n: getattr(toy_plant, n) for n in "ABCE"}, name: getattr(toy_plant, name) + h * d})
            return f(p, k, cz, dz, TAU)

        num = fd(shifted)
        ana = float(jnp.sum(getattr(g_plant, name) * d))
        assert ana == pytest.approx(float(num), rel=1e-5), name
    # performance-output matrices
    dcz = jnp.asarray(rng.normal(size=cz.shape))
    num = fd(lambda h: f(toy_plant, k, cz + h * dcz, dz, TAU))
    assert float(jnp.sum(g_cz * dcz)) == pytest.approx(float(num), rel=1e-6)
    ddz = jnp.asarray(rng.normal(size=dz.shape))
    num = fd(lambda h: f(toy_plant, k, cz, dz + h * ddz, TAU))
    assert float(jnp.sum(g_dz * ddz)) == pytest.approx(float(num), rel=1e-6)
    # output period tau
    num = fd(lambda h: f(toy_plant, k, cz, dz, TAU + h), h=1e-7)
    assert float(g_tau) == pytest.approx(float(num), rel=1e-5)


@pytest.mark.timeout(120)
def test_covariance_vmap_over_gains(toy_plant):
    gains = jnp.array([0.0, 5.0, 30.0])
    batched = jax.vmap(lambda g: steady_state_covariance(toy_plant, dvf_gain(g), TAU, W).sensor_rms)(gains)
    loop = np.stack([np.asarray(steady_state_covariance(toy_plant, dvf_gain(float(g)), TAU, W).sensor_rms)
                     for g in gains])
    np.testing.assert_allclose(np.asarray(batched), loop, rtol=1e-10)


def test_attenuation_db():
    assert float(attenuation_db(10.0, 1.0)) == pytest.approx(20.0)
    np.testing.assert_allclose(attenuation_db(jnp.array([1.0, 2.0]), jnp.array([1.0, 0.02])), [0.0, 40.0])


# ------------------------------------------------------------------ H2 norms


def test_h2_norm_matches_python_control(toy_plant):
    for inputs in ("w", "u"):
        ref = control.norm(ct_ss(toy_plant, inputs), 2)
        assert float(h2_norm(toy_plant, inputs)) == pytest.approx(ref, rel=1e-8)
    with pytest.raises(ValueError):
        h2_norm(toy_plant, "x")
    # differentiable
    g = jax.grad(lambda p: h2_norm(p))(toy_plant)
    assert np.all(np.isfinite(np.asarray(g.A)))


def test_h2_norm_discrete_matches_python_control(toy_plant):
    phi, _, gw = scipy_zoh(toy_plant, DT)
    c = np.asarray(toy_plant.C)
    ref = control.norm(control.ss(phi, gw, c, 0.0, DT), 2)
    val = h2_norm_discrete(jnp.asarray(phi), jnp.asarray(gw), jnp.asarray(c))
    assert float(val) == pytest.approx(ref, rel=1e-8)
    d = np.array([[0.1, -0.2], [0.3, 0.05]])
    ref_d = control.norm(control.ss(phi, gw, c, d, DT), 2)
    val_d = h2_norm_discrete(jnp.asarray(phi), jnp.asarray(gw), jnp.asarray(c), jnp.asarray(d))
    assert float(val_d) == pytest.approx(ref_d, rel=1e-8)


# ------------------------------------------------------------------ FRFs


def test_frf_matches_python_control(toy_plant):
    f = FREQS
    for inputs in ("w", "u"):
        ref = ct_ss(toy_plant, inputs)(2j * np.pi * f)  # (p, q, F)
        h = np.asarray(frf(toy_plant, jnp.asarray(f), inputs=inputs))
        np.testing.assert_allclose(h, np.moveaxis(ref, -1, 0), rtol=1e-8, atol=1e-12 * np.abs(ref).max())


def test_pof_frf_open_loop_equals_zoh_discrete_frf(toy_plant):
    f = FREQS
    h = np.asarray(pof_frf(toy_plant, jnp.zeros((N_SUB, 2, 2)), TAU, jnp.asarray(f)))
    sysd = control.sample_system(ct_ss(toy_plant), DT, method="zoh")
    ref = np.moveaxis(sysd(np.exp(2j * np.pi * f * DT)), -1, 0)
    np.testing.assert_allclose(h, ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max())
    phi, _, gw = scipy_zoh(toy_plant, DT)
    hd = np.asarray(frf_discrete(jnp.asarray(phi), jnp.asarray(gw), toy_plant.C, jnp.asarray(f), DT))
    np.testing.assert_allclose(hd, ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max())
    # well below the sample rate the sampled FRF approaches the continuous one
    hc = np.asarray(frf(toy_plant, jnp.asarray(f)))[:2]
    np.testing.assert_allclose(h[:2], hc, rtol=2e-2, atol=2e-2 * np.abs(hc).max())


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (8 s on the 2-core machine)
def test_pof_frf_closed_loop_matches_simulated_sinusoid(toy_plant):
    """Drive the closed loop with a held cosine on disturbance 0, start in the
    periodic steady state (computed independently in NumPy), and project the fast
    output sequence onto e^{j w t}: an integer number of cycles of the input and of
    all its aliases (f0 + k / tau) makes the projection exact."""
    k = dvf_gain(30.0)
    f0, n_periods = 63.5, 2000  # 2 s = 127 cycles
    om = 2 * np.pi * f0
    phi, gu, gw = scipy_zoh(toy_plant, DT)
    c, kn = np.asarray(toy_plant.C), np.asarray(k)
    m = np.eye(6)
    for l in range(N_SUB):
        m = phi @ m + gu @ kn[l] @ c
    a_cl = m
    b_eff = sum(np.linalg.matrix_power(phi, N_SUB - 1 - l) @ gw[:, :1] * np.exp(1j * om * l * DT)
                for l in range(N_SUB))
    x_hat = np.linalg.solve(np.exp(1j * om * TAU) * np.eye(6) - a_cl, b_eff)[:, 0]
    t = DT * np.arange(n_periods * N_SUB)
    w = np.stack([np.cos(om * t), np.zeros_like(t)], axis=1)
    sim = simulate_pof(toy_plant, k, TAU, jnp.asarray(w), x0=jnp.asarray(x_hat.real))
    proj = 2.0 * np.mean(np.concatenate([np.asarray(sim.y), np.asarray(sim.u)], axis=1)
                         * np.exp(-1j * om * t)[:, None], axis=0)
    # performance output z = [y; u] = [C; 0] x + [0; I] u, at f0 and at the 46 Hz resonance
    cz = jnp.concatenate([toy_plant.C, jnp.zeros((2, 6))], axis=0)
    dz = jnp.concatenate([jnp.zeros((2, 2)), jnp.eye(2)], axis=0)
    h = np.asarray(pof_frf(toy_plant, k, TAU, jnp.array([f0, 46.0]), Cz=cz, Dz=dz))
    np.testing.assert_allclose(proj, h[0, :, 0], rtol=1e-7, atol=1e-9 * np.abs(h[0]).max())
    # the loop attenuates near the 46 Hz resonance
    h_open = np.asarray(pof_frf(toy_plant, jnp.zeros_like(k), TAU, jnp.array([f0, 46.0]), Cz=cz, Dz=dz))
    np.testing.assert_allclose(h_open[:, 2:], 0.0)
    assert np.all(np.abs(h[1, :2]) < np.abs(h_open[1, :2]))
    assert float(spectral_radius(jnp.asarray(a_cl))) < 1.0


def test_psd_integrates_to_variance():
    dt, var = 1e-3, 4.0
    x = np.sqrt(var) * np.random.default_rng(0).normal(size=(200_000, 2))
    f, p = psd(x, dt, nperseg=1024)
    assert p.shape == (f.shape[0], 2)
    df = f[1] - f[0]
    np.testing.assert_allclose(np.sum(p, axis=0) * df, var, rtol=2e-2)
    # one-sided level 2 var dt for white noise
    np.testing.assert_allclose(np.median(p, axis=0), 2 * var * dt, rtol=5e-2)


# ----------------------------------------------------------------------------- the oracle
def _shaped_paper(paper_dvf):
    from jaxplat.plant.disturbance import band_limit_filter, shaped_output, shaped_plant

    red = paper_dvf["red"]
    filt = band_limit_filter(1000.0, q=3)
    return shaped_plant(red.plant, filt), shaped_output(jnp.concatenate([red.Cz_rwa[:3], red.Cz_base]), filt)


@pytest.mark.parametrize("scale", [0.0, 1.0, 3.0])  # open loop, the DVF start, 3x the gains
@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_covariance_on_the_one_loop_stack_matches_the_lifted_oracle(paper_dvf, scale):
    """The paper's POF through pof_compensator -> fast_system -> periodic_covariance against
    the lifted-plant derivation it replaced (tests/pof_oracle.py), on the paper's shaped plant."""
    from pof_oracle import steady_state_covariance_lifted

    plant, cz = _shaped_paper(paper_dvf)
    K = scale * paper_dvf["K"]
    dz = 1e-3 * jnp.ones((cz.shape[0], 8))
    W = white_noise_intensity(1.0, 1000.0)
    new = steady_state_covariance(plant, K, paper_dvf["tau"], W, cz, dz)
    old = steady_state_covariance_lifted(plant, K, paper_dvf["tau"], W, cz, dz)
    assert bool(new.stable) and bool(old.stable)
    for name in ("sensor_rms", "sensor_peak", "actuator_peak", "output_rms", "output_peak", "sensor_cov",
                 "output_cov", "state_cov"):
        a, b = np.asarray(getattr(new, name)), np.asarray(getattr(old, name))
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * np.max(np.abs(b)), err_msg=name)
    if scale > 0:
        np.testing.assert_allclose(np.asarray(new.actuator_rms_per_sub), np.asarray(old.actuator_rms_per_sub),
                                   rtol=1e-9)
    np.testing.assert_allclose(float(new.spectral_radius), float(old.spectral_radius), rtol=1e-10)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_covariance_gradient_on_the_one_loop_stack_matches_the_lifted_oracle(paper_dvf):
    from pof_oracle import steady_state_covariance_lifted

    plant, cz = _shaped_paper(paper_dvf)
    W = white_noise_intensity(1.0, 1000.0)

    def f(fn):
        return lambda K, A: jnp.sum(fn(Plant(A=A, B=plant.B, C=plant.C, E=plant.E), K, paper_dvf["tau"], W,
                                       cz).output_rms ** 2)

    args = (paper_dvf["K"], plant.A)
    g_new = jax.grad(f(steady_state_covariance), argnums=(0, 1))(*args)
    g_old = jax.grad(f(steady_state_covariance_lifted), argnums=(0, 1))(*args)
    for a, b in zip(g_new, g_old, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-7, atol=1e-9 * np.max(np.abs(np.asarray(b))))
