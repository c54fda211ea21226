"""End to end (slow): ``jaxplat run controllers`` with the synthesis rows, its exported controller
re-read and re-analysed, and ``jaxplat run montecarlo --from`` that run."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplat.app import config as cfgmod
from jaxplat.app.studies import controllers as ctl_study
from jaxplat.app.studies import montecarlo as mc_study
from jaxplat.control.compensator import Compensator
from jaxplat.control.controllers import dvf_compensator
from jaxplat.control.loop import loop_response

jax.config.update("jax_enable_x64", True)

# the fixture runs the whole default study (16 min on the loaded 2-core machine with the structured row)
pytestmark = [pytest.mark.slow, pytest.mark.timeout(3600)]


@pytest.fixture(scope="module")
def ctl_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ctl")
    cfg = cfgmod.apply_overrides(cfgmod.load_config("controllers"), ["output.plots=false", "controllers.h2_steps=0"])
    summary = ctl_study.run(cfg, out, quiet=True)
    (out / "config.json").write_text(json.dumps(cfgmod.resolved_config(cfg)))  # what jaxplat run writes
    return out, summary


def test_rows_bound_and_strict_json(ctl_run):
    out, summary = ctl_run
    names = [r["structure"] for r in summary["rows"]]
    for want in ("LQG", "robust H2", "robust H2 (40 states)"):
        assert want in names
    json.loads((out / "summary.json").read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))
    lb = summary["lqr_bound"]["at_voltage_limit"]
    assert lb["voltage_3sigma_v"] == pytest.approx(summary["voltage_limit_v"], rel=0.01)
    rows = {r["structure"]: r["evaluation_plant"] for r in summary["rows"]}
    # no causal controller beats the full-state bound at its own voltage
    for name in ("LQG", "robust H2"):
        m = rows[name]
        if "base_force_attenuation_db" in m and m["voltage_3sigma_v"] <= summary["voltage_limit_v"]:
            assert m["base_force_attenuation_db"] <= lb["base_force_attenuation_db"] + 1e-6
    # the textbook LQG has no margin; the robust design is stable on [0.5, 2] and with an extra delay
    assert rows["LQG"]["gain_margin"] < 2.0
    assert rows["robust H2"]["margins"]["stable_all"]
    assert rows["robust H2"]["base_force_attenuation_db"] > rows["PPF 200 Hz"]["base_force_attenuation_db"]
    red = [r for r in summary["synthesis"]["reduction"] if "base_force_attenuation_db" in r]
    assert {r["order"] for r in red} >= {30, 40}


def test_structured_row(ctl_run):
    """The structured row: designed on the model set (every mode by default), judged on every mode, robust as required,
    and reported beside the LQR bound at its own voltage and its disk margin."""
    out, summary = ctl_run
    rows = {r["structure"]: r["evaluation_plant"] for r in summary["rows"]}
    name = next(n for n in rows if n.startswith("structured robust"))
    m, rep = rows[name], summary["structured"]
    assert m["margins"]["stable_all"] and m["margins"]["decay_rate_min"] >= 1.5
    assert m["voltage_3sigma_v"] <= summary["voltage_limit_v"]
    # the start is the 40-state robust H2: the refinement must not lose attenuation
    assert m["base_force_attenuation_db"] >= rows["robust H2 (40 states)"]["base_force_attenuation_db"] - 1e-6
    assert m["base_force_attenuation_db"] <= rep["lqr_bound_at_voltage"]["base_force_attenuation_db"] + 1e-6
    assert 0 < rep["disk_margin_input"]["alpha"] < 2 and rep["design_model_modes"] <= rep["evaluation_plant_modes"]
    # as robust as the start and at least as good by the synthesis score: it is the run's export
    # (the ranking counts states as they run, the delay register included, for every row)
    from jaxplat.app.studies.synthesis import synthesis_score

    v = summary["voltage_limit_v"]
    if synthesis_score(m, v) > synthesis_score(rows["robust H2 (40 states)"], v):
        assert summary["best_structure"] == name


def test_exported_controller_reanalysed(ctl_run):
    """controller.npz, re-read: Dc = 0 (the delay inside) and the same statistics as the summary's row, on the
    evaluation plant rebuilt from config.json and sampled at the file's own tau and N.  (Rebuilt at the tau the
    sampling rule picks for the modal-damping design instead, 1.2633e-4 s against the run's 1.2731e-4 s, the
    same file gave 9.8025 dB against its row's 9.7926 dB: the 2026-12-19 discrepancy, which was the check's.)"""
    out, summary = ctl_run
    with np.load(out / "controller.npz") as z:
        comp = Compensator(Ac=jnp.asarray(z["Ac"]), Bc=jnp.asarray(z["Bc"]), Cc=jnp.asarray(z["Cc"]),
                           Dc=jnp.asarray(z["Dc"]), tau=jnp.asarray(float(z["tau"])))
        assert int(z["delay_steps_inside"]) == summary["delay_steps"]
    assert np.all(np.asarray(comp.Dc) == 0)
    top = {r["structure"]: r for r in summary["rows"]}[summary["best_structure"]]["evaluation_plant"]
    # rebuild the evaluation plant as the study does and analyse the file's compensator on it
    from jaxplat.app.studies.common import problem_from_config
    from jaxplat.control.loop import sample_fast
    from jaxplat.plant.evalplant import evaluation_plant, realistic_design
    from jaxplat.plant.statespace import reduced_plant

    cfg = cfgmod.load_config(str(out / "config.json"))
    d = cfgmod.design_from_config(cfg)
    d = realistic_design(d, 0.005, layout=cfgmod.get(cfg, "controllers.layout"))
    _, prob = problem_from_config(cfg, d)  # the disturbance (its intensity does not depend on the damping)
    tau, N = float(comp.tau), int(comp.Ac.shape[0])  # the file's sampling
    ev = evaluation_plant(d, aa_order=2, aa_cut_hz=2000.0, full=reduced_plant(d, f_max_hz=np.inf))
    fs = sample_fast(ev, tau, N, prob.W)
    # the open loop is the plant alone: the robust compensator has unstable poles of its own
    op = loop_response(fs, dvf_compensator(0.0, tau, N))
    r = loop_response(fs, comp)
    att = 20 * np.log10(np.asarray(op.z_rms) / np.asarray(r.z_rms))
    assert att[11:14].min() == pytest.approx(top["base_force_attenuation_db"], abs=1e-6)
    assert float(np.max(r.u_peak)) == pytest.approx(top["voltage_3sigma_v"], rel=1e-6)


def test_montecarlo_from_run(ctl_run, tmp_path):
    out, summary = ctl_run
    cfg = cfgmod.apply_overrides(cfgmod.load_config("montecarlo"),
                                 ["output.plots=false", "montecarlo.samples=8", "montecarlo.progress=false",
                                  "montecarlo.from_run=" + json.dumps(str(out))])
    s = mc_study.run(cfg, tmp_path, quiet=True)
    rs = s["realistic"]
    assert s["from_run"] == str(out)
    assert rs["samples"] == 8
    # measured over 1024 platforms: 99.9 % stable at 1x, 72.9 % at 2x (docs/synthesis.md)
    assert rs["stable_fraction"] >= 7 / 8
    assert 0.0 <= rs["stable_2x_fraction"] <= 1.0 and len(rs["stable_2x_fraction_ci95"]) == 2
    assert rs["base_attenuation_db_quantiles"] is not None
    nom = s["nominal"]["evaluation_plant"]
    top = {r["structure"]: r for r in summary["rows"]}[summary["best_structure"]]["evaluation_plant"]
    # the nominal platform with every mode is the run's own evaluation plant
    assert nom["base_attenuation_db_min"] == pytest.approx(top["base_force_attenuation_db"], abs=0.05)
