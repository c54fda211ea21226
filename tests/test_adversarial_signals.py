"""Adversarial pass, round three (issue 27): signals from the first instruction, processes
of a multi-process run that disagree, and environments in which JAX cannot start.

Every case ends with one line on stderr and exit status 2 (or ``128 + signal``), never a
traceback, a C++ abort or a lost signal (exit 0).  Real processes where the defect needs
one: the console script's entry point before JAX is imported, two processes joined on
127.0.0.1, a JAX backend that cannot start; every one of them is bounded by a timeout.
"""

import json
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from test_adversarial import _one_line  # one error line, no traceback
from test_adversarial_runs import ROOT, _env, _fake, _kills, _run, _stages
from test_distributed import _free_port

from jaxplat.app.cli import main
from jaxplat.errors import ConfigError, UserError
from jaxplat.runtime import distributed, xla

#: Signals that end a command, with their exit status and line.
ENDING = [(signal.SIGINT, 130, "jaxplat: interrupted"), (signal.SIGTERM, 143, "jaxplat: terminated (SIGTERM)"),
          (signal.SIGHUP, 129, "jaxplat: hung up (SIGHUP)"), (signal.SIGQUIT, 131, "jaxplat: quit (SIGQUIT)")]


@pytest.fixture(autouse=True)
def _no_git(monkeypatch):
    monkeypatch.setenv("JAXPLAT_NO_GIT", "1")


def _entry_point() -> str:
    """``module:function`` of the ``jaxplat`` console script in pyproject.toml."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]["jaxplat"]


def _console_script(*argv) -> list:
    """What pip's console-script wrapper runs: ``from MODULE import FUNCTION; sys.exit(FUNCTION())``."""
    module, func = _entry_point().split(":")
    return [sys.executable, "-c", f"import sys; from {module} import {func}; sys.argv[0] = 'jaxplat'; "
                                  f"sys.exit({func}())", *argv]


def _caught(pid: int) -> int:
    """The mask of signals that process ``pid`` catches (``SigCgt`` of /proc/PID/status; 0: gone)."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for ln in fh:
                if ln.startswith("SigCgt:"):
                    return int(ln.split()[1], 16)
    except OSError:
        pass
    return 0


def _bit(sig) -> int:
    return 1 << (int(sig) - 1)


def _start(cmd, **kw):
    return subprocess.Popen(cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _when_handled(p, timeout=60.0) -> float:
    """Wait until process ``p`` catches SIGQUIT (Python alone catches only SIGINT: jaxplat's entry
    point has installed its handlers); the seconds that took."""
    t0 = time.monotonic()
    while not _caught(p.pid) & _bit(signal.SIGQUIT):
        assert p.poll() is None, p.communicate()
        assert time.monotonic() - t0 < timeout, "the handlers never appeared"
        time.sleep(0.002)
    return time.monotonic() - t0


def _ended_by(p, sig, timeout=60):
    p.send_signal(sig)
    out, err = p.communicate(timeout=timeout)
    return p.returncode, out, err


def _single_line(err) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err and "terminate called" not in err, err[-3000:]
    return lines[0]


# =========================================================================== 1. signals from the first instruction
def test_the_entry_point_handles_signals_before_it_imports_jax():
    """``jaxplat.__main__:main`` (the console script, ``python -m jaxplat``) installs a handler of
    every ending signal while neither JAX nor numpy is imported, then runs the command line."""
    assert _entry_point() == "jaxplat.__main__:main"
    probe = textwrap.dedent("""
        import json, signal, sys, types
        seen = {}
        def fake_main():
            seen["handlers"] = {s.name: getattr(signal.getsignal(s), "__module__", str(signal.getsignal(s)))
                                for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)}
            seen["heavy"] = sorted(m for m in ("jax", "jaxlib", "numpy", "scipy") if m in sys.modules)
            return 7
        import jaxplat.app
        cli = types.ModuleType("jaxplat.app.cli")
        cli.main = fake_main
        sys.modules["jaxplat.app.cli"] = cli   # what the entry point imports once its handlers are in place
        from jaxplat.__main__ import main
        seen["code"] = main()
        print(json.dumps(seen))
    """)
    p = subprocess.run([sys.executable, "-c", probe], env=_env(), capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr[-2000:]
    seen = json.loads(p.stdout.strip().splitlines()[-1])
    assert seen["code"] == 7 and seen["heavy"] == []
    assert seen["handlers"] == dict.fromkeys(("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT"), "jaxplat.app.interrupts")


@pytest.mark.timeout(120)
@pytest.mark.parametrize("sig,rc,line", ENDING, ids=[s.name for s, _, _ in ENDING])
def test_a_signal_while_the_command_line_is_imported_is_one_line(tmp_path, sig, rc, line):
    """The signal arrives as soon as the handlers exist, ~2 s before JAX is imported: one line,
    ``128 + signal``; nothing written.  (Before: a C++ terminate, a KeyboardInterrupt traceback,
    or exit 0 when JAX's garbage-collector callback dropped the exception.)"""
    p = _start(_console_script("run", "paper", "--out", str(tmp_path / "o"), "-q"))
    _when_handled(p)
    got, _, err = _ended_by(p, sig)
    assert (got, _single_line(err)) == (rc, line)
    assert not (tmp_path / "o").exists()


@pytest.mark.timeout(120)
def test_python_m_jaxplat_handles_a_signal_while_importing(tmp_path):
    p = _start([sys.executable, "-m", "jaxplat", "modal", "--json"])
    _when_handled(p)
    got, out, err = _ended_by(p, signal.SIGTERM)
    assert (got, _single_line(err), out) == (143, "jaxplat: terminated (SIGTERM)", "")


@pytest.mark.timeout(120)
def test_an_ignored_sighup_stays_ignored_while_importing(tmp_path):
    """``nohup``: a SIGHUP inherited as ignored is not caught by the entry point either."""
    p = _start(_console_script("config", "paper"), preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_IGN))
    _when_handled(p)
    assert not _caught(p.pid) & _bit(signal.SIGHUP)
    p.send_signal(signal.SIGHUP)
    time.sleep(0.3)
    assert p.poll() is None  # still importing: the SIGHUP did nothing
    got, _, err = _ended_by(p, signal.SIGTERM)  # the other signals are still handled
    assert (got, _single_line(err)) == (143, "jaxplat: terminated (SIGTERM)")


@pytest.mark.slow  # ~2 min: two signals at each of 12 moments of the first 7 s (each start imports JAX)
@pytest.mark.timeout(900)
def test_a_signal_at_any_moment_of_the_first_seconds_is_one_line(tmp_path):
    """Ctrl-C and SIGTERM 0 .. 7 s after the handlers exist, through the imports, the
    configuration and the first computation: always one line and ``128 + signal``."""
    seen = []
    for i, delay in enumerate([0.0, 0.1, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.5, 5.0, 7.0]):
        for sig, rc, line in ENDING[:2]:
            p = _start(_console_script("run", "paper", "--out", str(tmp_path / f"o{i}{sig.name}"), "-q"))
            t = _when_handled(p)
            time.sleep(delay)
            got, _, err = _ended_by(p, sig, timeout=300)
            seen.append((sig.name, delay, round(t, 2), got, err.strip()[-200:]))
            assert got == rc and _single_line(err) == line, seen
            run = tmp_path / f"o{i}{sig.name}" / "run.json"
            assert not run.exists() or json.loads(run.read_text())["status"] == "interrupted", seen
            assert not _stages(tmp_path / f"o{i}{sig.name}"), seen
    print(seen)


def test_sigquit_in_process_records_interrupted_and_the_next_run_can_replace_it(capsys, tmp_path, monkeypatch):
    """SIGQUIT is a signal that ends a run like SIGTERM: ``run.json`` final and ``interrupted``, no
    staging directory left, and the next run with ``--overwrite`` replaces it.  (Before: the
    process died, leaving only a staging directory whose run.json said ``running``.)"""
    out = tmp_path / "out"
    _fake(monkeypatch, "paper", _kills(signal.SIGQUIT))
    got, err = _run(capsys, "run", "paper", "--out", str(out), "-q")
    assert (got, err.strip().splitlines()[-1]) == (131, "jaxplat: quit (SIGQUIT)"), err
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "interrupted" and run["reason"] == "SIGQUIT" and not _stages(out)
    assert signal.getsignal(signal.SIGQUIT) is signal.SIG_DFL  # the handler ends with the command

    def finishes(cfg, out_dir, quiet=False):
        (out_dir / "summary.json").write_text("{}")
        return {}

    _fake(monkeypatch, "paper", finishes)
    got, err = _run(capsys, "run", "paper", "--out", str(out), "-q", "--overwrite")
    assert got == 0, err
    assert json.loads((out / "run.json").read_text())["status"] == "ok" and not _stages(out)


@pytest.mark.slow  # a real paper run (~10-20 s to its staging directory)
@pytest.mark.timeout(600)
def test_sigquit_ends_a_real_run_cleanly(tmp_path):
    out = tmp_path / "o"
    p = _start(_console_script("run", "paper", "--out", str(out), "-q"))
    t0 = time.time()
    while not _stages(out) and p.poll() is None and time.time() - t0 < 300:
        time.sleep(0.05)
    time.sleep(1.0)
    got, _, err = _ended_by(p, signal.SIGQUIT, timeout=300)
    assert (got, _single_line(err)) == (131, "jaxplat: quit (SIGQUIT)")
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "interrupted" and run["reason"] == "SIGQUIT" and not _stages(out)


# =========================================================================== 2. processes that disagree
def _together(args0, args1, tmp_path, timeout=240):
    """``jaxplat run montecarlo`` as processes 0 and 1 of one run on 127.0.0.1, with their own options."""
    coord = f"127.0.0.1:{_free_port()}"
    env = dict(_env())
    env.pop("XLA_FLAGS", None)  # the device count comes from --local-devices
    cmds = [_console_script("run", "montecarlo", "-q", "--out", str(tmp_path / f"p{i}"), "--coordinator", coord,
                            "--num-processes", "2", "--process-id", str(i), "--set", "output.plots=false", *a)
            for i, a in enumerate((args0, args1))]
    procs = [subprocess.Popen(c, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for c in cmds]
    res = []
    try:
        for p in procs:
            res.append((p.communicate(timeout=timeout)[1], p.returncode))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert not (tmp_path / "p0").exists() and not (tmp_path / "p1").exists()  # nothing computed, nothing written
    return [(rc, _one_line(err)) for err, rc in res]


@pytest.mark.timeout(300)
@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (22 s on the 2-core machine)
def test_processes_with_different_samples_and_seed_both_end_with_one_line(tmp_path):
    """Different ``--samples`` (before: a Gloo C++ abort on both) and a different
    ``experiment.seed`` (before: accepted, half the samples from another seed): exit 2 on
    both processes, the same line naming both keys and their values."""
    got = _together(["--samples", "4"], ["--samples", "6", "--set", "experiment.seed=5"], tmp_path)
    assert [rc for rc, _ in got] == [2, 2] and got[0][1] == got[1][1], got
    line = got[0][1]
    assert "experiment.seed is 0 on process 0 but 5 on process 1" in line, line
    assert "montecarlo.samples is 4 on process 0 but 6 on process 1" in line, line


@pytest.mark.slow  # two more pairs of processes (~20 s each)
@pytest.mark.timeout(600)
def test_a_process_that_cannot_load_its_configuration_ends_both(tmp_path):
    """Process 1's own error is one line on process 1; process 0 names it instead of waiting in
    a collective (before: an internal error after Gloo's 30 s timeout)."""
    (rc0, l0), (rc1, l1) = _together(["--samples", "4"], ["--samples", "4", "--set", "controller.N=-1"], tmp_path)
    assert (rc0, rc1) == (2, 2) and "controller.N" in l1 and "process 1" not in l1
    assert "process 1 of this run cannot run it" in l0 and "controller.N" in l0
    (rc0, l0), (rc1, l1) = _together(["--samples", "4"], ["--samples", "4", "--local-devices", "2"], tmp_path)
    assert (rc0, rc1) == (2, 2) and l0 == l1 and "process 0 has 1, process 1 has 2" in l0


@pytest.mark.slow  # ~45 s: Gloo gives up on the lost process after 30 s
@pytest.mark.timeout(300)
def test_a_process_that_ends_after_the_join_ends_the_other_with_one_line(tmp_path):
    """Process 1 joins and vanishes (``os._exit``): process 0 says so in one line and exits 2,
    without the C++ abort of JAX's shutdown barrier at exit (measured before: exit -6 after
    ~100 s, the heartbeat timeout)."""
    coord = f"127.0.0.1:{_free_port()}"
    leaver = (f"import os\nfrom jaxplat.runtime import distributed\nimport jax\n"
              f"distributed.join(distributed.process_group({coord!r}, 2, 1))\nprint(len(jax.devices()), flush=True)\n"
              "os._exit(0)\n")
    env = dict(_env())
    env.pop("XLA_FLAGS", None)
    p0 = subprocess.Popen(_console_script("run", "montecarlo", "-q", "--out", str(tmp_path / "p0"), "--coordinator",
                                          coord, "--num-processes", "2", "--process-id", "0", "--samples", "4"),
                          env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        p1 = subprocess.run([sys.executable, "-c", leaver], env=env, capture_output=True, text=True, timeout=200)
        assert p1.returncode == 0 and p1.stdout.strip() == "2", p1.stderr[-2000:]
        _, err = p0.communicate(timeout=200)
    finally:
        if p0.poll() is None:
            p0.kill()
            p0.wait()
    assert p0.returncode == 2 and "a process of this run ended before" in _one_line(err)
    assert not (tmp_path / "p0").exists()


def test_the_mismatch_line_names_the_keys_that_differ():
    names = distributed._differences([
        {"montecarlo.samples": 4, "experiment.seed": 0, "a": [1, 2], "b": "x", "c": 1},
        {"montecarlo.samples": 4, "experiment.seed": 0, "a": [1, 2], "b": "x", "c": 1},
        {"montecarlo.samples": 6, "experiment.seed": 5, "a": [1, 3], "c": 1, "d": True}])
    assert names == ('a is [1, 2] on process 0 but [1, 3] on process 2; b is "x" on process 0 but not given on '
                     'process 2; d is not given on process 0 but true on process 2, and 2 more keys')
    assert distributed._differences([{"k": 1}, {"k": 1}]) == ""


def test_agree_in_a_one_process_run_compares_nothing(monkeypatch):
    from jax.experimental import multihost_utils

    def no_collective(*a, **k):
        raise AssertionError("a collective in a one-process run")

    monkeypatch.setattr(multihost_utils, "process_allgather", no_collective)
    distributed.agree({"anything": object()})
    distributed.agree({}, failed="not compared in a one-process run")


# =========================================================================== 3. environments JAX cannot start in
@pytest.mark.timeout(120)
def test_jax_platforms_cuda_without_a_gpu_is_one_line_exit_2(tmp_path):
    """Before: a bare ``AssertionError`` (exit 1) from JAX's first array."""
    import jax

    if any(d.platform == "gpu" for d in jax.devices()) or _has_cuda_plugin():
        pytest.skip("a CUDA plugin is installed: JAX_PLATFORMS=cuda may work here")
    p = subprocess.run(_console_script("modal", "--n-sub", "2"), env=dict(_env(), JAX_PLATFORMS="cuda"),
                       capture_output=True, text=True, timeout=100)
    assert p.returncode == 2, p.stderr[-2000:]
    assert _one_line(p.stderr) == ("jaxplat: error: JAX cannot start its backend with JAX_PLATFORMS='cuda': no "
                                   "device of that platform here (JAX_PLATFORMS=cpu runs on the CPU)")


def _has_cuda_plugin() -> bool:
    from importlib import metadata

    return any((d.metadata["Name"] or "").lower().startswith("jax-cuda") for d in metadata.distributions())


@pytest.mark.parametrize("flags", ["--xla_force_host_platform_device_count=0",
                                   "--xla_force_host_platform_device_count=-3",
                                   "--xla_force_host_platform_device_count=two",
                                   "--xla_force_host_platform_device_count="])
@pytest.mark.parametrize("argv", [["modal", "--n-sub", "2"], ["config", "paper"],
                                  ["run", "montecarlo", "--out", "OUT", "--local-devices", "1"]],
                         ids=["modal", "config", "run-local-devices"])
def test_a_bad_cpu_device_count_is_refused_before_the_backend_starts(capsys, monkeypatch, tmp_path, flags, argv):
    """Before: an internal error once XLA started its backend (``Could not determine process_index`` for 0)."""
    monkeypatch.setenv("XLA_FLAGS", flags)
    rc, err = _run(capsys, *[str(tmp_path / "o") if a == "OUT" else a for a in argv])
    assert rc == 2 and f"XLA_FLAGS {flags}: the CPU device count must be a positive integer" in _one_line(err)
    assert not (tmp_path / "o").exists()


def test_a_backend_that_fails_to_start_is_a_user_error_naming_the_environment(monkeypatch):
    import jax

    monkeypatch.setenv("JAX_PLATFORMS", "cuda")

    def no_devices(*a, **k):
        raise AssertionError()

    monkeypatch.setattr(jax, "devices", no_devices)
    with pytest.raises(UserError, match=r"JAX cannot start its backend with JAX_PLATFORMS='cuda': no device"):
        xla.start_backend()
    assert issubclass(UserError, Exception) and not issubclass(UserError, ConfigError)


def test_a_good_environment_starts_and_the_command_runs(capsys, monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
    xla.check_environment()
    assert main(["config", "paper"]) == 0
    assert json.loads(capsys.readouterr().out)["experiment"]["kind"] == "paper"
