"""Adversarial pass, round two (issue 23): run directories, signals, degenerate limits,
coordinators, file-system corner cases and inputs that used to slip through.

Every case either exits 2 with one line that names the option, key or path, or
succeeds with valid, strict-JSON output; nothing outside ``--out`` is touched, and
nothing of the user's inside it without ``--overwrite``.  The study behind a run is
replaced by a fake (``sys.modules``) unless the defect lives in the study; processes
are spawned only where the defect needs a real process (signals, the join watchdog).
"""

import errno
import glob
import hashlib
import json
import os
import random
import signal
import socket
import stat
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np
import pytest
from test_adversarial import _one_line  # one error line, no traceback

from jaxplat.app.cli import main

ROOT = Path(__file__).resolve().parents[1]
IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0
BIG = "1" + "0" * 400  # an integer no float64 can hold


def _strict(text):
    """JSON that Python's default parser would accept only with NaN/Infinity refused."""
    def refuse(name):
        raise AssertionError(f"non-JSON constant {name}")
    return json.loads(text, parse_constant=refuse)


def _sha(path):
    return "sha256:" + hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _fake(monkeypatch, kind, fn):
    """Replace the study of ``kind`` with ``fn(cfg, out_dir, quiet)``."""
    mod = types.ModuleType(f"jaxplat.app.studies.{kind}")
    mod.run = fn
    monkeypatch.setitem(sys.modules, f"jaxplat.app.studies.{kind}", mod)


def _writes(*names, result=None):
    def run(cfg, out_dir, quiet=False):
        for n in names:
            p = out_dir / n
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(f"{n} of seed {cfg['disturbance']['seed']}")
        (out_dir / "summary.json").write_text(json.dumps({"seed": cfg["disturbance"]["seed"]}))
        return result if result is not None else {}
    return run


def _run(capsys, *argv):
    rc = main(list(argv))
    cap = capsys.readouterr()
    return rc, cap.err


def _stages(out):
    return glob.glob(str(Path(out) / ".jaxplat-partial-*"))


@pytest.fixture(autouse=True)
def _no_git(monkeypatch):
    monkeypatch.setenv("JAXPLAT_NO_GIT", "1")


# =========================================================================== 1. --overwrite
@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (7 s on the 2-core machine)
def test_overwrite_exploit_keeps_the_victim_dir_and_the_absolute_file(capsys, tmp_path, monkeypatch):
    """The exploit of issue 23: a run.json whose ``files`` names ../victim_dir and an absolute path."""
    victim = tmp_path / "victim_dir"
    victim.mkdir()
    (victim / "data.txt").write_text("precious")
    absf = tmp_path / "abs" / "file.txt"
    absf.parent.mkdir()
    absf.write_text("also precious")
    out = tmp_path / "out"
    out.mkdir()
    (out / "run.json").write_text(json.dumps({
        "status": "ok", "files": ["../victim_dir", str(absf), "."],
        "checksums": {"../victim_dir/data.txt": _sha(victim / "data.txt"), str(absf): _sha(absf),
                      ".": "sha256:0", "./run.json": "sha256:0"}}))
    (out / "mine.txt").write_text("the user's")
    _fake(monkeypatch, "rwa", _writes("sweep.npz"))
    rc, err = _run(capsys, "run", "rwa", "--out", str(out), "--overwrite", "-q")
    assert rc == 0, err
    assert (victim / "data.txt").read_text() == "precious" and absf.read_text() == "also precious"
    assert (out / "mine.txt").read_text() == "the user's"
    assert json.loads((out / "run.json").read_text())["status"] == "ok" and not _stages(out)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_overwrite_exploit_on_a_real_rwa_run(capsys, tmp_path):
    """The exploit verbatim, on the real study: ``jaxplat run rwa --out out --overwrite ...``."""
    victim = tmp_path / "victim_dir"
    victim.mkdir()
    (victim / "data.txt").write_text("precious")
    absf = tmp_path / "file.txt"
    absf.write_text("also precious")
    out = tmp_path / "out"
    out.mkdir()
    (out / "run.json").write_text(json.dumps({"status": "ok", "files": ["../victim_dir", str(absf)]}))
    rc, err = _run(capsys, "run", "rwa", "--out", str(out), "--overwrite", "-q", "--set", "rwa.n_rpm=3",
                   "--set", "rwa.check_seconds=0", "--set", "output.plots=false", "--set", "controller.steps=2")
    assert rc == 0, err
    assert (victim / "data.txt").read_text() == "precious" and absf.read_text() == "also precious"
    s = _strict((out / "summary.json").read_text())
    assert s["attenuation_db"]["sensor_rss"][0] is None and "attenuation_db.sensor_rss[0]" in s["undefined"]


def test_overwrite_with_files_dot_keeps_every_user_file(capsys, tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "run.json").write_text('{"status": "ok", "files": ["."]}')
    (out / "notes.txt").write_text("mine")
    (out / "sub").mkdir()
    (out / "sub" / "deep.txt").write_text("mine too")
    _fake(monkeypatch, "paper", _writes("plant.npz"))
    rc, err = _run(capsys, "run", "paper", "--out", str(out), "--overwrite", "-q")
    assert rc == 0, err
    assert (out / "notes.txt").read_text() == "mine" and (out / "sub" / "deep.txt").read_text() == "mine too"
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "notes.txt", "plant.npz", "run.json", "sub",
                                                      "summary.json"]


def test_overwrite_removes_only_the_previous_runs_verified_files(capsys, tmp_path, monkeypatch):
    out = tmp_path / "r"
    _fake(monkeypatch, "controllers", _writes("table.md", "frf.png", "controllers/a.npz", "controllers/b.npz",
                                              "extra.txt"))
    assert main(["run", "controllers", "--out", str(out), "-q", "--set", "disturbance.seed=1"]) == 0
    run1 = json.loads((out / "run.json").read_text())
    assert set(run1["checksums"]) >= {"table.md", "controllers/a.npz", "extra.txt", "config.json", "summary.json"}
    (out / "frf.png").write_text("the user changed it")  # no longer the run's bytes: kept
    (out / "controllers" / "b.npz").unlink()
    (out / "controllers" / "mine.txt").write_text("user file in the run's folder")
    _fake(monkeypatch, "controllers", _writes("pareto.png"))
    rc, err = _run(capsys, "run", "controllers", "--out", str(out), "-q", "--overwrite", "--set",
                   "disturbance.seed=2")
    assert rc == 0, err
    names = sorted(str(p.relative_to(out)) for p in out.rglob("*"))
    # table.md and controllers/a.npz: the previous run's (name and checksum); extra.txt: a name no study writes
    assert names == ["config.json", "controllers", "controllers/mine.txt", "extra.txt", "frf.png", "pareto.png",
                     "run.json", "summary.json"], names
    assert json.loads((out / "summary.json").read_text()) == {"seed": 2}
    (out / "controllers" / "mine.txt").unlink()  # the run's folder, now empty, goes with the next overwrite
    _fake(monkeypatch, "controllers", _writes("synthesis.png", "controllers/c.npz"))
    assert main(["run", "controllers", "--out", str(out), "-q", "--overwrite"]) == 0
    _fake(monkeypatch, "controllers", _writes("table.md"))
    assert main(["run", "controllers", "--out", str(out), "-q", "--overwrite"]) == 0
    assert not (out / "controllers").exists() and not (out / "synthesis.png").exists()


def test_overwrite_never_follows_links_out_of_out(capsys, tmp_path, monkeypatch):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "x.txt").write_text("outside")
    out = tmp_path / "out"
    out.mkdir()
    (out / "linkdir").symlink_to(outside)
    (out / "linkfile.png").symlink_to(outside / "x.txt")
    hard = out / "hard.txt"
    os.link(outside / "x.txt", hard)  # a hard link: removing it inside --out would not touch outside
    (outside / "empty").mkdir()  # an empty folder outside: not pruned through the link
    (out / "run.json").write_text(json.dumps({"status": "ok", "checksums": {
        "linkdir/x.txt": _sha(outside / "x.txt"), "linkfile.png": _sha(outside / "x.txt"),
        "linkdir/empty/gone.txt": "sha256:0"}}))
    _fake(monkeypatch, "paper", _writes())
    rc, err = _run(capsys, "run", "paper", "--out", str(out), "-q", "--overwrite")
    assert rc == 0, err
    assert (outside / "x.txt").read_text() == "outside" and (outside / "empty").is_dir()
    assert (out / "linkdir").is_symlink() and (out / "linkfile.png").is_symlink() and hard.exists()


def test_overwrite_previous_run_json_that_is_a_fifo_or_a_link_is_not_read(capsys, tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    target = tmp_path / "elsewhere.json"
    target.write_text(json.dumps({"checksums": {"stale.txt": "x"}}))
    (out / "run.json").symlink_to(target)
    fifo = out / "summary.json"
    os.mkfifo(fifo)
    _fake(monkeypatch, "paper", _writes())
    t0 = time.time()
    rc, err = _run(capsys, "run", "paper", "--out", str(out), "-q", "--overwrite")
    assert rc == 0 and time.time() - t0 < 60, err
    assert target.read_text().startswith("{") and stat.S_ISREG(os.lstat(out / "run.json").st_mode)


@pytest.mark.parametrize("prev", ["[1, 2]", '{"checksums": [1]}', '{"checksums": {"a": 5, "\\u0000b": "x"}}',
                                  "\x00\xff garbage", '{"checksums": {"../../x": "sha256:0"}}'])
def test_overwrite_with_a_malformed_previous_run_json(capsys, tmp_path, monkeypatch, prev):
    out = tmp_path / "out"
    out.mkdir()
    (out / "run.json").write_text(prev, errors="surrogateescape")
    (out / "a").write_text("kept")
    _fake(monkeypatch, "paper", _writes())
    rc, err = _run(capsys, "run", "paper", "--out", str(out), "-q", "--overwrite")
    assert rc == 0, err
    assert (out / "a").read_text() == "kept"
    _strict((out / "run.json").read_text())


def test_overwrite_refuses_to_replace_a_directory_of_the_user(capsys, tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "plant.npz").mkdir()
    (out / "plant.npz" / "mine.txt").write_text("mine")
    _fake(monkeypatch, "paper", _writes("plant.npz"))
    rc, err = _run(capsys, "run", "paper", "--out", str(out), "-q", "--overwrite")
    assert rc == 2 and "plant.npz" in _one_line(err) and "nothing in it was replaced" in err
    assert (out / "plant.npz" / "mine.txt").read_text() == "mine"
    [stage] = _stages(out)  # the finished run is kept where the message says
    assert json.loads(Path(stage, "run.json").read_text())["status"] == "ok" and Path(stage).name in err


def test_overwrite_twice_merges_a_study_subfolder(capsys, tmp_path, monkeypatch):
    out = tmp_path / "out"
    _fake(monkeypatch, "paper", _writes("controllers/a.npz", "controllers/b.npz"))
    assert main(["run", "paper", "--out", str(out), "-q"]) == 0
    (out / "controllers" / "mine.txt").write_text("mine")
    _fake(monkeypatch, "paper", _writes("controllers/a.npz"))
    for seed in (2, 3):
        assert main(["run", "paper", "--out", str(out), "-q", "--overwrite", "--set", f"disturbance.seed={seed}"]) == 0
    assert sorted(p.name for p in (out / "controllers").iterdir()) == ["a.npz", "mine.txt"]
    assert (out / "controllers" / "a.npz").read_text() == "controllers/a.npz of seed 3"
    capsys.readouterr()


# =========================================================================== 2. files appearing during the run
def _appears(name, text="theirs"):
    def run(cfg, out_dir, quiet=False):
        (out_dir.parent / name).write_text(text)  # another run, or the user, writes into --out
        (out_dir / "summary.json").write_text("{}")
        return {}
    return run


def test_a_file_that_appears_during_the_run_is_never_replaced(capsys, tmp_path, monkeypatch):
    out = tmp_path / "out"
    _fake(monkeypatch, "paper", _appears("summary.json"))
    rc, err = _run(capsys, "run", "paper", "--out", str(out), "-q")
    assert rc == 2 and "appeared in it during the run" in _one_line(err)
    assert (out / "summary.json").read_text() == "theirs"
    [stage] = _stages(out)
    assert json.loads(Path(stage, "run.json").read_text())["status"] == "ok"


def test_a_file_that_appears_with_a_clashing_name_under_overwrite_is_kept(capsys, tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    _fake(monkeypatch, "paper", _appears("config.json"))
    rc, err = _run(capsys, "run", "paper", "--out", str(out), "-q", "--overwrite")
    assert rc == 2 and "config.json" in _one_line(err)
    assert (out / "config.json").read_text() == "theirs" and (out / "old.txt").read_text() == "old"


def test_an_unrelated_file_appearing_under_overwrite_is_kept_and_the_run_committed(capsys, tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    _fake(monkeypatch, "paper", _appears("log.txt"))
    rc, err = _run(capsys, "run", "paper", "--out", str(out), "-q", "--overwrite")
    assert rc == 0, err
    assert (out / "log.txt").read_text() == "theirs" and (out / "summary.json").exists()


def test_a_second_run_into_the_same_new_out_is_refused(capsys, tmp_path, monkeypatch):
    out = tmp_path / "out"
    inner = []

    def run(cfg, out_dir, quiet=False):
        inner.append(main(["run", "paper", "--out", str(out), "-q"]))  # the same --out, while this one runs
        (out_dir / "summary.json").write_text("{}")
        return {}

    _fake(monkeypatch, "paper", run)
    assert main(["run", "paper", "--out", str(out), "-q"]) == 0
    assert inner == [2] and "not empty" in capsys.readouterr().err


# =========================================================================== 3. signals
def _kills(sig):
    def run(cfg, out_dir, quiet=False):
        (out_dir / "partial.npz").write_text("half")
        os.kill(os.getpid(), sig)
        time.sleep(5)  # the handler raises here
        raise AssertionError("not interrupted")
    return run


@pytest.mark.parametrize("sig,rc,reason", [(signal.SIGINT, 130, "SIGINT (Ctrl-C)"), (signal.SIGTERM, 143, "SIGTERM"),
                                           (signal.SIGHUP, 129, "SIGHUP")])
def test_signal_in_process_records_interrupted(capsys, tmp_path, monkeypatch, sig, rc, reason):
    out = tmp_path / "out"
    _fake(monkeypatch, "paper", _kills(sig))
    got, err = _run(capsys, "run", "paper", "--out", str(out), "-q")
    assert got == rc, err
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "interrupted" and run["reason"] == reason
    assert not (out / "summary.json").exists() and not _stages(out)
    assert stat.S_IMODE(out.stat().st_mode) != 0o700  # the user's umask, not mkdtemp's


def test_signal_while_the_run_directory_is_made_waits_for_run_json(capsys, tmp_path, monkeypatch):
    from jaxplat.app import rundir

    real = rundir.RunDirectory.write_json

    def write_json(self, name, obj):
        if name == "config.json":
            os.kill(os.getpid(), signal.SIGTERM)  # arrives before run.json exists
        return real(self, name, obj)

    monkeypatch.setattr(rundir.RunDirectory, "write_json", write_json)
    _fake(monkeypatch, "paper", _writes())
    rc, err = _run(capsys, "run", "paper", "--out", str(tmp_path / "o"), "-q")
    assert rc == 143, err
    assert json.loads((tmp_path / "o" / "run.json").read_text())["status"] == "interrupted"


@pytest.mark.parametrize("interrupted", [True, False], ids=["second-signal", "after-a-finished-run"])
def test_a_signal_during_the_commit_changes_nothing(capsys, tmp_path, monkeypatch, interrupted):
    """A second signal while an interrupted run is recorded, or one after the run finished:
    run.json keeps what happened, the commit completes."""
    from jaxplat.app import rundir

    real = rundir.RunDirectory.commit

    def commit(self, status):
        os.kill(os.getpid(), signal.SIGINT if interrupted else signal.SIGTERM)
        time.sleep(0.2)
        return real(self, status)

    monkeypatch.setattr(rundir.RunDirectory, "commit", commit)
    _fake(monkeypatch, "paper", _kills(signal.SIGTERM) if interrupted else _writes())
    rc, err = _run(capsys, "run", "paper", "--out", str(tmp_path / "o"), "-q")
    run = json.loads((tmp_path / "o" / "run.json").read_text())
    assert (rc, run["status"], run.get("reason")) == ((143, "interrupted", "SIGTERM") if interrupted else
                                                      (0, "ok", None)), err


def test_a_signal_swallowed_by_a_callback_is_raised_again(capsys, tmp_path, monkeypatch):
    """The handler can run inside a function that C++ calls back (here: a ``__del__``),
    which prints the exception and goes on; the watcher raises the signal again."""
    class Swallows:
        def __del__(self):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.5)  # the handler raises here: "Exception ignored in ..."

    def run(cfg, out_dir, quiet=False):
        x = Swallows()
        del x
        time.sleep(20)  # raised again here, at the watcher's next tick
        raise AssertionError("the signal was lost")

    _fake(monkeypatch, "paper", run)
    t0 = time.time()
    rc, err = _run(capsys, "run", "paper", "--out", str(tmp_path / "o"), "-q")
    assert rc == 143 and time.time() - t0 < 10, err
    assert err.strip() == "jaxplat: terminated (SIGTERM)"  # taken back: no "Exception ignored" traceback
    assert json.loads((tmp_path / "o" / "run.json").read_text())["reason"] == "SIGTERM"


def test_a_signal_turned_into_another_error_is_still_the_signal(capsys, tmp_path, monkeypatch):
    def run(cfg, out_dir, quiet=False):
        try:
            os.kill(os.getpid(), signal.SIGHUP)
            time.sleep(5)
        except BaseException as e:  # what a C++ layer does with a Python exception in its callback
            raise RuntimeError("INTERNAL: Python callback failed") from e

    _fake(monkeypatch, "paper", run)
    rc, err = _run(capsys, "run", "paper", "--out", str(tmp_path / "o"), "-q")
    assert rc == 129 and "internal error" not in err, err
    assert json.loads((tmp_path / "o" / "run.json").read_text())["status"] == "interrupted"


def test_an_ignored_sighup_stays_ignored(capsys, tmp_path, monkeypatch):
    """nohup: SIGHUP inherited as ignored is not turned into an interruption."""
    def run(cfg, out_dir, quiet=False):
        os.kill(os.getpid(), signal.SIGHUP)
        time.sleep(0.2)
        (out_dir / "summary.json").write_text("{}")
        return {}

    old = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        _fake(monkeypatch, "paper", run)
        rc, err = _run(capsys, "run", "paper", "--out", str(tmp_path / "o"), "-q")
    finally:
        signal.signal(signal.SIGHUP, old)
    assert rc == 0, err
    assert signal.getsignal(signal.SIGHUP) is old


def test_a_raw_keyboard_interrupt_is_recorded_as_interrupted(capsys, tmp_path, monkeypatch):
    def run(cfg, out_dir, quiet=False):
        raise KeyboardInterrupt

    _fake(monkeypatch, "paper", run)
    rc, err = _run(capsys, "run", "paper", "--out", str(tmp_path / "o"), "-q")
    assert rc == 130
    assert json.loads((tmp_path / "o" / "run.json").read_text())["status"] == "interrupted"


def _env():
    return dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu", JAXPLAT_NO_GIT="1")


def _signal_real_run(tmp_path, i, sig, delay):
    """``python -m jaxplat run paper``, signal ``sig`` ``delay`` s after its staging directory appears."""
    out = tmp_path / f"run{i}"
    (tmp_path / "user.txt").write_text("the user's file")
    p = subprocess.Popen([sys.executable, "-m", "jaxplat", "run", "paper", "--out", str(out), "-q"], env=_env(),
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while not _stages(out) and p.poll() is None and time.time() - t0 < 300:
        time.sleep(0.05)
    time.sleep(delay)
    p.send_signal(sig)
    _, err = p.communicate(timeout=300)
    run = json.loads((out / "run.json").read_text()) if (out / "run.json").exists() else None
    return p.returncode, err, run, _stages(out), (tmp_path / "user.txt").read_text()


@pytest.mark.timeout(900)
@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_signals_end_a_real_paper_run_cleanly(tmp_path):
    """One try per signal (the slow tier has 20): no segfault (exit 139), run.json final."""
    for i, (sig, want) in enumerate([(signal.SIGTERM, 143), (signal.SIGINT, 130), (signal.SIGHUP, 129)]):
        rc, err, run, stages, user = _signal_real_run(tmp_path, i, sig, 1.0 + 1.5 * i)
        assert rc == want, (sig, rc, err[-2000:])
        assert "Traceback" not in err and "Exception ignored" not in err, err[-2000:]
        assert run is not None and run["status"] == "interrupted" and not stages and user == "the user's file"


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_signals_end_a_real_paper_run_cleanly_20_of_20(tmp_path):
    rng = random.Random(23)
    codes = {signal.SIGTERM: 143, signal.SIGINT: 130, signal.SIGHUP: 129}
    results = []
    for i in range(20):
        sig = [signal.SIGTERM, signal.SIGINT, signal.SIGHUP][i % 3]
        delay = rng.uniform(0.5, 17.0)
        rc, err, run, stages, user = _signal_real_run(tmp_path, i, sig, delay)
        # a run that finished before the signal (its wall time, counted from the staging
        # directory, within the delay) is fine; one that ignored the signal is not
        finished = (run is not None and run["status"] == "ok" and rc == 0
                    and run["wall_time_s"] <= delay + 2.0 and "Exception ignored" not in err)
        results.append((sig.name, round(delay, 1), rc, run and run["status"], run and run.get("wall_time_s")))
        assert finished or (rc == codes[sig] and run is not None and run["status"] == "interrupted"), (results, err)
        assert not stages and user == "the user's file", results
        assert "Traceback" not in err and "Exception ignored" not in err and "Fatal Python" not in err, err[-2000:]
    print(results)


# =========================================================================== 4. degenerate limits
DEGENERATE = [
    (["run", "optimize", "--set", "optimize.f1_min=0"], "optimize.f1_min"),
    (["run", "optimize", "--set", "optimize.decay_rate_min=0"], "optimize.decay_rate_min"),
    (["run", "robust", "--set", "robust.f1_min=0"], "robust.f1_min"),
    (["run", "robust", "--set", "robust.clearance_min=0"], "robust.clearance_min"),
    (["run", "robust", "--set", "robust.pareto_voltages=0"], "robust.pareto_voltages"),
    (["run", "robust", "--set", "robust.pareto_voltages=[0, 25, 50, 100]"], "robust.pareto_voltages"),
    (["run", "robust", "--set", "robust.pareto_mass_ratios=[0, 1, 1.1, 1.3]"], "robust.pareto_mass_ratios"),
    (["run", "robust", "--set", "robust.decay_rate_2x_min=0"], "robust.decay_rate_2x_min"),
    (["run", "optimize", "--set", "optimize.pareto_voltages=0"], "optimize.pareto_voltages"),
    (["run", "optimize", "--set", "controller.voltage_limit=0"], "controller.voltage_limit"),
    (["run", "rwa", "--set", "rwa.wheel=imbalance", "--set", "rwa.Us_gcm=0", "--set", "rwa.Ud_gcm2=0"],
     "rwa.Us_gcm"),
    (["run", "optimize", "--set", "optimize.outer=1000000000"], "optimize.outer"),
    (["run", "robust", "--set", "robust.outer=100000"], "robust.outer"),
    (["run", "paper", "--set", "controller.samples_per_period=1e9"], "samples_per_period"),
]


@pytest.mark.parametrize("argv,needle", DEGENERATE, ids=[f"limit{i:02d}" for i in range(len(DEGENERATE))])
def test_degenerate_limits_are_refused_in_one_line(capsys, tmp_path, argv, needle):
    rc, err = _run(capsys, *argv, "--out", str(tmp_path / "o"))
    assert rc == 2, err
    assert needle in _one_line(err)
    assert not (tmp_path / "o").exists()


def test_library_limits_that_divide_must_be_positive():
    from jaxplat.app.config import load_config
    from jaxplat.app.studies.optimize import problem_from_config
    from jaxplat.design import paper_design
    from jaxplat.errors import ConfigError
    from jaxplat.optim.problem import check_limits

    with pytest.raises(ConfigError, match="f1_min = 0"):  # make_problem checks before it builds anything
        problem_from_config(load_config("optimize"), paper_design(), f1_min=0.0)
    with pytest.raises(ConfigError, match="decay_rate_min"):
        check_limits(decay_rate_min=float("nan"))
    with pytest.raises(ConfigError, match="voltage"):
        check_limits(voltage=np.array([12.5, 0.0]))
    check_limits(f1_min=1e-9, voltage=np.array([12.5, 25.0]))


def test_history_json_is_strict_with_reasons(tmp_path):
    from jaxplat.app.studies.common import history_undefined, write_json

    hist = {"objective": [1.0, float("inf")], "merit": [0.5, float("nan")], "mu": [10.0, 10.0],
            "first_frequency": [-0.2, float("-inf")]}
    write_json(tmp_path / "history.json", hist, indent=None, undefined=history_undefined(hist))
    h = _strict((tmp_path / "history.json").read_text())
    assert h["objective"] == [1.0, None] and h["first_frequency"] == [-0.2, None]
    assert set(h["undefined"]) == {"objective[1]", "merit[1]", "first_frequency[1]"}


def test_run_json_and_config_json_are_strict(capsys, tmp_path, monkeypatch):
    _fake(monkeypatch, "paper", _writes(result={"value": float("nan"), "ok": 1.0}))
    assert main(["run", "paper", "--out", str(tmp_path / "o"), "-q"]) == 0
    for name in ("run.json", "config.json"):
        _strict((tmp_path / "o" / name).read_text())


# =========================================================================== 5. coordinator
COORD = [
    (["--coordinator", "host:12:34", "--num-processes", "1", "--process-id", "0"], "brackets"),
    (["--coordinator", "bad_host:1234", "--num-processes", "1", "--process-id", "0"], "host name"),
    (["--coordinator", "x-.y:1234", "--num-processes", "1", "--process-id", "0"], "host name"),
    (["--coordinator", "h\u00f6st:1234", "--num-processes", "1", "--process-id", "0"], "host name"),
    (["--coordinator", "[127.0.0.1]:1234", "--num-processes", "1", "--process-id", "0"], "brackets"),
    (["--coordinator", "::1:1234", "--num-processes", "1", "--process-id", "0"], "brackets"),
    (["--coordinator", "host:", "--num-processes", "1", "--process-id", "0"], "--coordinator"),
    (["--coordinator", "127.0.0.1:0", "--num-processes", "1", "--process-id", "0"], "port"),
    (["--coordinator", "nosuchhost.invalid:1234", "--num-processes", "2", "--process-id", "1"], "resolve"),
    (["--coordinator", "127.0.0.1:1234", "--num-processes", "1", "--process-id", "0", "--join-timeout", "0"],
     "--join-timeout"),
    (["--coordinator", "127.0.0.1:1234", "--num-processes", "1", "--process-id", "0", "--join-timeout", "abc"],
     "--join-timeout"),
    (["--coordinator", "127.0.0.1:1234", "--num-processes", "1", "--process-id", "0", "--join-timeout", "1e9"],
     "--join-timeout"),
    (["--join-timeout", "5"], "--join-timeout"),
    (["--local-devices", "4096"], "--local-devices"),
    (["--local-devices", "1e3"], "--local-devices"),
]


@pytest.mark.parametrize("argv,needle", COORD, ids=[f"coord{i:02d}" for i in range(len(COORD))])
def test_bad_process_options_are_refused_before_joining(capsys, tmp_path, argv, needle):
    t0 = time.time()
    rc, err = _run(capsys, "run", "montecarlo", "--out", str(tmp_path / "mc"), "-q", *argv)
    assert rc == 2 and needle in _one_line(err), err
    assert time.time() - t0 < 30 and not (tmp_path / "mc").exists()


def test_a_busy_coordinator_port_is_refused_before_joining(capsys, tmp_path):
    with socket.socket() as s:
        s.bind(("", 0))
        s.listen()
        port = s.getsockname()[1]
        rc, err = _run(capsys, "run", "montecarlo", "--out", str(tmp_path / "mc"), "-q", "--coordinator",
                       f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", "0")
    assert rc == 2 and "cannot listen" in _one_line(err)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.timeout(300)
@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (7 s on the 2-core machine)
def test_a_join_that_never_completes_is_one_line_and_exit_2(tmp_path):
    t0 = time.time()
    p = subprocess.run([sys.executable, "-m", "jaxplat", "run", "montecarlo", "--out", str(tmp_path / "mc"), "-q",
                        "--coordinator", f"127.0.0.1:{_free_port()}", "--num-processes", "2", "--process-id", "0",
                        "--join-timeout", "3"], env=_env(), capture_output=True, text=True, timeout=240)
    assert p.returncode == 2, p.stderr[-2000:]
    assert "--join-timeout 3 s" in _one_line(p.stderr) and "DEADLINE" not in p.stderr
    assert time.time() - t0 < 200 and not (tmp_path / "mc").exists()


@pytest.mark.timeout(300)
@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (6 s on the 2-core machine)
def test_sigterm_while_joining_ends_at_once(tmp_path):
    p = subprocess.Popen([sys.executable, "-m", "jaxplat", "run", "montecarlo", "--out", str(tmp_path / "mc"), "-q",
                          "--coordinator", f"127.0.0.1:{_free_port()}", "--num-processes", "2", "--process-id", "0"],
                         env=_env(), stderr=subprocess.PIPE, text=True)
    time.sleep(6)
    p.send_signal(signal.SIGTERM)
    t0 = time.time()
    _, err = p.communicate(timeout=120)
    assert p.returncode == 143 and time.time() - t0 < 30, err[-2000:]
    assert "SIGTERM" in err and not (tmp_path / "mc").exists()


# =========================================================================== 6. --out checked first
def test_out_a_symlink_to_an_empty_folder_keeps_the_real_error(capsys, tmp_path, monkeypatch):
    from jaxplat.errors import DesignError

    real = tmp_path / "real"
    real.mkdir()
    link = tmp_path / "link"
    link.symlink_to(real)

    def run(cfg, out_dir, quiet=False):
        raise DesignError("design.piezo.thickness = 1: the real problem")

    _fake(monkeypatch, "paper", run)
    rc, err = _run(capsys, "run", "paper", "--out", str(link), "-q")
    assert rc == 2 and "the real problem" in _one_line(err)
    assert link.is_symlink() and json.loads((real / "run.json").read_text())["status"] == "failed"
    assert not _stages(real) and sorted(p.name for p in tmp_path.iterdir()) == ["link", "real"]
    _fake(monkeypatch, "paper", _writes("a.txt"))
    assert main(["run", "paper", "--out", str(link), "-q", "--overwrite"]) == 0
    assert link.is_symlink() and (real / "a.txt").exists() and (real / "summary.json").exists()


def test_out_a_dangling_symlink_or_empty_name_is_refused(capsys, tmp_path):
    link = tmp_path / "dangling"
    link.symlink_to(tmp_path / "nowhere")
    for out in (str(link), ""):
        rc, err = _run(capsys, "run", "paper", "--out", out, "-q")
        assert rc == 2 and "--out" in _one_line(err)
    assert link.is_symlink() and not (tmp_path / "nowhere").exists()


def test_out_a_symlink_to_a_file_is_refused(capsys, tmp_path):
    f = tmp_path / "f.txt"
    f.write_text("keep")
    (tmp_path / "l").symlink_to(f)
    rc, err = _run(capsys, "run", "paper", "--out", str(tmp_path / "l"), "-q")
    assert rc == 2 and "not a directory" in _one_line(err) and f.read_text() == "keep"


@pytest.mark.skipif(IS_ROOT, reason="root writes into a 0500 directory")
def test_unwritable_out_is_refused_before_the_work(capsys, tmp_path, monkeypatch):
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o500)
    called = []
    _fake(monkeypatch, "paper", lambda *a, **k: called.append(1))
    try:
        rc, err = _run(capsys, "run", "paper", "--out", str(d), "-q")
    finally:
        d.chmod(0o700)
    assert rc == 2 and str(d) in _one_line(err) and not called


def test_out_that_cannot_be_written_is_refused_before_the_work(capsys, tmp_path, monkeypatch):
    """The same for any user (root included): the staging directory cannot be made."""
    import tempfile

    from jaxplat.app import rundir

    def mkdtemp(*a, **k):
        raise PermissionError(errno.EACCES, "Permission denied", k.get("dir"))

    monkeypatch.setattr(rundir.tempfile, "mkdtemp", mkdtemp)
    called = []
    _fake(monkeypatch, "paper", lambda *a, **k: called.append(1))
    out = tmp_path / "new"
    rc, err = _run(capsys, "run", "paper", "--out", str(out), "-q")
    monkeypatch.setattr(rundir.tempfile, "mkdtemp", tempfile.mkdtemp)
    assert rc == 2 and f"--out {out}" in _one_line(err) and "Permission denied" in err and not called
    assert not out.exists()  # the directory it had made is removed again


def test_error_lines_name_out_not_temporary_files(capsys, tmp_path, monkeypatch):
    def run(cfg, out_dir, quiet=False):
        from jaxplat.io import write_text

        (out_dir / "blocker").write_text("a file")
        write_text(out_dir / "blocker" / "x.json", "{}")  # below a file: ENOTDIR

    _fake(monkeypatch, "paper", run)
    out = tmp_path / "out"
    rc, err = _run(capsys, "run", "paper", "--out", str(out), "-q")
    line = _one_line(err)
    assert rc == 2 and str(out / "blocker" / "x.json") in line, line
    assert ".jaxplat-partial" not in line and ".tmp" not in line
    assert ".jaxplat-partial" not in json.loads((out / "run.json").read_text())["reason"]


def test_a_long_but_valid_out_name_works_and_a_too_long_one_is_refused(capsys, tmp_path, monkeypatch):
    _fake(monkeypatch, "paper", _writes())
    out = tmp_path / ("x" * 245)
    assert main(["run", "paper", "--out", str(out), "-q"]) == 0 and (out / "summary.json").exists()
    rc, err = _run(capsys, "run", "paper", "--out", str(tmp_path / ("y" * 300)), "-q")
    assert rc == 2 and "too long" in _one_line(err)
    deep = tmp_path / "/".join(["z" * 200] * 21)
    rc, err = _run(capsys, "run", "paper", "--out", str(deep), "-q")
    assert rc == 2 and "too long" in _one_line(err)


def test_out_whose_parent_is_missing_is_created(capsys, tmp_path, monkeypatch):
    _fake(monkeypatch, "paper", _writes())
    out = tmp_path / "a" / "b" / "c"
    assert main(["run", "paper", "--out", str(out), "-q"]) == 0
    assert json.loads((out / "run.json").read_text())["status"] == "ok"


# =========================================================================== 7. the user's file system
def test_export_never_writes_through_a_symlink(capsys, tmp_path):
    """Round three: the link is replaced by the export, the file it names is left as it was,
    and a dangling link's target is never created."""
    real = tmp_path / "real.json"
    real.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    assert main(["export", "json", "--out", str(link), "-q"]) == 0
    assert not link.is_symlink() and _strict(link.read_text())["schema_version"] == 1
    assert real.read_text() == "old"
    dangling = tmp_path / "d.inp"
    dangling.symlink_to(tmp_path / "made.inp")
    assert main(["export", "apdl", "--out", str(dangling), "-q"]) == 0
    assert not dangling.is_symlink() and dangling.stat().st_size > 100 and not (tmp_path / "made.inp").exists()


def test_export_into_a_character_device_keeps_the_device(capsys):
    assert main(["export", "json", "--out", "/dev/null", "-q"]) == 0
    assert stat.S_ISCHR(os.lstat("/dev/null").st_mode)


@pytest.mark.parametrize("where", ["dir", "below_file"])
def test_export_onto_a_directory_or_below_a_file_is_one_line(capsys, tmp_path, where):
    (tmp_path / "f").write_text("x")
    out = tmp_path if where == "dir" else tmp_path / "f" / "m.json"
    rc, err = _run(capsys, "export", "json", "--out", str(out), "-q")
    line = _one_line(err)
    assert rc == 2 and str(out) in line and ".tmp" not in line


def test_plot_refuses_to_overwrite_and_leaves_nothing_on_refusal(capsys, tmp_path):
    out = tmp_path / "figs"
    rc, err = _run(capsys, "plot", "modes", "--out", str(out), "--n-modes", "0", "-q")
    assert rc == 2 and "n_modes" in _one_line(err)
    assert not out.exists() or not any(out.iterdir())  # no geometry.png left behind
    out.mkdir(exist_ok=True)
    (out / "modes.png").write_bytes(b"mine")
    rc, err = _run(capsys, "plot", "modes", "--out", str(out), "-q")
    assert rc == 2 and "--overwrite" in _one_line(err)
    assert (out / "modes.png").read_bytes() == b"mine" and not (out / "geometry.png").exists()
    assert main(["plot", "modes", "--out", str(out), "-q", "--overwrite", "--n-modes", "2", "--dpi", "20"]) == 0
    assert (out / "modes.png").read_bytes()[:4] == b"\x89PNG" and (out / "geometry.png").exists()


def test_plot_out_a_file_is_one_line(capsys, tmp_path):
    (tmp_path / "f").write_text("keep")
    rc, err = _run(capsys, "plot", "geometry", "--out", str(tmp_path / "f"), "-q")
    assert rc == 2 and "not a directory" in _one_line(err) and (tmp_path / "f").read_text() == "keep"


def test_files_respect_the_umask_and_keep_their_mode(tmp_path):
    from jaxplat.io.atomic import current_umask, write_text

    old = os.umask(0o027)
    try:
        assert current_umask() == 0o027
        write_text(tmp_path / "new.txt", "x")
        assert stat.S_IMODE((tmp_path / "new.txt").stat().st_mode) == 0o640
        (tmp_path / "new.txt").chmod(0o604)
        write_text(tmp_path / "new.txt", "y")
        assert stat.S_IMODE((tmp_path / "new.txt").stat().st_mode) == 0o604
    finally:
        os.umask(old)


def test_run_directory_modes_follow_the_umask(capsys, tmp_path, monkeypatch):
    _fake(monkeypatch, "paper", _writes())
    old = os.umask(0o022)
    try:
        assert main(["run", "paper", "--out", str(tmp_path / "o"), "-q"]) == 0
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "o").stat().st_mode) == 0o755
    for name in ("run.json", "config.json"):
        assert stat.S_IMODE((tmp_path / "o" / name).stat().st_mode) == 0o644


# =========================================================================== 8. inputs that slipped through
BAD = [
    (["config", "paper", "--set", f"controller.Q={BIG}"], "controller.Q"),
    (["config", "paper", "--set", f"design.piezo.gc={BIG}"], "design.piezo.gc"),
    (["config", "paper", "--set", f"controller.N={BIG}"], "controller.N"),
    (["config", "paper", "--set", f"design.sections.width=[{BIG}, 1]"], "design.sections.width"),
    (["config", "rwa", "--set", f"rwa.rpm_max={BIG}"], "rwa.rpm_max"),
    (["config", "paper", "--set", f"disturbance.rms=-{BIG}"], "disturbance.rms"),
    (["modal", "--set", "design.geometry.radius=0.02"], "beams overlap"),
    (["modal", "--set", "design.geometry.fold_angle=3.0"], "beams overlap"),
    (["export", "json", "--out", "OUT/m.json", "--set", "design.sections.width=0.05"], "beams overlap"),
    (["run", "paper", "--set", "design.geometry.radius=0.02"], "beams overlap"),
    (["run", "paper", "--set", "controller.tau=1e-300"], "controller.tau"),
    (["run", "paper", "--set", "controller.tau=1e-7"], "controller.tau"),
    (["run", "rwa", "--set", "controller.tau=1e-8", "--set", "rwa.check_seconds=60"], "controller.tau"),
    (["run", "montecarlo", "--set", "controller.tau=1e-6", "--set", "montecarlo.sim_seconds=600"], "controller.tau"),
    (["plot", "geometry", "--out", "OUT", "--set", "design.geometry.fold_angle=3.0"], "beams overlap"),
]


@pytest.mark.parametrize("argv,needle", BAD, ids=[f"input{i:02d}" for i in range(len(BAD))])
def test_inputs_that_slipped_through_are_one_line(capsys, tmp_path, argv, needle):
    argv = [a.replace("OUT", str(tmp_path / "out")) for a in argv]
    if argv[0] == "run":
        argv += ["--out", str(tmp_path / "run")]
    t0 = time.time()
    rc, err = _run(capsys, *argv)
    assert rc == 2, err
    assert needle in _one_line(err)
    assert time.time() - t0 < 60 and not (tmp_path / "run").exists() and not (tmp_path / "out").exists()


def _fifo(t):
    os.mkfifo(t / "c.toml")
    return t / "c.toml"


def _sock(t):
    s = socket.socket(socket.AF_UNIX)
    s.bind(str(t / "s.toml"))
    t.joinpath("keep").write_text("")  # the socket file outlives the (closed) socket
    s.close()
    return t / "s.toml"


def _sparse(t):
    with open(t / "huge.toml", "wb") as f:
        f.truncate(17 << 20)
    return t / "huge.toml"


def _write(t, name, text):
    (t / name).write_text(text)
    return t / name


@pytest.mark.parametrize("make,needle", [
    (lambda t: _write(t, "big.toml", f"[controller]\nQ = {BIG}\n"), "controller.Q"),
    (lambda t: _write(t, "big.json", f'{{"controller": {{"R": {BIG}}}}}'), "controller.R"),
    (lambda t: _write(t, "dup.json", '{"controller": {"Q": 1}, "controller": {"R": 2}}'), "twice"),
    (lambda t: _write(t, "dup2.json", '{"controller": {"Q": 1, "Q": 2}}'), "twice"),
    (lambda t: _write(t, "nan.json", '{"controller": {"Q": NaN}}'), "NaN"),
    (lambda t: _write(t, "list.json", "[1, 2]"), "table"),
    (lambda t: _write(t, "clash.toml", "[design.geometry]\nradius = 0.02\n"), "beams overlap"),
    (_fifo, "FIFO"),
    (lambda t: Path("/dev/zero"), "device"),
    (_sock, "socket"),
    (_sparse, "too large"),
], ids=["toml-bigint", "json-bigint", "json-dup", "json-dup-nested", "json-nan", "json-list", "toml-overlap",
        "fifo", "dev-zero", "socket", "huge"])
def test_bad_config_files_are_one_line_and_quick(capsys, tmp_path, make, needle):
    path = make(tmp_path)
    t0 = time.time()
    rc, err = _run(capsys, "config", str(path))
    assert rc == 2 and needle in _one_line(err), err
    assert time.time() - t0 < 30


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (7 s on the 2-core machine)
def test_tiny_tau_in_the_library_names_the_right_problem():
    from jaxplat.control.sampling_rule import check_sampling
    from jaxplat.design import paper_design
    from jaxplat.errors import SamplingError
    from jaxplat.plant.statespace import reduced_plant

    plant = reduced_plant(paper_design(), n_modes=6).plant
    with pytest.raises(SamplingError, match="too short"):
        check_sampling(plant, 1e-300, 4)


def test_an_integer_that_fits_a_float_is_still_accepted(capsys):
    assert main(["config", "paper", "--set", "controller.Q=" + "1" + "0" * 12]) == 0
    assert json.loads(capsys.readouterr().out)["controller"]["Q"] == 10**12


# =========================================================================== 9. nulls with reasons
def test_rwa_attenuation_at_zero_rpm_is_null_with_its_reason(tmp_path):
    from jaxplat.app.studies.common import write_json
    from jaxplat.app.studies.rwa import attenuation

    rpm = np.array([0.0, 100.0, 200.0])
    o = np.ones((3, 30))
    o[0] = 0.0
    c = 0.5 * o
    c[2, :] = 0.0  # a perfect closed loop at 200 rpm: infinite attenuation
    att, undefined = attenuation(o, c, rpm)
    assert np.isnan(att["sensor_rss"][0]) and att["sensor_rss"][1] == pytest.approx(20 * np.log10(2))
    assert "0 rpm: no wheel disturbance" in undefined["attenuation_db.sensor_rss[0]"]
    assert "closed-loop RMS 0" in undefined["attenuation_db.base_force_rss[2]"]
    write_json(tmp_path / "s.json", {"attenuation_db": {k: v.tolist() for k, v in att.items()}},
               undefined=undefined)
    s = _strict((tmp_path / "s.json").read_text())
    nulls = [f"attenuation_db.{k}[{i}]" for k, v in s["attenuation_db"].items() for i, x in enumerate(v) if x is None]
    assert sorted(nulls) == sorted(s["undefined"]) and len(nulls) == 6
