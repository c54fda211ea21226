"""Multi-process Monte Carlo (jax.distributed, gloo CPU collectives) on localhost.

Two processes with 2 CPU devices each form one 4-device run; their gathered samples
must equal a single-process run's (docs/montecarlo.md, "Across hosts").
"""

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from jaxplat.app.cli import main
from jaxplat.errors import ConfigError
from jaxplat.runtime import distributed

ROOT = Path(__file__).resolve().parents[1]

_WORKER = textwrap.dedent("""
    import json, sys
    from jaxplat.runtime import distributed, xla as xla_runtime
    xla_runtime.configure()                      # before JAX's CPU backend starts, as the CLI does
    coord, n, i = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    group = distributed.process_group(coord, n, i, 2) if n > 1 else None
    distributed.join(group, local_devices=2)     # before the first JAX computation
    import jax
    import jax.numpy as jnp
    import numpy as np
    jax.config.update("jax_enable_x64", True)
    sys.path.insert(0, {tests!r})
    from conftest import paper_dvf_problem
    from jaxplat import montecarlo as mc
    from jaxplat import runtime
    from jaxplat.design import paper_design
    runtime.set_blas_threads(1)
    tau, K = (paper_dvf_problem()[k] for k in ("tau", "K"))
    tau, K = distributed.same_on_every_process((np.float64(tau), np.asarray(K)))
    study = mc.MonteCarloStudy(nominal=paper_design(), K=K, tau=float(tau), W=5e-4 * jnp.eye(3), seed=11)
    out, stats, timing = mc.run_study(study, 8, chunk=1, strategy="map", batch_size=1, progress=False,
                                      timeout_s=240)
    print(json.dumps(dict(process=jax.process_index(), processes=jax.process_count(),
                          devices=len(jax.devices()), local=len(jax.local_devices()),
                          timing_devices=timing["devices"], writer=distributed.is_writer(),
                          att=np.asarray(out["attenuation_db"]).tolist(),
                          rho=np.asarray(out["spectral_radius"]).tolist(),
                          quantiles=stats["attenuation_db_quantiles"], stable=stats["stable_fraction"])))
""")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env():
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    env.pop("XLA_FLAGS", None)  # the device count comes from jax_num_cpu_devices
    return env


def _run_together(cmds, timeout):
    """Start every command at once; wait for all (killing all on a timeout)."""
    procs = [subprocess.Popen(c, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for c in cmds]
    outs = []
    try:
        for p in procs:
            outs.append(p.communicate(timeout=timeout))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    return [(p.returncode, o, e) for p, (o, e) in zip(procs, outs, strict=True)]


def test_process_group_checks_each_option():
    assert distributed.process_group() is None
    g = distributed.process_group("127.0.0.1:1234", "2", 1, local_devices=3)
    assert (g.host, g.port, g.num_processes, g.process_id, g.local_devices) == ("127.0.0.1", 1234, 2, 1, 3)
    assert g.coordinator == "127.0.0.1:1234"
    assert distributed.process_group("[::1]:99", 1, 0).coordinator == "[::1]:99"
    bad = [(dict(coordinator="h:x", num_processes=2, process_id=0), "--coordinator"),
           (dict(coordinator="h", num_processes=2, process_id=0), "--coordinator"),
           (dict(coordinator="h:70000", num_processes=2, process_id=0), "--coordinator"),
           (dict(coordinator="h:1", num_processes=2, process_id=2), "--process-id"),
           (dict(coordinator="h:1", num_processes=0, process_id=0), "--num-processes"),
           (dict(coordinator="h:1", num_processes="two", process_id=0), "--num-processes"),
           (dict(coordinator="h:1", num_processes=2), "--process-id"),
           (dict(num_processes=2, process_id=0), "--coordinator"),
           (dict(local_devices=0), "--local-devices")]
    for kw, opt in bad:
        with pytest.raises(ConfigError, match=opt):
            distributed.process_group(**kw, prefix="--")


@pytest.mark.parametrize("argv, opt", [
    (["--coordinator", "127.0.0.1:notaport", "--num-processes", "2", "--process-id", "0"], "--coordinator"),
    (["--coordinator", "127.0.0.1:1", "--num-processes", "2", "--process-id", "2"], "--process-id"),
    (["--coordinator", "127.0.0.1:1", "--process-id", "0"], "--num-processes"),
    (["--num-processes", "2", "--process-id", "1"], "--coordinator"),
    (["--local-devices", "0"], "--local-devices"),
])
def test_cli_rejects_bad_process_options_in_one_line(tmp_path, capsys, argv, opt):
    rc = main(["run", "montecarlo", "--out", str(tmp_path / "mc"), "-q", *argv])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("jaxplat: error:") and opt in err, err
    assert not (tmp_path / "mc").exists()


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_cli_process_options_only_for_montecarlo(tmp_path):
    """A one-process group joins (before the configuration is read), then a paper run is refused."""
    p = subprocess.run([sys.executable, "-m", "jaxplat", "run", "paper", "--out", str(tmp_path / "p"), "-q",
                        "--coordinator", f"127.0.0.1:{_free_port()}", "--num-processes", "1", "--process-id", "0"],
                       env=_env(), capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stderr.count("\n") == 1, p.stderr[-2000:]
    assert "--coordinator" in p.stderr and "montecarlo" in p.stderr, p.stderr
    assert not (tmp_path / "p").exists()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_two_processes_gather_the_single_process_samples(tmp_path):
    """2 processes x 2 CPU devices (gloo) give the samples of 1 process x 2 devices to 1e-9."""
    script = tmp_path / "worker.py"
    script.write_text(_WORKER.format(tests=str(ROOT / "tests")))
    [(rc, out, err)] = _run_together([[sys.executable, str(script), "-", "1", "0"]], timeout=280)
    assert rc == 0, err[-3000:]
    single = json.loads(out.strip().splitlines()[-1])
    coord = f"127.0.0.1:{_free_port()}"
    res = _run_together([[sys.executable, str(script), coord, "2", str(i)] for i in (0, 1)], timeout=280)
    multi = []
    for rc, out, err in res:
        assert rc == 0, err[-3000:]
        multi.append(json.loads(out.strip().splitlines()[-1]))
    assert single["processes"] == 1 and single["devices"] == 2
    assert [m["process"] for m in multi] == [0, 1] and [m["writer"] for m in multi] == [True, False]
    rel = max(float(np.max(np.abs(np.subtract(m[k], single[k])) / np.abs(single[k]))) for m in multi
              for k in ("att", "rho"))
    print(f"2 processes x 2 devices vs 1 x 2: max relative difference {rel:.2e}")
    for m in multi:
        assert m["processes"] == 2 and m["devices"] == 4 and m["local"] == 2 and m["timing_devices"] == 4
        # every process holds all 8 gathered samples, in sample order
        np.testing.assert_allclose(m["att"], single["att"], rtol=1e-9, atol=0)
        np.testing.assert_allclose(m["rho"], single["rho"], rtol=1e-9, atol=0)
        assert m["stable"] == single["stable"]
        for q in ("p5", "p50", "p95"):
            assert m["quantiles"][q] == pytest.approx(single["quantiles"][q], rel=1e-9)
    assert np.asarray(single["att"]).shape == (8, 8)


_CLI_SETS = ["--set", "montecarlo.samples=4", "--set", "montecarlo.chunk=1", "--set", "montecarlo.strategy=map",
             "--set", "montecarlo.sim_samples=0", "--set", "controller.steps=20", "--set", "output.plots=false",
             "--set", "montecarlo.plant=design"]


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_cli_two_processes_write_the_single_process_run(tmp_path):
    """Two ``jaxplat run montecarlo`` processes: process 0 writes --out, equal to a one-process run."""
    cli = [sys.executable, "-m", "jaxplat", "run", "montecarlo", "-q", *_CLI_SETS, "--local-devices", "2"]
    [(rc, _, err)] = _run_together([cli + ["--out", str(tmp_path / "one")]], timeout=280)
    assert rc == 0, err[-3000:]
    coord = f"127.0.0.1:{_free_port()}"
    res = _run_together([cli + ["--out", str(tmp_path / f"p{i}"), "--coordinator", coord, "--num-processes", "2",
                                "--process-id", str(i)] for i in (0, 1)], timeout=280)
    for rc, _, err in res:
        assert rc == 0, err[-3000:]
    assert not (tmp_path / "p1").exists()  # only process 0 writes
    one = json.loads((tmp_path / "one" / "summary.json").read_text())
    two = json.loads((tmp_path / "p0" / "summary.json").read_text())
    assert one["devices"] == 2 and two["devices"] == 4 and two["samples"] == one["samples"] == 4
    run = json.loads((tmp_path / "p0" / "run.json").read_text())
    assert run["status"] == "ok" and run["processes"] == dict(count=2, devices=4, coordinator=coord)
    a = np.load(tmp_path / "one" / "samples.npz")
    b = np.load(tmp_path / "p0" / "samples.npz")
    assert sorted(a.files) == sorted(b.files)
    diffs = {k: float(np.max(np.abs(np.asarray(b[k], float) - np.asarray(a[k], float))
                             / np.maximum(np.abs(np.asarray(a[k], float)), 1e-300))) for k in a.files}
    print(f"CLI, 2 processes vs 1: max relative difference per samples.npz key {diffs}")
    for k in a.files:
        np.testing.assert_allclose(np.asarray(b[k], float), np.asarray(a[k], float), rtol=1e-9, atol=0, err_msg=k)
    for q in ("p5", "p50", "p95"):
        assert two["attenuation_db_quantiles"][q] == pytest.approx(one["attenuation_db_quantiles"][q], rel=1e-9)
