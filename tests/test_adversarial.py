"""Hostile and careless input, tried as a user would: every case either exits 2 with one
line naming the option or key and the bad value, or succeeds with valid, finite output.
Nothing a user keeps in an output directory is ever overwritten."""

import ast
import json
import math

import pytest

from jaxplat.app.cli import main

DEEP_LIST = "1"
for _ in range(80):
    DEEP_LIST = f"[{DEEP_LIST}]"

# (argv, text that the one error line must contain)
BAD = [
    (["run", "paper", "--set", "controller.N=1000000"], "controller.N"),
    (["run", "paper", "--set", "disturbance.seed=99999999999999999999"], "disturbance.seed"),
    (["run", "rwa", "--set", "rwa.n_rpm=100000000"], "rwa.n_rpm"),
    (["run", "montecarlo", "--set", "montecarlo.samples=100000000000"], "montecarlo.samples"),
    (["run", "montecarlo", "--samples", "100000000000"], "montecarlo.samples"),
    (["run", "paper", "--set", "disturbance.duration=1e9"], "disturbance.duration"),
    (["run", "paper", "--set", "disturbance.rms=0"], "disturbance.rms"),
    (["run", "paper", "--set", "design.piezo.gc=0"], "design.piezo.gc"),
    (["run", "paper", "--set", "controller.Q=1\n[x]"], "controller.Q"),
    (["run", "paper", "--set", "montecarlo.samples=4"], "montecarlo.samples"),
    (["run", "paper", "--samples", "5"], "montecarlo.samples"),
    (["run", "paper", "--set", "design.piezo.thickness=0.006"], "design.piezo.thickness"),
    (["run", "paper", "--set", "design.geometry.radius=1e-12"], "design.geometry"),
    (["run", "rwa", "--set", "rwa.rpm_min=7000"], "rwa.rpm_min"),
    (["run", "paper", "--set", "controller.N=" + "9" * 5000], "controller.N"),
    (["run", "paper", "--set", f"design.sections.width={DEEP_LIST}"], "design.sections.width"),
    (["run", "paper", "--set", "controller.tau=-1"], "controller.tau"),
    (["run", "paper", "--set", "controller.tau=nan"], "controller.tau"),
    (["run", "paper", "--set", "design.n_sub=0"], "design.n_sub"),
    (["run", "paper", "--set", "design.n_sub=65"], "design.n_sub"),
    (["run", "paper", "--set", "design.piezo.start=0.8", "--set", "design.piezo.extent=0.5"], "design.piezo"),
    (["run", "paper", "--set", "output.dpi=5"], "output.dpi"),
    (["run", "paper", "--set", "design.sections.width=[1, 2]"], "design.sections.width"),
    (["run", "paper", "--set", "design.sections.width=abc"], "design.sections.width"),
    (["run", "paper", "--set", "=1"], "=1"),
    (["run", "paper", "--set", "noequals"], "noequals"),
    (["run", "nonsense", "--out", "OUT"], "nonsense"),
    (["run", "paper", "--set", "optimize.voltage_limit=40"], "optimize.voltage_limit"),
    (["run", "paper", "--set", "controller.n_modes=500"], "controller.n_modes"),
    (["run", "montecarlo", "--set", "montecarlo.scatter.thickness_tol=-1"], "thickness_tol"),
    (["run", "montecarlo", "--set", "montecarlo.strategy=bogus"], "montecarlo.strategy"),
    (["run", "paper", "--set", "design.rwa.mass=-10"], "design.rwa.mass"),
    (["run", "paper", "--set", "design.damping.stiffness_coef=-1"], "stiffness_coef"),
    (["run", "paper", "--set", "design.pzt.d31=inf"], "design.pzt.d31"),
    (["run", "paper", "--set", "experiment.name=123"], "experiment.name"),
    (["run", "paper", "--set", "output.plots=yes"], "output.plots"),
    (["run", "rwa", "--set", "rwa.wheel=unknown"], "rwa.wheel"),
    (["run", "optimize", "--set", "optimize.mode=asym"], "optimize.mode"),
    (["run", "paper", "--set", "controller.samples_per_period=2"], "samples_per_period"),
    (["run", "paper", "--set", "design.geometry.vertical_lengths=[[1, 2], [3]]"], "vertical_lengths"),
    (["run", "paper", "--set", "experiment.kind=nonsense"], "experiment.kind"),
    (["run", "paper", "--set", "design.piezo.thicknes=0.001"], "design.piezo.thickness"),
    (["run", "paper", "--set", "design.sections=1"], "design.sections"),
    (["run", "rwa", "--set", "rwa.rpm_max=0"], "rwa.rpm_max"),
    (["run", "montecarlo", "--set", "montecarlo.chunk=0"], "montecarlo.chunk"),
    (["run", "optimize", "--set", "optimize.steps=-1"], "optimize.steps"),
    (["run", "optimize", "--set", "optimize.n_modes=1000"], "optimize.n_modes"),
    (["modal", "--n-modes", "0"], "--n-modes"),
    (["modal", "--n-modes", "200"], "n_modes = 200"),
    (["modal", "--n-modes", "-1"], "--n-modes -1"),
    (["modal", "--n-sub", "0"], "design.n_sub"),
    (["modal", "--n-sub", "1000"], "design.n_sub"),
    (["modal", "--set", "design.sections.thickness=1e9"], "beams overlap"),  # 1e9 m sections
    (["modal", "--json", "--set", "design.aluminium.E=1e308"], "non-finite"),
    (["modal", "--n-modes", "abc"], "--n-modes"),
    (["export", "apdl", "--out", "OUT/x.inp", "--n-modes", "-3"], "n_modes"),
    (["export", "json", "--out", "OUT/m.json", "--n-modes", "0"], "n_modes"),
    (["export", "nonsense", "--out", "OUT/x"], "nonsense"),
    (["plot", "modes", "--out", "OUT", "--dpi", "0"], "--dpi"),
    (["plot", "modes", "--out", "OUT", "--dpi", "100000"], "--dpi"),
    (["config", "paper", "--set", "montecarlo.samples=3"], "montecarlo.samples"),
    (["frobnicate"], "frobnicate"),
]


def _one_line(err):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("jaxplat: error: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("argv,needle", BAD, ids=[f"bad{i:02d}" for i in range(len(BAD))])
def test_bad_input_is_one_line_exit_2(argv, needle, capsys, tmp_path):
    argv = [a.replace("OUT", str(tmp_path / "out")) for a in argv]
    if argv[0] == "run" and "--out" not in argv:
        argv += ["--out", str(tmp_path / "run")]
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    line = _one_line(err)
    assert needle in line, line
    # nothing was left behind by a refused run
    assert not (tmp_path / "run" / "summary.json").exists()


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("make,needle", [
    (lambda t: _write(t, "deep.toml", "a = " + "[" * 5000 + "]" * 5000), "nested too deeply"),
    (lambda t: _write(t, "deep.json", "[" * 100000 + "]" * 100000), "deep.json"),
    (lambda t: _write(t, "bad.toml", "[controller\nQ = 1"), "not a valid TOML"),
    (lambda t: (t / "bin.toml").write_bytes(b"\xff\xfe\x00") and t / "bin.toml", "not UTF-8"),
    (lambda t: t / "missing.toml", "no such file"),
    (lambda t: t, "is a directory"),
    (lambda t: _write(t, "list.toml", "[design]\nn_sub = [1, 2]"), "design.n_sub"),
    (lambda t: _write(t, "both.toml", '[experiment]\nkind = "optimize"\n[controller]\nvoltage_limit = 40.0\n'
                                      "[optimize]\nvoltage_limit = 30.0\n"), "voltage_limit"),
], ids=["toml-deep", "json-deep", "toml-syntax", "not-utf8", "missing", "directory", "list-int", "alias-clash"])
def test_bad_files_are_one_line_exit_2(make, needle, capsys, tmp_path):
    path = make(tmp_path)
    rc = main(["run", str(path), "--out", str(tmp_path / "run_out")])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert needle in _one_line(err)


def test_out_onto_a_file_or_below_a_file(capsys, tmp_path):
    f = _write(tmp_path, "afile", "keep me")
    for out in (f, f / "sub"):
        rc = main(["run", "paper", "--out", str(out)])
        assert rc == 2
        assert "--out" in _one_line(capsys.readouterr().err)
    assert f.read_text() == "keep me"


def test_non_empty_out_is_refused_and_user_files_are_kept(capsys, tmp_path):
    d = tmp_path / "mine"
    d.mkdir()
    (d / "config.json").write_text('{"mine": true}')
    (d / "notes.txt").write_text("my notes")
    (d / "summary.json").write_text('{"old": 1}')
    rc = main(["run", "paper", "--out", str(d), "--set", "controller.N=1"])
    assert rc == 2
    assert "not empty" in _one_line(capsys.readouterr().err)
    assert json.loads((d / "config.json").read_text()) == {"mine": True}
    assert (d / "notes.txt").read_text() == "my notes" and json.loads((d / "summary.json").read_text()) == {"old": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"]  # no staging directory left behind


def test_failed_run_leaves_run_json_failed_and_no_summary(capsys, tmp_path, monkeypatch):
    import sys
    import types

    def runner(cfg, out_dir, quiet=False):
        (out_dir / "summary.json").write_text("{}")  # a study that wrote its summary, then failed
        from jaxplat.errors import NonFiniteError

        raise NonFiniteError("non-finite result: summary.attenuation_db[0] = nan")

    fake = types.ModuleType("jaxplat.app.studies.paper")
    fake.run = runner
    monkeypatch.setitem(sys.modules, "jaxplat.app.studies.paper", fake)
    out = tmp_path / "r"
    assert main(["run", "paper", "--out", str(out), "-q"]) == 2
    assert "non-finite" in _one_line(capsys.readouterr().err)
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "failed" and "attenuation_db" in run["reason"]
    assert not (out / "summary.json").exists()


def test_overwrite_replaces_the_run_and_keeps_other_files(capsys, tmp_path, monkeypatch):
    import sys
    import types

    def runner(cfg, out_dir, quiet=False):
        (out_dir / "summary.json").write_text(json.dumps({"seed": cfg["disturbance"]["seed"]}))
        name = {1: "plant.npz", 2: "modes.png"}[cfg["disturbance"]["seed"]]  # names the paper study writes
        (out_dir / name).write_text("x")
        return {}

    fake = types.ModuleType("jaxplat.app.studies.paper")
    fake.run = runner
    monkeypatch.setitem(sys.modules, "jaxplat.app.studies.paper", fake)
    out = tmp_path / "r"
    assert main(["run", "paper", "--out", str(out), "-q", "--set", "disturbance.seed=1"]) == 0
    (out / "notes.txt").write_text("mine")
    assert main(["run", "paper", "--out", str(out), "-q", "--set", "disturbance.seed=2"]) == 2
    capsys.readouterr()
    assert main(["run", "paper", "--out", str(out), "-q", "--overwrite", "--set", "disturbance.seed=2"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["config.json", "modes.png", "notes.txt", "run.json", "summary.json"], names
    assert json.loads((out / "summary.json").read_text()) == {"seed": 2}
    assert json.loads((out / "run.json").read_text())["status"] == "ok"


@pytest.mark.slow
def test_sigterm_is_recorded_as_interrupted(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    script = _write(tmp_path, "slow.py", """
import sys, time, types
def run(cfg, out_dir, quiet=False):
    (out_dir / "started").write_text("1")
    time.sleep(60)
fake = types.ModuleType("jaxplat.app.studies.paper"); fake.run = run
sys.modules["jaxplat.app.studies.paper"] = fake
from jaxplat.app.cli import main
sys.exit(main(["run", "paper", "--out", sys.argv[1], "-q"]))
""")
    out = tmp_path / "r"
    env = dict(os.environ, PYTHONPATH=str(root), JAX_PLATFORMS="cpu", JAXPLAT_NO_GIT="1")
    p = subprocess.Popen([sys.executable, str(script), str(out)], env=env, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while time.time() - t0 < 90 and not any(tmp_path.glob("r/.jaxplat-partial-*/started")):
        time.sleep(0.2)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143, err
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "interrupted" and run["reason"] == "SIGTERM"


def _injected_calls(tree):
    """Calls the injected payload would make: ``__import__(...)`` or ``os.<anything>(...)``."""
    out = []
    for n in ast.walk(tree):
        if isinstance(n, ast.Call):
            f = n.func
            if isinstance(f, ast.Name) and f.id == "__import__":
                out.append(n)
            if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and f.value.id == "os":
                out.append(n)
    return out


def test_hostile_export_file_name_does_not_execute(capsys, tmp_path):
    name = tmp_path / 'x""";__import__("os").system("touch PWNED");"""y.py'
    assert main(["export", "opensees", "--out", str(name), "-q"]) == 0
    text = name.read_text()
    tree = ast.parse(text)
    assert not _injected_calls(tree)
    assert "PWNED" not in text  # the file name is not written into the script at all


def test_generator_string_is_a_literal(tmp_path):
    from jaxplat.design import paper_design
    from jaxplat.io import apdl_input, model_dict, opensees_script

    m = model_dict(paper_design(), 2)
    m["generator"] = 'evil"""\nimport os; os.system("touch PWNED")\n"""'
    tree = ast.parse(opensees_script(m, 2))
    assert not _injected_calls(tree)
    apdl = apdl_input(m, 2)
    assert all(not ln.startswith("import") for ln in apdl.splitlines())
    assert "\nimport os" not in apdl


def test_good_input_gives_valid_finite_json(capsys, tmp_path):
    assert main(["modal", "--json", "--n-modes", "8"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["frequencies_hz"]) == 8 and all(math.isfinite(f) for f in out["frequencies_hz"])
    assert main(["config", "optimize", "--set", "optimize.voltage_limit=40"]) == 0  # the old spelling works
    cfg = json.loads(capsys.readouterr().out)
    assert cfg["controller"]["voltage_limit"] == 40 and "voltage_limit" not in cfg["optimize"]
    assert main(["export", "json", "--out", str(tmp_path / "m.json"), "-q"]) == 0
    json.loads((tmp_path / "m.json").read_text())
