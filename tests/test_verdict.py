"""The verdict: the first key of every summary.json and the CLI's last line (issue: verdicts first)."""

import json
import sys
import types

import pytest

from jaxplat.app.studies.verdict import verdict, with_verdict


def _paper(stable_eval=True, v=30.0):
    return {"attenuation_db": [21.3, 22.0], "max_voltage_v": v, "closed_loop_stable": True,
            "voltage_limited": {"voltage_limit_v": 50.0},
            "realistic": {"paper_weights": {"evaluation_plant": {"stable": stable_eval, "spectral_radius": 943.0 if not
                                                                 stable_eval else 0.9995}}}}


def test_paper_verdict_names_an_unstable_evaluation_plant_and_a_voltage_over_the_limit():
    good = verdict("paper", _paper())
    assert good["ok"] and good["attenuation_db"] == 21.3 and good["within_voltage_limit"]
    assert "stable on the every-mode evaluation plant" in good["line"]
    bad = verdict("paper", _paper(stable_eval=False, v=78.0))
    assert not bad["ok"] and bad["stable_evaluation_plant"] is False and bad["within_voltage_limit"] is False
    assert "UNSTABLE on the every-mode evaluation plant" in bad["line"] and "> 50 V LIMIT" in bad["line"]
    assert bad["spectral_radius_evaluation_plant"] == 943.0


def test_optimize_verdict_carries_the_mode_count_of_each_stability_check():
    s = {"objective_name": "base", "n_modes_design_model": 14,
         "final": {"reduced": {"base_force_attenuation_db_own": [2.4, 2.5, 4.0]}},
         "constraints": {"actuator_voltage_3sigma": {"value": 12.0, "limit": 50.0},
                         "closed_loop_stable": {"satisfied": True}},
         "stability_by_truncation": {"final": {"spectral_radius_by_truncation": {"6": 0.99, "26": 3.49}}},
         "targets": {"constraints_satisfied": True}}
    v = verdict("optimize", s)
    assert v["stable_design_model_14_modes"] is True and v["stable_26_modes"] is False and not v["ok"]
    assert "UNSTABLE on the 26 modes" in v["line"] and v["stable_evaluation_plant"] is None
    assert v["attenuation_db"] == 2.4 and v["reference"] == "own open loop"


def test_missing_entries_give_a_verdict_that_is_not_ok_and_never_raise():
    for kind in ("paper", "optimize", "robust", "controllers", "montecarlo", "rwa"):
        v = verdict(kind, {})
        assert v["ok"] is False and v["attenuation_db"] is None and "n/a" in v["line"], kind


def test_with_verdict_puts_it_first_and_replaces_an_old_one():
    s = with_verdict("paper", {"verdict": "stale", **_paper()})
    assert list(s)[0] == "verdict" and s["verdict"]["ok"] and list(s).count("verdict") == 1
    json.dumps(s, allow_nan=False)  # plain JSON


@pytest.mark.parametrize("ok", [True, False])
def test_the_cli_prints_the_verdict_last(capsys, tmp_path, monkeypatch, ok):
    from jaxplat.app.cli import main

    monkeypatch.setenv("JAXPLAT_NO_GIT", "1")

    def runner(cfg, out_dir, quiet=False):
        return with_verdict("paper", _paper(stable_eval=ok))

    fake = types.ModuleType("jaxplat.app.studies.paper")
    fake.run = runner
    monkeypatch.setitem(sys.modules, "jaxplat.app.studies.paper", fake)
    assert main(["run", "paper", "--out", str(tmp_path / "r")]) == 0
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert "verdict: paper: sensors, worst of 8 21.3 dB" in last
    assert last.startswith("jaxplat: warning: verdict:") is (not ok), last
