"""Co-design through the synthesis: ``robust.controller = "h2"`` (jaxplat.optim.robust).

Oracles: the nominal loop built through the package's other path (the modal-form plant,
:func:`jaxplat.plant.evalplant.evaluation_plant`, concrete squarings) with a compensator
synthesised on that plant, Richardson-extrapolated finite differences through the two
Riccati solutions, and the samples a run wrote.
"""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplat.app.studies.robust import robust_problem_from_config
from jaxplat.design import paper_design
from jaxplat.optim import init_params, to_design
from jaxplat.optim.robust import (
    H2_REF,
    ROBUST_CONSTRAINTS,
    h2_compensator,
    h2_theta,
    h2_values,
    h2_weights,
    robust_evaluate,
    sample_evaluate,
)
from jaxplat.plant.scatter import Scatter

DEFAULTS = {"experiment": {"kind": "robust"}, "launch": {"lock": False}}  # the launch stresses in the tests


def test_h2_parameters_round_trip_and_theta_zero_is_the_reference():
    v = h2_values(h2_theta(1e-2, 0.5, 10.0, 400.0))
    for k, x in dict(r=1e-2, noise=0.5, input_noise=10.0, rolloff_hz=400.0).items():
        assert float(v[k]) == pytest.approx(x, rel=1e-14)
    assert np.all(np.asarray(h2_theta()) == 0.0)
    w = h2_weights(h2_theta())
    assert float(w.r) == pytest.approx(H2_REF["r"], rel=1e-14) and float(w.sensors) == 0.0
    # the new margin constraints sit between the 2x decay rate and the full-plant guard
    i = ROBUST_CONSTRAINTS.index("decay_rate_2x")
    assert ROBUST_CONSTRAINTS[i + 1:i + 3] == ("decay_rate_half", "decay_rate_extra_delay")


def test_an_unknown_controller_is_one_line_and_exit_2(tmp_path, capsys):
    from jaxplat.app.cli import main

    rc = main(["run", "robust", "--out", str(tmp_path / "o"), "--set", 'robust.controller="lqg"', "-q"])
    err = capsys.readouterr().err
    assert rc == 2 and "robust.controller" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


@pytest.fixture(scope="module")
def h2_nominal():
    # 3 kHz objective plant: the loop of the default problem with fewer modes (faster)
    prob, lim = robust_problem_from_config(DEFAULTS, base=paper_design(), samples=1,
                                           scatter=Scatter().scaled(0.0), f_obj_hz=3000.0, controller="h2")
    params = init_params(prob.base, h2_theta(dtype=jnp.float64), split=True, gain_scale=1.0)
    return prob, lim, params


@pytest.mark.slow  # ~3 min: the synthesis and the loop compiled twice
def test_h2_one_sample_without_scatter_is_the_nominal_objective(h2_nominal):
    from jaxplat.control.compensator import delay_compensator
    from jaxplat.control.loop import loop_response, sample_fast
    from jaxplat.control.synthesis import lqg_compensator
    from jaxplat.plant.evalplant import evaluation_plant
    from jaxplat.plant.statespace import reduced_plant

    prob, lim, params = h2_nominal
    J, g, aux = jax.jit(robust_evaluate)(params, prob, lim)
    d = to_design(params, prob.base)
    lp = prob.loop
    # the other path: the modal-form plant, concrete squarings, and the synthesis run on it
    ev = evaluation_plant(d, n_modes=lp.n_modes, aa_order=lp.aa_order, aa_cut_hz=lp.aa_cut_hz,
                          full=reduced_plant(d, f_max_hz=np.inf))
    fs = sample_fast(ev, lp.tau, lp.N, lp.W, f_band=lp.f_band)
    z_open = jnp.concatenate([prob.ref["sensors"], prob.ref["rwa"], prob.ref["base"]])
    comp = lqg_compensator(fs, h2_weights(params.gains), z_open, prob.ref["y"], N=lp.N, delay=lp.delay_steps)
    res = loop_response(fs, delay_compensator(comp, lp.delay_steps))
    z = np.asarray(res.z_rms)
    J_ref = np.mean((z[11:14] / np.asarray(prob.ref["base"])) ** 2)
    assert bool(res.stable) and np.all(np.isfinite(np.asarray(g)))
    np.testing.assert_allclose(float(J), J_ref, rtol=1e-7)
    np.testing.assert_allclose(np.asarray(aux["z_rms"])[0], z, rtol=1e-7)
    # the objective's compensator is the nominal platform's synthesis, evaluated on the sample
    c_nom = h2_compensator(params.gains, d, prob)
    J1, g1, _ = jax.jit(sample_evaluate)(d, c_nom, prob, lim)
    # two compiled programs: the synthesis' round-off differs between them (the control
    # Riccati solution carries ~1e-9 relative noise; measured 3.2e-10 on J)
    assert float(J1) == pytest.approx(float(J), rel=1e-8)
    np.testing.assert_allclose(np.asarray(g1), np.asarray(g)[:12], rtol=1e-7, atol=1e-9)


@pytest.mark.slow  # ~5 min: the reverse-mode Jacobian through the Riccati solutions and 4 x 22 evaluations
def test_h2_gradient_through_the_synthesis_matches_finite_differences(h2_nominal):
    from jaxplat.optim.robust_check import gradient_check

    prob, lim, params = h2_nominal
    rep = gradient_check(params, prob, lim)
    assert rep["n_entries"] == 22  # 17 structural + 1 split + 4 H2 weights (symmetric mode)
    per = rep["per_output"]
    # the structural outputs do not see the synthesis: the PPF path's accuracy
    for k in ("static_deflection", "beam_stress", "pzt_layer_stress", "platform_mass", "first_frequency"):
        assert per[k] <= 1e-7, (k, per)
    # through the Riccati solutions: measured 2.7e-6 (objective) and 2.0e-5 (decay rate at
    # 2x) on this problem with r_command = 1 (1.8e-4 / 1.4e-3 with 1e-3); the 1e-5
    # is missed on the decay rates (docs/robust.md, section 4)
    assert per["log_objective"] <= 1e-5, per
    assert rep["max_rel_error"] <= 1e-4, per


@pytest.mark.slow  # ~6 min: a short co-design run through the CLI
def test_h2_study_reports_margins_and_the_lqr_bound_and_never_a_violated_constraint(tmp_path):
    from test_robust import summary_consistent_with_samples

    from jaxplat.app.cli import main
    from jaxplat.app.studies.robust import load_run

    out = tmp_path / "h2"
    rc = main(["run", "robust", "--out", str(out), "--set", 'robust.controller="h2"', "--set", "robust.steps=2",
               "--set", "robust.outer=1", "--set", "robust.samples=1", "--set", "robust.validation_samples=3",
               "--set", "robust.full_plant_samples=1", "--set", "robust.convergence_samples=1",
               "--set", "robust.gradient_check=false", "--set", "output.plots=false",
               "--set", "robust.f_obj_hz=3000", "-q"])
    assert rc == 0
    s = summary_consistent_with_samples(out)
    assert {"decay_rate_half", "decay_rate_extra_delay"} <= set(s["montecarlo"]["constraints"])
    assert s["controller"] == "h2" and s["controller_final"]["kind"] == "h2"
    fin = s["authority"]["final"]
    assert 0.0 <= fin["gain_margin"] <= 2.0
    if "lqr_bound_at_same_voltage" in fin:  # a stable final loop: the bound at its own voltage
        b = fin["lqr_bound_at_same_voltage"]
        assert b["voltage_3sigma_v"] == pytest.approx(fin["voltage_3sigma_v"], rel=0.02)
        # no causal controller beats the full-state bound of its plant at the same voltage
        assert b["base_force_attenuation_db"] >= fin["base_force_attenuation_db"] - 0.05
    # the exported controller is the one a flight unit runs: the delay inside, Dc = 0
    c = np.load(out / "controller.npz")
    assert np.all(np.asarray(c["Dc"]) == 0.0)
    # the run loads back with its H2 weights
    prob2, _lim2, _d2, theta2 = load_run(out)
    assert prob2.controller == "h2"
    v = h2_values(theta2)
    for k in ("r", "noise", "input_noise", "rolloff_hz"):
        assert float(v[k]) == pytest.approx(s["controller_final"][k], rel=1e-12)
    assert prob2.samples == 1
    # montecarlo --from reads the run: its optimised design and the controller as it runs
    from jaxplat.app.studies.common import load_run_controller

    src = load_run_controller(out)
    assert src["delay_inside"] == prob2.loop.delay_steps
    np.testing.assert_array_equal(np.asarray(src["comp"].Ac), np.asarray(c["Ac"]))
    assert src["design"].piezo.layout == prob2.base.piezo.layout
    assert float(np.asarray(src["design"].piezo.split)) == pytest.approx(s["split_final"], rel=1e-12)
