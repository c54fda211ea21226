"""The paper experiment (jaxplat.paper, jaxplat.app.studies.paper) and the band-limited disturbance."""

import json

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl

from jaxplat.design import paper_design
from jaxplat.plant.disturbance import band_limit_filter, shaped_plant, white_noise_intensity


def test_band_limit_filter_variance_and_band():
    """White noise of intensity rms^2/(2 f_max) through the filter has variance rms^2 exactly,
    a flat pass band and a steep roll-off above f_max."""
    f = band_limit_filter(1000.0, q=1)
    A, B, C = (np.asarray(x) for x in (f.Af, f.Bf, f.Cf))
    W = white_noise_intensity(1.0, 1000.0)
    X = sl.solve_continuous_lyapunov(A, -W * B @ B.T)
    assert (C @ X @ C.T).item() == pytest.approx(1.0, rel=1e-10)

    def gain_db(fr):
        return 20 * np.log10(abs((C @ np.linalg.solve(2j * np.pi * fr * np.eye(4) - A, B)).item()))

    assert abs(gain_db(10.0)) < 1e-3 and abs(gain_db(300.0)) < 0.01
    assert gain_db(2000.0) < -24.0


def test_shaped_plant_structure(toy_plant):
    f = band_limit_filter(1000.0, q=2)
    sp = shaped_plant(toy_plant, f)
    n = toy_plant.n_states
    assert sp.A.shape == (n + 8, n + 8) and sp.E.shape == (n + 8, 2)
    np.testing.assert_array_equal(np.asarray(sp.A[:n, :n]), np.asarray(toy_plant.A))
    np.testing.assert_array_equal(np.asarray(sp.C[:, n:]), 0)
    # DC: a constant xi reaches the plant as the same constant force (unit DC gain)
    Ainv = np.linalg.solve(np.asarray(sp.A), np.asarray(sp.E))
    np.testing.assert_allclose(-np.asarray(sp.C) @ Ainv,
                               -np.asarray(toy_plant.C) @ np.linalg.solve(np.asarray(toy_plant.A),
                                                                            np.asarray(toy_plant.E)),
                               rtol=1e-9, atol=1e-15)


@pytest.fixture(scope="module")
def problem():
    from jaxplat.paper import paper_problem

    return paper_problem(paper_design())


def test_paper_problem_sampling_rule(problem):
    # 40 output samples per period of the fastest retained mode's damped frequency
    # (197.9 Hz with zeta = 12.4 %: 196.4 Hz), N = 4
    assert problem.N == 4
    wd = np.max(np.abs(np.linalg.eigvals(np.asarray(problem.plant.A)).imag))
    assert wd / (2 * np.pi) == pytest.approx(197.9 * np.sqrt(1 - 0.1243**2), rel=1e-3)
    assert problem.tau == pytest.approx(2 * np.pi / (40 * wd), rel=1e-12)
    assert problem.plant.n_states == 12
    f_full = np.asarray(problem.full.omega) / (2 * np.pi)
    assert f_full.max() < 2000.0 and problem.full.n_modes == 14
    # the output Nyquist frequency lies above every residual mode
    assert 0.5 / problem.tau > f_full.max()


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_paper_weights_design_is_stable_and_attenuates(problem):
    from jaxplat.paper import evaluate_controller, paper_pof_design

    res = paper_pof_design(problem, 1.0, steps=100)
    assert bool(res.stable)
    ev = evaluate_controller(problem, res.K)
    att = np.asarray(ev["attenuation_db"])
    # pairs related by the four-fold symmetry attenuate equally
    np.testing.assert_allclose(att[:4], att[0], atol=1e-3)
    np.testing.assert_allclose(att[4:], att[4], atol=1e-3)
    assert np.all(att > 10.0)
    assert ev["stable"]


@pytest.mark.slow
def test_run_paper_end_to_end(tmp_path):
    from jaxplat.app import config
    from jaxplat.app.studies.paper import run as run_paper

    cfg = config.apply_overrides(config.load_config("paper"), ["disturbance.duration=0.2"])
    s = run_paper(cfg, tmp_path)
    for f in ("summary.json", "plant.npz", "plant_full.npz", "controller.npz", "model.json",
              "fig7_disturbances.png", "fig8_sensors.png", "fig9_actuators.png", "frf_closed_vs_open.png",
              "transmissibility.png", "rwa_motion_frf.png"):
        assert (tmp_path / f).exists(), f
    data = json.loads((tmp_path / "summary.json").read_text())
    assert len(data["attenuation_db"]) == 8 and len(data["attenuation_db_full_order"]) == 8
    assert data["closed_loop_stable"] is True
    assert data["time_vs_covariance_db"]["max_abs_db"] < 0.5
    K = np.load(tmp_path / "controller.npz", allow_pickle=False)["K"]
    assert K.shape == (s["N"], 8, 8)
    assert jnp.isfinite(jnp.asarray(K)).all()
