"""The command line, run in-process through ``jaxplat.app.cli.main``."""

import json
import sys
import types

import numpy as np
import pytest

from jaxplat.app.cli import main
from jaxplat.structure.modal import PAPER_TABLE3_EQUATION


def _run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def _one_error_line(err):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("jaxplat: error: "), err
    assert "Traceback" not in err
    return lines[0]


def test_modal_json(capsys):
    rc, out, err = _run(capsys, "modal", "--json")
    assert rc == 0, err
    d = json.loads(out)
    assert d["n_dof"] == 102
    assert len(d["frequencies_hz"]) == 6
    np.testing.assert_allclose(d["frequencies_hz"], PAPER_TABLE3_EQUATION, rtol=0.01)
    assert d["mode_kinds"] == ["rock", "rock", "vertical", "torsion", "horizontal", "horizontal"]


def test_modal_table(capsys):
    rc, out, _ = _run(capsys, "modal")
    assert rc == 0
    assert "102 DOF" in out and "ANSYS" in out and "paper eq." in out
    rows = [ln.split() for ln in out.splitlines() if ln.strip()[:1].isdigit()]
    assert [r[0] for r in rows] == ["1", "2", "3", "4", "5", "6"]
    assert rows[3][1] == "torsion" and float(rows[3][4]) == 123.29


def test_modal_set_changes_frequencies(capsys):
    rc, out, _ = _run(capsys, "modal", "--json", "--set", "design.rwa.mass=20")
    assert rc == 0
    f = json.loads(out)["frequencies_hz"]
    assert f[2] < 0.8 * PAPER_TABLE3_EQUATION[2]  # heavier RWA, lower vertical mode


@pytest.mark.parametrize("argv,parts", [
    (["modal", "--set", "design.piezo.thicknes=0.001"], ["unknown key 'design.piezo.thicknes'",
                                                         "did you mean 'design.piezo.thickness'"]),
    (["modal", "--set", "controller.tau=fast"], ["controller.tau", '"fast"']),
    (["modal", "--set", "design.piezo.thickness"], ["expected KEY=VALUE"]),
    (["modal", "--config", "/nonexistent/exp.toml"], ["/nonexistent/exp.toml", "no such file"]),
    (["modal", "--bogus"], ["unrecognized arguments: --bogus"]),
    (["export", "xml", "--out", "x"], ["invalid choice: 'xml'"]),
    (["run", "nope.toml", "--out", "x"], ["nope.toml", "no such file"]),
])
def test_user_errors_are_one_line_exit_2(capsys, argv, parts):
    rc, out, err = _run(capsys, *argv)
    assert rc == 2
    line = _one_error_line(err)
    for s in parts:
        assert s in line, line


def test_bad_config_file_names_file(capsys, tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[controller]\nN = 0\n")
    rc, _, err = _run(capsys, "run", str(p), "--out", str(tmp_path / "out"))
    assert rc == 2
    line = _one_error_line(err)
    assert str(p) in line and "controller.N = 0" in line
    assert not (tmp_path / "out").exists()


def test_export_json(capsys, tmp_path):
    out = tmp_path / "sub" / "model.json"
    rc, _, err = _run(capsys, "export", "json", "--out", str(out), "--set", "design.piezo.thickness=0.0012")
    assert rc == 0, err
    m = json.loads(out.read_text())
    assert m["n_dof"] == 102 and len(m["elements"]) == 20
    assert m["design"]["piezo"]["thickness"] == [0.0012] * 8


def test_export_apdl_and_opensees(capsys, tmp_path):
    assert main(["export", "apdl", "--out", str(tmp_path / "p.inp"), "-q"]) == 0
    assert "MODOPT,LANB,6" in (tmp_path / "p.inp").read_text()
    assert main(["export", "opensees", "--out", str(tmp_path / "p.py"), "-q"]) == 0
    compile((tmp_path / "p.py").read_text(), "p.py", "exec")
    _, err = capsys.readouterr()
    assert err == ""  # --quiet


def test_run_unknown_experiment_is_one_line(capsys, tmp_path):
    rc, _, err = _run(capsys, "run", "nonsense", "--out", str(tmp_path / "o"))
    assert rc == 2
    assert "nonsense" in _one_error_line(err)


def test_run_dispatches_and_records(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("JAXPLAT_NO_GIT", "1")
    calls = []

    def runner(cfg, out_dir, quiet=False):
        calls.append((cfg, out_dir, quiet))
        (out_dir / "result.txt").write_text("ok")
        return {"attenuation_db": 21.5}

    fake = types.ModuleType("jaxplat.app.studies.paper")
    fake.run = runner
    monkeypatch.setitem(sys.modules, "jaxplat.app.studies.paper", fake)
    out = tmp_path / "run1"
    rc, _, err = _run(capsys, "run", "paper", "--out", str(out), "--set", "disturbance.seed=7", "--quiet")
    assert rc == 0, err
    assert err == ""
    (cfg, out_dir, quiet), = calls
    # the study writes into a hidden staging directory inside --out, moved into place when it finishes
    assert quiet is True and out_dir.parent == out and out_dir.name.startswith(".jaxplat-partial-")
    assert (out / "result.txt").read_text() == "ok" and not out_dir.exists()
    assert cfg["disturbance"]["seed"] == 7 and cfg["controller"]["Q"] == 1e12
    saved = json.loads((out / "config.json").read_text())
    assert saved == cfg
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "ok" and run["seeds"] == {"experiment": 0, "disturbance": 7}
    assert run["wall_time_s"] >= 0 and run["packages"]["numpy"] == np.__version__
    assert run["result"] == {"attenuation_db": 21.5}
    assert run["experiment"]["overrides"] == ["disturbance.seed=7"]


def test_run_runner_sampling_error_is_one_line(capsys, tmp_path, monkeypatch):
    from jaxplat.errors import SamplingError

    monkeypatch.setenv("JAXPLAT_NO_GIT", "1")

    def runner(cfg, out_dir, quiet=False):
        raise SamplingError("N=2 is below the controllability index nu=3")

    fake = types.ModuleType("jaxplat.app.studies.paper")
    fake.run = runner
    monkeypatch.setitem(sys.modules, "jaxplat.app.studies.paper", fake)
    rc, _, err = _run(capsys, "run", "paper", "--out", str(tmp_path / "o"), "--quiet")
    assert rc == 2
    assert "controllability index" in _one_error_line(err)
    assert json.loads((tmp_path / "o" / "run.json").read_text())["status"] == "failed"


def test_internal_error_is_exit_1_and_one_line(capsys, tmp_path, monkeypatch):
    """A bug (any exception that is not a user error) is not reported as a config mistake."""
    monkeypatch.setenv("JAXPLAT_NO_GIT", "1")

    def runner(cfg, out_dir, quiet=False):
        raise ValueError("shapes (3,) and (4,) not aligned")

    fake = types.ModuleType("jaxplat.app.studies.paper")
    fake.run = runner
    monkeypatch.setitem(sys.modules, "jaxplat.app.studies.paper", fake)
    rc, _, err = _run(capsys, "run", "paper", "--out", str(tmp_path / "o"), "--quiet")
    assert rc == 1
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("jaxplat: internal error:") and "not aligned" in lines[0]
    rc, _, err = _run(capsys, "run", "paper", "--out", str(tmp_path / "o2"), "--quiet", "--debug")
    assert rc == 1 and "Traceback" in err


def test_config_command(capsys):
    rc, out, _ = _run(capsys, "config", "paper", "--set", "controller.N=6")
    assert rc == 0
    assert json.loads(out)["controller"]["N"] == 6
    rc, out, _ = _run(capsys, "config", "--schema")
    assert rc == 0 and "design.piezo.thickness" in out


def test_help_and_version(capsys):
    assert main(["--version"]) == 0
    assert "jaxplat" in capsys.readouterr().out
    assert main(["--help"]) == 0


def test_modal_compares_with_table_3_only_for_the_paper_design(capsys):
    rc, out, _ = _run(capsys, "modal", "--n-modes", "3")
    assert rc == 0 and "paper: Table 3" in out and "rel. err." in out
    rc, out, _ = _run(capsys, "modal", "--n-modes", "3", "--set", "design.piezo.thickness=0.0012")
    assert rc == 0 and "Table 3" in out and "no comparison" in out and "ANSYS" not in out and "rel. err." not in out
    rows = [ln.split() for ln in out.splitlines() if ln.strip()[:1].isdigit()]
    assert [r[0] for r in rows] == ["1", "2", "3"] and float(rows[0][2]) > 40.0
    rc, out, _ = _run(capsys, "modal", "--json", "--n-modes", "2", "--set", "design.piezo.thickness=0.0012")
    assert rc == 0 and json.loads(out)["paper_design"] is False


def test_the_command_line_keeps_its_compiled_programs_and_no_cache_keeps_none(tmp_path):
    """Two console-script calls: with the cache (JAXPLAT_CACHE_DIR) the first leaves compiled
    programs behind and the second reads them and answers the same; ``--no-cache`` writes nothing."""
    import os
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "JAXPLAT_NO_CACHE")}
    env.update(JAX_PLATFORMS="cpu", PYTHONPATH=str(root), JAXPLAT_CACHE_DIR=str(tmp_path / "c"))

    def modal(*extra):
        p = subprocess.run([sys.executable, "-m", "jaxplat", "modal", "--json", *extra], env=env,
                           capture_output=True, text=True, timeout=300)
        assert p.returncode == 0 and p.stderr == "", p.stderr[-2000:]
        return json.loads(p.stdout)

    first = modal()
    entries = [f for f in (tmp_path / "c").rglob("*") if f.is_file()]
    assert len(entries) >= 2, entries  # the element data and the modal solve at least
    assert modal() == first
    env["JAXPLAT_CACHE_DIR"] = str(tmp_path / "none")
    assert modal("--no-cache") == first and not (tmp_path / "none").exists()
