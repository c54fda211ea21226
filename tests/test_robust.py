"""The robust joint problem (jaxplat.optim.robust, robust_check) and its study.

Oracles: the nominal realistic loop built through the package's other path
(:func:`jaxplat.plant.evalplant.evaluation_plant` on the modal-form plant, concrete squarings),
Richardson-extrapolated finite differences, a brute-force NumPy clearance, and the
samples a run wrote (the report must never call a violated constraint satisfied).
"""

import dataclasses
import json
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxplat.app.studies.robust import robust_problem_from_config
from jaxplat.control.compensator import delay_compensator
from jaxplat.control.loop import loop_response, sample_fast
from jaxplat.design import paper_design
from jaxplat.optim import init_params, to_design
from jaxplat.optim.robust import (
    controller_of,
    cvar,
    ppf_theta,
    robust_evaluate,
)
from jaxplat.plant.evalplant import evaluation_plant
from jaxplat.plant.scatter import Scatter
from jaxplat.plant.statespace import reduced_plant
from jaxplat.structure.clearance import beam_clearance, clearance_points

#: Every default of ``jaxplat run robust`` (the schema's).
ROBUST_DEFAULTS = {"experiment": {"kind": "robust"}, "launch": {"lock": False}}  # the launch stresses in the tests


@pytest.fixture(scope="module")
def nominal():
    prob, lim = robust_problem_from_config(ROBUST_DEFAULTS, base=paper_design(), samples=1, risk="cvar",
                                           scatter=Scatter().scaled(0.0), f_obj_hz=8000.0)
    params = init_params(prob.base, ppf_theta(dtype=jnp.float64), split=True, gain_scale=1.0)
    return prob, lim, params


@pytest.mark.slow  # ~3 min: two compilations of the realistic loop
def test_one_sample_without_scatter_is_the_nominal_objective(nominal):
    prob, lim, params = nominal
    J, g, aux = jax.jit(robust_evaluate)(params, prob, lim)
    # the same loop through the other builders: modal-form plant, concrete squarings
    d = to_design(params, prob.base)  # the start sits 0.1 % of each box inside (init_params)
    lp = prob.loop
    ev = evaluation_plant(d, n_modes=lp.n_modes, aa_order=lp.aa_order, aa_cut_hz=lp.aa_cut_hz,
                          full=reduced_plant(d, f_max_hz=np.inf))
    fs = sample_fast(ev, lp.tau, lp.N, lp.W, f_band=lp.f_band)
    res = loop_response(fs, delay_compensator(controller_of(params.gains, prob), lp.delay_steps))
    z = np.asarray(res.z_rms)
    J_ref = np.mean((z[11:14] / np.asarray(prob.ref["base"])) ** 2)
    assert bool(res.stable)
    np.testing.assert_allclose(float(J), J_ref, rtol=1e-8)
    np.testing.assert_allclose(np.asarray(aux["z_rms"])[0], z, rtol=1e-8)
    assert np.all(np.isfinite(np.asarray(g)))
    # CVaR of one sample is that sample: the mean gives the same objective
    J_mean, _, _ = jax.jit(robust_evaluate)(params, dataclasses.replace(prob, risk="mean"), lim)
    assert float(J_mean) == pytest.approx(float(J), rel=1e-14)


@pytest.mark.slow  # ~4 min: the reverse-mode Jacobian and 96 loop evaluations
def test_robust_gradient_matches_finite_differences(nominal):
    # with the old step h = 1e-4 the decay-rate outputs missed by 5.0e-5 (the differences'
    # round-off noise, proportional to 1/h), with h = 1e-2 the clearance by 1.7e-3
    # (truncation); h = 1e-3 measured 5.8e-6 at worst (robust_check.gradient_check)
    from jaxplat.optim.robust_check import gradient_check

    prob, lim, params = nominal
    rep = gradient_check(params, prob, lim)
    assert rep["n_entries"] == 24  # 17 structural + 1 split + 6 PPF parameters (symmetric mode)
    assert rep["max_rel_error"] <= 1e-5, rep["per_output"]


@given(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=1, max_size=40),
       st.floats(0.0, 0.99))
@settings(max_examples=60, deadline=None)
def test_cvar_lies_between_mean_and_max_and_grows_with_alpha(xs, alpha):
    x = jnp.asarray(xs, dtype=jnp.float64)
    c = float(cvar(x, alpha))
    assert float(jnp.mean(x)) - 1e-9 * (1 + abs(c)) <= c <= float(jnp.max(x)) + 1e-9 * (1 + abs(c))
    assert float(cvar(x, 0.0)) == pytest.approx(float(jnp.mean(x)), rel=1e-12, abs=1e-9)
    assert float(cvar(x, min(alpha + 0.005, 0.995))) >= c - 1e-9 * (1 + abs(c))


def test_cvar_of_the_worst_tenth_by_hand():
    x = jnp.arange(20.0)  # worst 10 %: 19 and 18
    assert float(cvar(x, 0.9)) == pytest.approx(18.5)
    # 16 samples at alpha = 0.9: 1.6 samples, the second worst with weight 0.6
    x = jnp.arange(16.0)
    assert float(cvar(x, 0.9)) == pytest.approx((15 + 0.6 * 14) / 1.6)


def _segment_distance(p0, p1, q0, q1, n=101):
    # brute force of the centre-line distance between two segments: a 101 x 101 grid of
    # parameter pairs, then a 101 x 101 grid over +-2 cells around its best pair (the
    # squared distance is convex in the parameters, so the minimum lies there): a final
    # spacing of 4/100 of a coarse cell, 0.01 mm on a 29 mm segment
    def dist(ta, tb):
        a = p0[None, :] + (p1 - p0)[None, :] * ta[:, None]
        b = q0[None, :] + (q1 - q0)[None, :] * tb[:, None]
        d2 = np.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=-1)
        i, j = np.unravel_index(np.argmin(d2), d2.shape)
        return d2[i, j], ta[i], tb[j]

    t = np.linspace(0, 1, n)
    _, ti, tj = dist(t, t)
    h = 2.0 / (n - 1)
    d2, _, _ = dist(np.linspace(max(ti - h, 0), min(ti + h, 1), n), np.linspace(max(tj - h, 0), min(tj + h, 1), n))
    return float(np.sqrt(d2))


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (7 s on the 2-core machine)
def test_clearance_against_brute_force_segments():
    d = paper_design()
    c = float(beam_clearance(d, n=65))
    pts, r = clearance_points(d, n=2)  # segment end points
    pts, r = np.asarray(pts).reshape(4, 5, 2, 3), np.asarray(r).reshape(4, 5, 2)[:, :, 0]
    best = np.inf
    for k in range(4):
        for l in range(k + 1, 4):
            for i in range(5):
                for j in range(5):
                    dd = _segment_distance(pts[k, i, 0], pts[k, i, 1], pts[l, j, 0], pts[l, j, 1])
                    best = min(best, dd - r[k, i] - r[l, j])
    # the 65-point sampling over-estimates the true distance by at most half a spacing
    # (29 mm / 64 / 2 = 0.23 mm) and the soft minimum under-estimates it by < 0.1 mm; the
    # brute force is exact to the 0.01 mm of its refined grid
    assert best - 1e-4 <= c <= best + 3e-4
    # a fold angle that swings the beams into each other makes it negative
    g = dataclasses.replace(d.geometry, fold_angle=d.geometry.fold_angle * 0 + 2.6,
                            horizontal_lengths=d.geometry.horizontal_lengths * 0 + 0.07)
    assert float(beam_clearance(dataclasses.replace(d, geometry=g))) < c


@pytest.mark.slow
@pytest.mark.timeout(900)  # two subprocesses, each ~60 s (measured under load); 4 devices hung before the fallback
def test_validation_statistics_identical_on_1_and_4_devices(tmp_path):
    script = textwrap.dedent("""
        import json, os, sys
        os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=" + sys.argv[1]
        from jaxplat.runtime import xla as xla_runtime; xla_runtime.configure()
        import jax, jax.numpy as jnp, numpy as np
        jax.config.update("jax_enable_x64", True)
        from jaxplat.design import paper_design
        from jaxplat.optim import init_params, to_design
        from jaxplat.optim.problem import paper_sampling
        from jaxplat.app.studies.robust import robust_problem_from_config
        from jaxplat.optim.robust import ppf_theta
        from jaxplat.optim.robust_check import validate, statistics
        d = paper_design(); tau, N, W = paper_sampling(d)
        prob, lim = robust_problem_from_config({"experiment": {"kind": "robust"}}, base=d, samples=2,
                                               f_obj_hz=5000.0)
        p = init_params(prob.base, ppf_theta(), split=True, gain_scale=1.0)
        s, t = validate(p, prob, lim, 8, chunk=2)
        print(json.dumps(dict(devices=t["devices"], strategy=t["strategy"], z=np.asarray(s["z_rms"]).tolist(),
                              stats=statistics(s, lim, prob.ref))))
    """)
    out = {}
    for nd in (1, 4):
        r = subprocess.run([sys.executable, "-c", script, str(nd)], capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, r.stderr[-2000:]
        out[nd] = json.loads(r.stdout.strip().splitlines()[-1])
    assert out[1]["devices"] == 1 and out[4]["devices"] == 4
    # one device: the configured one-thread pool runs vmap; four devices get a pool of four
    # threads, where vmap's batched LAPACK calls hung (measured): run_batched falls back to map
    assert out[1]["strategy"] == "vmap" and out[4]["strategy"] == "map"
    np.testing.assert_allclose(np.asarray(out[4]["z"]), np.asarray(out[1]["z"]), rtol=1e-9)
    s1, s4 = out[1]["stats"], out[4]["stats"]
    for k in ("stable_fraction", "stable_2x_fraction", "all_constraints_fraction"):
        assert s1[k] == s4[k]
    for name, q in s1.get("quantiles", {}).items():
        for p_, v in q.items():
            assert s4["quantiles"][name][p_] == pytest.approx(v, rel=1e-9)


def summary_consistent_with_samples(out) -> dict:
    """A finished robust run's ``summary.json``, after checking that its constraint report
    (satisfied, satisfied fraction) is what its own ``samples.npz`` says."""
    s = json.loads((out / "summary.json").read_text())
    smp = np.load(out / "samples.npz")
    for name, c in s["montecarlo"]["constraints"].items():
        v = np.asarray(smp[name], dtype=float)
        ok = v >= c["limit"] if c["kind"] == "min" else v <= c["limit"]
        assert c["satisfied"] == bool(np.all(ok)), name
        assert c["satisfied_fraction"] == pytest.approx(float(np.mean(ok)))
    return s


@pytest.mark.slow
def test_robust_study_never_reports_a_violated_constraint_as_satisfied(tmp_path):
    from jaxplat.app.cli import main

    out = tmp_path / "rb"
    rc = main(["run", "robust", "--out", str(out), "--set", "robust.steps=4", "--set", "robust.outer=2",
               "--set", "robust.samples=2", "--set", "robust.validation_samples=4",
               "--set", "robust.full_plant_samples=1", "--set", "robust.convergence_samples=2",
               "--set", "robust.gradient_check=false", "--set", "robust.chunk=2", "--set", "output.plots=false",
               "--set", "robust.f_obj_hz=5000", "--set", "robust.convergence_check=false",
               "--set", "robust.authority_report=false"])
    assert rc == 0
    s = summary_consistent_with_samples(out)
    # the fixed phases switched off: their keys stay, null, and their timings are absent
    assert s["convergence"] is None and s["authority"] is None and s["objective_final"] is None
    assert s["targets"]["converged"] is None and s["targets"]["gap_to_lqr_bound_db"] is None
    assert "convergence_check_s" not in s["timings"] and "authority_s" not in s["timings"]
    # whatever four steps reach, the target flag must agree with the samples
    assert not s["targets"]["at_least_99pct_feasible_and_2x_stable"] or s["montecarlo"]["all_constraints_fraction"] >= 0.99
    for f in ("design.json", "model.json", "plant_eval.npz", "controller.npz", "samples.npz", "history.json"):
        assert (out / f).exists(), f
    for k in ("objective_initial", "objective_final", "attenuation_db_initial", "attenuation_db_final",
              "rwa_attenuation_db", "base_force_attenuation_db", "constraints", "gradient_check", "montecarlo"):
        assert k in s, k
    # the run can be loaded back: its problem, final design and PPF parameters
    from jaxplat.app.studies.robust import load_run
    from jaxplat.optim.robust import ppf_values

    prob2, lim2, d2, theta2 = load_run(out)
    assert prob2.loop.n_modes == s["n_modes_objective_plant"] and prob2.samples == 2
    g, f, z = (np.asarray(x) for x in ppf_values(theta2, prob2.groups))
    c = s["controller_final"]
    np.testing.assert_allclose(g, c["gain"], rtol=1e-12)
    np.testing.assert_allclose(f, c["f_hz"], rtol=1e-12)
    np.testing.assert_allclose(z, c["zeta"], rtol=1e-12)
    assert float(np.asarray(d2.piezo.split)) == pytest.approx(s["split_final"], rel=1e-12)
    # launch.lock = "auto" is a locked launch for the co-design; a run written before the key
    # existed (no "launch" section in its config.json) flew unlocked and is read back so
    assert s["launch"] == dict(lock=True, load_factor_g=20.0, force_on_flexures_n=0.0)
    assert float(prob2.load) == 0.0
    import json

    cfg = json.loads((out / "config.json").read_text())
    assert cfg.pop("launch") == {"lock": "auto"}
    (out / "config.json").write_text(json.dumps(cfg))
    prob3 = load_run(out)[0]
    assert float(prob3.load) == pytest.approx(10.0 * 20.0 * 9.80665, rel=1e-12)


def test_one_mapping_from_the_configuration_covers_every_setting_of_the_problem():
    import inspect

    from jaxplat.app.config import schema_for
    from jaxplat.app.studies.robust import PROBLEM_KEYS
    from jaxplat.optim.robust import make_robust_problem

    sig = inspect.signature(make_robust_problem).parameters
    required = {k for k, p in sig.items() if p.kind is p.KEYWORD_ONLY and p.default is p.empty}
    derived = {"tau", "N", "W", "scatter", "groups", "launch_lock"}
    # every setting without a library default comes from the configuration, once
    assert required == set(PROBLEM_KEYS) | derived
    assert not set(PROBLEM_KEYS) & derived
    schema = schema_for("robust")
    assert all(key in schema for key in PROBLEM_KEYS.values()), [k for k in PROBLEM_KEYS.values() if k not in schema]
    # the problem holds the realistic loop, not a copy of its settings
    from jaxplat.optim.robust import RobustProblem
    from jaxplat.realistic import RealisticLoop

    names = {f.name for f in dataclasses.fields(RobustProblem)}
    assert "loop" in names and not names & {f.name for f in dataclasses.fields(RealisticLoop)}


@pytest.mark.slow  # ~4 min: two problems' reference open loops and one evaluation
def test_the_robust_problem_can_use_the_charge_sensor():
    """The sensor setting reaches the loop the problem holds: the charge amplifier changes the
    sensor signal of the reference open loop, not the mechanics (RWA, base force)."""
    zero = Scatter().scaled(0.0)
    charge = {"experiment": {"kind": "robust"}, "robust": {"sensor": "charge"}}
    prob_q, lim = robust_problem_from_config(charge, base=paper_design(), samples=1, scatter=zero)
    prob_i, _ = robust_problem_from_config(ROBUST_DEFAULTS, base=paper_design(), samples=1, scatter=zero)
    assert (prob_q.loop.sensor, prob_i.loop.sensor) == ("charge", "current")
    for k in ("rwa", "base"):
        np.testing.assert_allclose(np.asarray(prob_q.ref[k]), np.asarray(prob_i.ref[k]), rtol=1e-9)
    assert not np.allclose(np.asarray(prob_q.ref["sensors"]), np.asarray(prob_i.ref["sensors"]), rtol=1e-2)
    # a gentle PPF gain (the default start is tuned for the rate signal): a finite objective
    params = init_params(prob_q.base, ppf_theta(g=1.0, dtype=jnp.float64), split=True, gain_scale=1.0)
    J, g, aux = jax.jit(robust_evaluate)(params, prob_q, lim)
    assert bool(aux["stable"][0]) and np.isfinite(float(J)) and np.all(np.isfinite(np.asarray(g)))
