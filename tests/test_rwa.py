"""Reaction-wheel harmonic response and wheel-speed sweep (jaxplat.rwa)."""

import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import pytest
from test_adversarial_files import assert_owned

from jaxplat import rwa
from jaxplat.control.pof import closed_loop
from jaxplat.control.response import frf, pof_frf
from jaxplat.kernels.linalg import spectral_radius
from jaxplat.plant.disturbance import HarmonicWheel, ithaco_e_wheel, wheel_disturbance
from jaxplat.plant.statespace import node1_dofs, wheel_plant
from jaxplat.runtime.process import set_blas_threads

set_blas_threads(1)  # OpenBLAS threads stall on a busy 2-core machine (docs/performance.md)


@pytest.fixture(scope="module")
def setup(paper_dvf):
    red, tau, N, s, K = (paper_dvf[k] for k in ("red", "tau", "N", "sys", "K"))
    assert float(spectral_radius(closed_loop(s, K, red.plant.C))) < 1.0
    return dict(red=red, plant=wheel_plant(red), Cz=rwa.output_matrix(red), tau=tau, N=N, K=K)


def test_disturbance_matrix_forces_and_torques(setup):
    red, pl = setup["red"], setup["plant"]
    np.testing.assert_array_equal(np.asarray(pl.E[:, :3]), np.asarray(red.plant.E))
    idx = node1_dofs(1)
    assert idx.tolist() == [0, 1, 2, 3, 4, 5]
    np.testing.assert_array_equal(np.asarray(pl.E[6:, 3:]), np.asarray(red.phi[3:6, :].T))
    assert rwa.output_matrix(red).shape == (17, 12) and len(rwa.OUTPUT_LABELS) == 17


def test_complex_representation_matches_wheel_disturbance():
    wh = ithaco_e_wheel()
    h, c, d, kind = rwa.harmonic_table(wh)
    assert h.size == 29 and d.shape == (29, 6)
    ph = np.random.default_rng(3).uniform(0, 2 * np.pi, h.size)
    t = np.linspace(0.0, 0.05, 501)
    a = rwa.wheel_force_history(wh, 2400.0, t, ph)
    b = np.asarray(wheel_disturbance(wh, 2400.0, jnp.asarray(t), phases=(ph[kind == 0], ph[kind == 1], ph[kind == 2])))
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-13 * np.max(np.abs(b)))


@pytest.mark.slow
def test_open_loop_is_continuous_frf_and_held_is_pof_frf(setup):
    pl, Cz, tau, K = setup["plant"], setup["Cz"], setup["tau"], setup["K"]
    f = np.array([5.0, 46.01, 100.0, 197.9, 420.0, 630.0])
    w = np.tile(np.eye(6)[1], (f.size, 1)).astype(complex)
    _, y = rwa.harmonic_response(pl, jnp.zeros_like(K), tau, f, w, Cz)
    h0 = np.asarray(rwa.zeroth_harmonic(y, f, tau))
    A, E = np.asarray(pl.A), np.asarray(pl.E)
    Hc = np.stack([np.asarray(Cz) @ np.linalg.solve(2j * np.pi * fi * np.eye(12) - A, E[:, 1]) for fi in f])
    np.testing.assert_allclose(h0, Hc, rtol=0, atol=1e-10 * np.abs(Hc).max())
    # every sub-instant equals the continuous response (the open loop is LTI)
    rot = np.exp(-2j * np.pi * f[:, None] * np.arange(y.shape[1])[None, :] * tau / y.shape[1])
    np.testing.assert_allclose(np.asarray(y) * rot[..., None], np.repeat(Hc[:, None], y.shape[1], 1),
                               rtol=0, atol=1e-10 * np.abs(Hc).max())
    np.testing.assert_allclose(h0[:, :8], np.asarray(frf(pl, f))[:, :, 1], rtol=1e-9)
    # held input: the zeroth harmonic is jaxplat.control.response.pof_frf
    _, yh = rwa.harmonic_response(pl, K, tau, f, w, Cz, input="held")
    Hp = np.asarray(pof_frf(pl, K, tau, f, Cz))[:, :, 1]
    np.testing.assert_allclose(np.asarray(rwa.zeroth_harmonic(yh, f, tau)), Hp, rtol=0, atol=1e-12 * np.abs(Hp).max())
    # Parseval over a period: the mean square is at least the zeroth harmonic's
    _, yc = rwa.harmonic_response(pl, K, tau, f, w, Cz)
    ms = np.asarray(rwa.mean_square(yc))
    assert np.all(ms >= 0.5 * np.abs(np.asarray(rwa.zeroth_harmonic(yc, f, tau))) ** 2 * (1 - 1e-12))


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_harmonic_model_matches_time_simulation(setup):
    """Exact simulation (wheel as an exosystem) vs the predicted steady state, open and closed loop."""
    pl, Cz, tau, K = setup["plant"], setup["Cz"], setup["tau"], setup["K"]
    wh = ithaco_e_wheel()
    ph = np.random.default_rng(0).uniform(0, 2 * np.pi, 29)
    for Kx in (jnp.zeros_like(K), K):
        t, z, zp = rwa.simulate_wheel(pl, Kx, tau, wh, 3000.0, ph, 0.03, Cz)
        scale = np.max(np.abs(zp), axis=0)
        assert np.max(np.abs(z - zp) / scale) < 1e-8
        # and without the steady start, the transient dies out to the same waveform
    t, z, zp = rwa.simulate_wheel(pl, K, tau, wh, 3000.0, ph, 1.0, Cz, steady_start=False)
    tail = t > 0.7
    scale = np.max(np.abs(zp[tail]), axis=0)
    assert np.max(np.abs(z[tail] - zp[tail]) / scale) < 1e-3


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_rms_formula_matches_simulated_rms(setup):
    """sqrt(sum_i mean_l |y_il|^2 / 2) = time RMS over the fast instants (distinct frequencies)."""
    pl, Cz, tau, K = setup["plant"], setup["Cz"], setup["tau"], setup["K"]
    w0 = ithaco_e_wheel()
    e = jnp.zeros((0,))
    sel = np.array([6, 7, 9])  # torque h = 5.2, 5.4, 5.81: every frequency distinct from the radial ones
    wh = HarmonicWheel(w0.radial_force_h, w0.radial_force_c, e, e, w0.radial_torque_h[sel], w0.radial_torque_c[sel])
    assert len(set(np.round(np.concatenate([np.asarray(wh.radial_force_h), np.asarray(wh.radial_torque_h)]), 6))) == 13
    rpm = 3000.0  # every h has two decimals: all harmonics and beats complete whole cycles in 2 s
    ph = np.random.default_rng(1).uniform(0, 2 * np.pi, 13)
    sw = rwa.sweep(pl, K, tau, wh, np.array([rpm]), Cz)
    t, z, zp, u = rwa.simulate_wheel(pl, K, tau, wh, rpm, ph, 2.0, Cz, voltages=True)
    rms_sim = np.sqrt(np.mean(z**2, axis=0))
    # actuator voltages: the sweep's RMS and its all-phases-aligned peak bound
    np.testing.assert_allclose(sw["voltage_rms"][0], np.sqrt(np.mean(u**2, axis=0)), rtol=1e-4)
    assert np.all(np.max(np.abs(u), axis=0) <= sw["voltage_peak_bound"][0] * (1 + 1e-9))
    # channels that the radial excitation does not reach (z, rz, base Fz) are round-off: skip them
    groups = (slice(0, 8), slice(8, 11), slice(11, 14), slice(14, 17))
    keep = np.concatenate([rms_sim[g] > 1e-6 * rms_sim[g].max() for g in groups])
    assert keep.sum() >= 13
    np.testing.assert_allclose(sw["rms"][0][keep], rms_sim[keep], rtol=1e-4)


def test_sweep_and_crossings(setup):
    pl, Cz, tau, K = setup["plant"], setup["Cz"], setup["tau"], setup["K"]
    wh = ithaco_e_wheel()
    rpm = np.linspace(0, 6000, 13)
    so = rwa.sweep(pl, jnp.zeros_like(K), tau, wh, rpm, Cz, chunk=64)
    sc = rwa.sweep(pl, K, tau, wh, rpm, Cz, chunk=64)
    assert so["rms"].shape == (13, 17) and so["h0_abs"].shape == (13, 29, 17)
    assert np.all(so["rms"][0] == 0.0)
    assert np.all(np.isfinite(sc["rms"]))
    # open loop: RMS from the amplitudes |H0| (LTI: no aliasing)
    np.testing.assert_allclose(so["ms"], 0.5 * so["h0_abs"] ** 2, rtol=1e-9, atol=0)
    # the same grid in one chunk or many
    so2 = rwa.sweep(pl, jnp.zeros_like(K), tau, wh, rpm, Cz, chunk=4096)
    np.testing.assert_allclose(so2["rms"], so["rms"], rtol=1e-12)
    f = np.asarray(setup["red"].omega) / (2 * np.pi)
    cr = rwa.mode_crossings(f, wh, 6000.0)
    fund = cr["fundamental"]
    assert [g["modes"] for g in fund] == [[1, 2], [3], [4], [5, 6]]
    assert fund[0]["rpm"] == pytest.approx(60 * f[0]) and fund[0]["in_range"] and not fund[2]["in_range"]
    assert all(0 <= c["rpm"] <= 6000 for c in cr["in_range"])


@pytest.mark.timeout(300)
@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_run_rwa_cli(tmp_path):
    from jaxplat.app.cli import main

    out = tmp_path / "rwa"
    rc = main(["run", "rwa", "--out", str(out), "-q", "--set", "rwa.n_rpm=25", "--set", "controller.steps=30",
               "--set", "rwa.check_seconds=0.01"])
    assert rc == 0
    assert_owned(out)  # every file is in the study's output manifest (--overwrite ownership)
    s = json.loads((out / "summary.json").read_text())
    assert len(s["rpm"]) == 25 and len(s["open_sensor_rms_v"]) == 25 and len(s["closed_sensor_rms_v"][0]) == 8
    for k in ("open_base_force_rss_n", "closed_rwa_translation_rss_m", "worst_case_speed", "crossings",
              "closed_actuator_rms_v", "closed_actuator_worst"):
        assert k in s
    assert s["time_simulation_check"]["closed"]["max_rel_error"] < 1e-8
    # rpm_min = 0: no wheel force, the attenuation is 0/0 -- null, with its reason (issue 23)
    for k, v in s["attenuation_db"].items():
        assert v[0] is None and "0 rpm" in s["undefined"][f"attenuation_db.{k}[0]"]
        assert all(x is not None for x in v[1:])
    assert json.loads((out / "run.json").read_text())["result"]["undefined"] == s["undefined"]
    assert s["worst_case_speed"]["sensor_rss_v"]["open"]["rpm"] == pytest.approx(2750.0)  # rock-mode crossing
    for png in ("waterfall.png", "waterfall_base_force.png", "campbell.png", "sweep_rms.png"):
        assert (out / png).stat().st_size > 1000


@pytest.mark.timeout(300)
@pytest.mark.slow  # two runs of the study
def test_run_rwa_with_harmonics_from_toml_equals_the_same_wheel_as_imbalance(tmp_path):
    """A wheel from TOML only: its harmonics at a reference speed give the imbalance wheel's sweep."""
    from jaxplat.app.cli import main

    omega = 2 * np.pi * 2000.0 / 60  # the amplitudes of Us = 4.8 g cm, Ud = 15.4 g cm^2 at 2000 rpm
    toml = tmp_path / "wheel.toml"
    toml.write_text(f"""[experiment]
kind = "rwa"
[rwa]
wheel = "harmonics"
rpm_min = 1000.0
rpm_max = 4000.0
n_rpm = 13
check_seconds = 0.0
[rwa.harmonics]
ratio = [1.0]
radial_force_n = [{4.8e-5 * omega**2!r}]
radial_torque_nm = [{1.54e-6 * omega**2!r}]
reference_rpm = 2000.0
""")
    common = ["-q", "--set", "controller.steps=30", "--set", "output.plots=false"]
    assert main(["run", str(toml), "--out", str(tmp_path / "h"), *common]) == 0
    assert main(["run", str(toml), "--out", str(tmp_path / "i"), *common, "--set", "rwa.wheel=imbalance",
                 "--set", "rwa.Us_gcm=4.8", "--set", "rwa.Ud_gcm2=15.4"]) == 0
    h, i = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("h", "i"))
    assert h["wheel"]["kind"] == "harmonics" and "2000 rpm" in h["wheel"]["name"]
    for k in ("open_base_force_rss_n", "closed_base_force_rss_n", "open_sensor_rss_v", "closed_rwa_translation_rss_m"):
        np.testing.assert_allclose(h[k], i[k], rtol=1e-10)
    assert h["verdict"]["line"].startswith("rwa:")


def _ctl_run_with(tmp_path, comp):
    """A directory shaped like a finished ``jaxplat run controllers`` holding ``comp`` as it runs."""
    from jaxplat.app import config as cfgmod
    from jaxplat.control.controllers import controller_arrays

    d = tmp_path / "ctl"
    d.mkdir(parents=True)
    (d / "config.json").write_text(json.dumps(cfgmod.resolved_config(cfgmod.load_config("controllers"))))
    np.savez(d / "controller.npz", **controller_arrays(comp), delay_steps_inside=np.int64(1))
    return d


def test_run_rwa_from_a_run_sweeps_its_loop_on_the_every_mode_plant(tmp_path):
    """``jaxplat run rwa --from RUN``: the run's compensator (a delayed DVF here) on its every-mode evaluation
    plant under the wheel, equal to the library's loop sweep of the same loop; the open loop is the plant's."""
    import jax

    from jaxplat.app.cli import main
    from jaxplat.control.compensator import delay_compensator
    from jaxplat.control.controllers import dvf_compensator
    from jaxplat.design import paper_design
    from jaxplat.plant.disturbance import harmonic_wheel
    from jaxplat.plant.evalplant import realistic_design
    from jaxplat.realistic import realistic_loop, realistic_plant

    jax.config.update("jax_enable_x64", True)
    tau, N = 1.27e-4, 4
    args = ["-q", "--set", "rwa.wheel=harmonics", "--set", "rwa.harmonics.ratio=[1.0, 2.5]",
            "--set", "rwa.harmonics.radial_force_n=[0.5, 0.1]", "--set", "rwa.harmonics.radial_torque_nm=0.02",
            "--set", "rwa.rpm_min=1000.0", "--set", "rwa.rpm_max=4000.0", "--set", "rwa.n_rpm=7",
            "--set", "output.plots=false"]
    # a gain the every-mode loop does not hold (the delay and the bimorph layout): said, no closed-loop sweep
    bad = _ctl_run_with(tmp_path / "bad", delay_compensator(dvf_compensator(0.5, tau, N), 1))
    assert main(["run", "rwa", "--from", str(bad), "--out", str(tmp_path / "bad_rwa"), *args]) == 0
    s = json.loads((tmp_path / "bad_rwa" / "summary.json").read_text())
    assert s["closed_loop_spectral_radius"] > 1 and "closed_base_force_rss_n" not in s
    assert "UNSTABLE" in s["verdict"]["line"] and s["verdict"]["ok"] is False
    running = delay_compensator(dvf_compensator(0.08, tau, N), 1)
    src = _ctl_run_with(tmp_path, running)
    out = tmp_path / "rwa"
    assert main(["run", "rwa", "--from", str(src), "--out", str(out), *args]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["plant"] == "evaluation" and s["from_run"] == str(src) and s["controller"]["delay_steps_inside"] == 1
    assert s["verdict"]["stable_evaluation_plant"] is True and s["closed_loop_spectral_radius"] < 1
    # the library on the same loop: the controllers run's evaluation (every mode, 0.5 %, AA 2 kHz, delay 1 inside)
    d = realistic_design(dataclasses.replace(paper_design(), piezo=dataclasses.replace(
        paper_design().piezo, layout="bimorph_differential")), 0.005)
    loop = realistic_loop(d, tau=tau, N=N, W=np.eye(3), f_max_hz=np.inf, delay_steps=0)
    rp = realistic_plant(d, loop, inputs="wheel")
    wheel = harmonic_wheel([1.0, 2.5], [0.5, 0.1], 0.0, 0.02, 3000.0)
    rpm = np.linspace(1000.0, 4000.0, 7)
    ref_c = rwa.loop_sweep(rp.ev, rp.fs, running, wheel, rpm)
    ref_o = rwa.loop_sweep(rp.ev, rp.fs, dvf_compensator(0.0, tau, N), wheel, rpm)
    np.testing.assert_allclose(s["closed_base_force_rss_n"], rwa.rss(ref_c["rms"], slice(11, 14)), rtol=1e-9)
    np.testing.assert_allclose(s["open_base_force_rss_n"], rwa.rss(ref_o["rms"], slice(11, 14)), rtol=1e-9)
    np.testing.assert_allclose(s["closed_actuator_rms_v"], ref_c["voltage_rms"], rtol=1e-9)
    assert s["output_labels"][11:14] == ["base_fx", "base_fy", "base_fz"]


@pytest.mark.parametrize("argv, needle", [
    (["run", "paper", "--from", "X"], "--from: only for montecarlo and rwa experiments (this one is 'paper')"),
    (["run", "rwa", "--from", "/nonexistent/run"], "rwa.from_run = '/nonexistent/run': no config.json there"),
])
def test_rwa_from_refusals_are_one_line(tmp_path, capsys, argv, needle):
    from jaxplat.app.cli import main

    rc = main(argv + ["--out", str(tmp_path / "o"), "-q"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and needle in err[0], err
