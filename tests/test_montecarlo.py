"""Monte Carlo robustness studies (jaxplat.montecarlo)."""

import dataclasses
import io
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_adversarial_files import assert_owned

from jaxplat import montecarlo as mc
from jaxplat.control.sampling import sample
from jaxplat.design import paper_design
from jaxplat.kernels import subspace
from jaxplat.kernels.linalg import generalized_eigh_lowest
from jaxplat.plant import scatter
from jaxplat.plant.statespace import projected_plant
from jaxplat.runtime import batching
from jaxplat.runtime import process as runtime
from jaxplat.structure.constraints import constrained_matrices

runtime.set_blas_threads(1)  # OpenBLAS threads stall on a busy 2-core machine (docs/performance.md)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def dvf(paper_dvf):
    return paper_dvf["tau"], paper_dvf["K"]


def test_sample_design_deterministic_and_nominal_at_zero_scatter():
    d0 = paper_design()
    k = scatter.sample_key(7, 3)
    a = scatter.sample_design(d0, k, scatter.Scatter())
    b = scatter.sample_design(d0, scatter.sample_key(7, 3), scatter.Scatter())
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    z = scatter.sample_design(d0, k, scatter.Scatter().scaled(0.0))
    for x, y in zip(jax.tree_util.tree_leaves(z), jax.tree_util.tree_leaves(d0), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    c = scatter.sample_design(d0, scatter.sample_key(7, 4), scatter.Scatter())
    assert not np.array_equal(np.asarray(a.sections.thickness), np.asarray(c.sections.thickness))
    assert np.all(np.abs(np.asarray(a.sections.thickness) - 0.005) <= 5e-5)
    assert float(a.aluminium.G / a.aluminium.E) == pytest.approx(float(d0.aluminium.G / d0.aluminium.E))


def _projector(phi, M):
    return phi @ phi.T @ M


def _fd(f, x, e, eps=1e-8):
    return (f(x + eps * e) - f(x - eps * e)) / (2 * eps)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_subspace_eigh_lowest_modes_of_a_scattered_design():
    """The fast tier's case of the check below: values and projector, one design, no gradient."""
    d = scatter.sample_design(paper_design(), scatter.sample_key(0, 1), scatter.Scatter())
    K, M, _, _ = constrained_matrices(d)
    lf, pf = generalized_eigh_lowest(K, M)
    ls, ps = subspace.subspace_eigh(K, M, 6)
    np.testing.assert_allclose(np.asarray(ls), np.asarray(lf[:6]), rtol=1e-11)
    P = _projector(pf[:, :6], M)
    np.testing.assert_allclose(np.asarray(_projector(ps, M)), np.asarray(P), atol=1e-8 * float(jnp.max(jnp.abs(P))))


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_subspace_eigh_values_and_gradient():
    """Partial eigensolver: same lowest modes; gradients = full eigh = finite differences."""
    d0 = paper_design()
    d1 = scatter.sample_design(d0, scatter.sample_key(0, 1), scatter.Scatter())  # symmetry broken
    rng = np.random.default_rng(5)
    for d in (d0, d1):
        K, M, _, _ = constrained_matrices(d)
        lf, pf = generalized_eigh_lowest(K, M)
        ls, ps = subspace.subspace_eigh(K, M, 6)
        np.testing.assert_allclose(np.asarray(ls), np.asarray(lf[:6]), rtol=1e-11)
        P = _projector(pf[:, :6], M)
        np.testing.assert_allclose(np.asarray(_projector(ps, M)), np.asarray(P), atol=1e-8 * float(jnp.max(jnp.abs(P))))
        h = jax.random.normal(jax.random.PRNGKey(1), (K.shape[0], 3))

        def obj(K, M, solver, h=h):
            lam, phi = generalized_eigh_lowest(K, M) if solver == "full" else subspace.subspace_eigh(K, M, 6)
            lam, phi = lam[:6], phi[:, :6]
            g = phi.T @ h
            # subspace invariant: the cluster sums of lambda, a projector, and the basis-invariant
            # reduced compliance h^T Phi (Phi^T K Phi)^-1 Phi^T h
            return (jnp.sum(lam) / 1e5 + jnp.sum(g**2) * 1e3
                    + 1e3 * jnp.sum(g * jnp.linalg.solve(phi.T @ K @ phi, g)))

        E = rng.normal(size=K.shape)
        E = jnp.asarray(E + E.T)
        gf = jax.grad(obj, argnums=(0, 1))(K, M, "full")
        gs = jax.grad(obj, argnums=(0, 1))(K, M, "subspace")
        fdM = float(_fd(lambda m, K=K: obj(K, m, "full"), M, E))
        fdK = float(_fd(lambda k, M=M: obj(k, M, "full"), K, E * 1e3, eps=1e-8)) / 1e3
        for g in (gf, gs):
            assert float(jnp.sum(g[1] * E)) == pytest.approx(fdM, rel=1e-5)
            assert float(jnp.sum(g[0] * E)) == pytest.approx(fdK, rel=1e-4)
        for a, b in zip(gs, gf, strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-8 * float(jnp.max(jnp.abs(b))))


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_modal_model_gradient_exact_at_the_symmetric_design(dvf):
    """The basis-invariant reduced plant has exact gradients in a symmetry-breaking direction."""
    tau, K = dvf
    from jaxplat.control.pof import pof_cost

    def cost(t, solver):
        d = paper_design()
        d = d.replace(sections=dataclasses.replace(d.sections, thickness=t))
        plant = projected_plant(d, 6, solver).plant
        s = sample(plant, tau, K.shape[0])
        X0 = s.Gamma_w_lift @ jnp.kron(jnp.eye(K.shape[0]), 5e-4 * jnp.eye(3) / s.delta) @ s.Gamma_w_lift.T
        return pof_cost(K, s, plant.C, 1e12 * jnp.eye(12), 0.5 * jnp.eye(8), X0=X0)

    t0 = paper_design().sections.thickness
    e = jnp.zeros(20).at[4].set(1e-4)  # one piezo beam only: breaks the four-fold symmetry
    fd = float((cost(t0 + 1e-3 * e, "full") - cost(t0 - 1e-3 * e, "full")) / 2e-3)
    for solver in ("full", "subspace"):
        g = jax.grad(cost)(t0, solver)
        assert float(jnp.dot(g, e)) == pytest.approx(fd, rel=1e-5)


@pytest.mark.timeout(240)
@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_batched_strategies_agree_and_progress(dvf):
    tau, K = dvf
    study = mc.MonteCarloStudy(nominal=paper_design(), K=K, tau=tau, W=5e-4 * jnp.eye(3), seed=3)
    fn = study.sample_fn()
    buf = io.StringIO()
    a, ta = batching.run_batched(fn, 6, chunk=4, strategy="map", batch_size=1, progress=False)
    b, _ = batching.run_batched(fn, 6, chunk=6, strategy="loop", progress=False)
    nd = len(jax.devices())  # a chunk is no larger than the samples need: min(4, ceil(6 / nd)) per device
    assert ta["chunk"] == min(4, -(-6 // nd)) * nd and len(ta["chunk_s"]) == -(-6 // ta["chunk"])
    for k in a:
        np.testing.assert_allclose(np.asarray(a[k], float), np.asarray(b[k], float), rtol=1e-10, err_msg=k)
    assert a["attenuation_db"].shape == (6, 8) and a["stable"].all()
    bar = runtime.Progress(10, "mc", True, stream=buf)
    bar.update(5)
    bar.close()
    assert "5/10" in buf.getvalue()
    st = mc.statistics(a)
    assert st["samples"] == 6 and st["stable_fraction"] == 1.0
    assert st["attenuation_db_quantiles"]["p5"] <= st["attenuation_db_quantiles"]["p50"] <= \
        st["attenuation_db_quantiles"]["p95"]
    assert st["worst_case"]["min_attenuation_db"] == pytest.approx(float(np.min(a["attenuation_db"])))


_DEVICE_SCRIPT = textwrap.dedent("""
    import json, sys
    import jax
    import jax.numpy as jnp
    import numpy as np
    sys.path.insert(0, {tests!r})
    from conftest import paper_dvf_problem
    from jaxplat import montecarlo as mc
    from jaxplat.runtime import process as runtime
    from jaxplat.design import paper_design
    runtime.set_blas_threads(1)
    tau, K = (paper_dvf_problem()[k] for k in ("tau", "K"))
    study = mc.MonteCarloStudy(nominal=paper_design(), K=K, tau=tau, W=5e-4 * jnp.eye(3), seed=11)
    out, stats, timing = mc.run_study(study, 10, chunk=3, strategy="map", batch_size=1, progress=False,
                                      timeout_s=240)
    print(json.dumps(dict(devices=len(jax.devices()), x64=bool(jnp.zeros(()).dtype == jnp.float64),
                          timing_devices=timing["devices"], att=np.asarray(out["attenuation_db"]).tolist(),
                          quantiles=stats["attenuation_db_quantiles"], stable=stats["stable_fraction"])))
""")


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_same_statistics_on_1_and_4_devices(tmp_path):
    script = tmp_path / "mc4.py"
    script.write_text(_DEVICE_SCRIPT.format(tests=str(ROOT / "tests")))
    res = {}
    for nd in (1, 4):
        env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={nd}", JAX_ENABLE_X64="1",
                   JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
        p = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=280)
        assert p.returncode == 0, p.stderr[-3000:]
        res[nd] = json.loads(p.stdout.strip().splitlines()[-1])
    assert res[1]["devices"] == 1 and res[4]["devices"] == 4 and res[4]["timing_devices"] == 4
    assert res[1]["x64"] and res[4]["x64"]
    # Same samples, same statistics.  Not bitwise: XLA compiles the partitioned 4-device
    # program and the 1-device one differently (fusion order), and the attenuation inherits
    # ~1e-12 relative round-off from the ill-conditioned Lyapunov solves (measured 1.3e-12).
    np.testing.assert_allclose(res[4]["att"], res[1]["att"], rtol=1e-10, atol=0)
    assert res[4]["stable"] == res[1]["stable"]
    for q in ("p5", "p50", "p95"):
        assert res[4]["quantiles"][q] == pytest.approx(res[1]["quantiles"][q], rel=1e-10)


def test_library_watchdog_reports_but_never_exits():
    """Without exit_on_hang the watchdog only logs a timeout: the library never ends the process."""
    wd = runtime.Watchdog(None, 0.01, "t")
    assert wd.exit_on_timeout is False
    wd.close()
    with runtime.exit_on_hang():
        wd = runtime.Watchdog(None, 0.01, "t")
        assert wd.exit_on_timeout is True
        wd.close()


@pytest.mark.timeout(60)
def test_watchdog_ends_a_hung_run(tmp_path):
    """A chunk that never finishes is reported and the process exits (status 124), not hung silently."""
    script = tmp_path / "hang.py"
    script.write_text(textwrap.dedent("""
        import time, jax, jax.numpy as jnp
        from jaxplat.runtime import batching, process as runtime
        def fn(i):
            return jax.pure_callback(lambda x: (time.sleep(30), x)[1], jax.ShapeDtypeStruct((), jnp.int32), i,
                                     vmap_method="sequential")
        with runtime.exit_on_hang():  # what the CLI enters; the library alone never ends the process
            batching.run_batched(fn, 2, chunk=2, strategy="map", batch_size=1, progress=False, watchdog_s=0.5,
                                 timeout_s=2)
    """))
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    p = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=55)
    assert p.returncode == 124
    assert "exceeded timeout_s" in p.stderr and "still running" in p.stderr


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_run_montecarlo_cli_nominal_reproduces_paper_attenuation(tmp_path):
    """Zero scatter: every sample is the nominal design and reproduces evaluate_controller of the paper run."""
    from jaxplat.app.cli import main

    out = tmp_path / "mc"
    rc = main(["run", "montecarlo", "--out", str(out), "-q", "--set", "montecarlo.samples=3",
               "--set", "montecarlo.scale=0", "--set", "montecarlo.chunk=4", "--set", "montecarlo.batch_size=1",
               "--set", "montecarlo.sim_samples=1", "--set", "montecarlo.sim_seconds=8.0",
               "--set", "controller.steps=40", "--set", "montecarlo.plant=design"])
    assert rc == 0
    assert_owned(out)  # every file is in the study's output manifest (--overwrite ownership)
    s = json.loads((out / "summary.json").read_text())
    assert s["plant"] == "design_model"
    assert next(iter(s)) == "verdict" and s["verdict"]["stable_fraction"] == 1.0 and s["verdict"]["ok"]
    assert s["verdict"]["attenuation_db"] == pytest.approx(s["attenuation_db_quantiles"]["p50"], rel=1e-12)
    for k in ("samples", "devices", "attenuation_db_quantiles", "stable_fraction", "throughput_samples_per_s"):
        assert k in s
    assert s["samples"] == 3 and s["devices"] == len(jax.devices()) and s["stable_fraction"] == 1.0
    nominal = np.asarray(s["nominal"]["attenuation_db"])
    samples = np.load(out / "samples.npz")
    np.testing.assert_allclose(samples["attenuation_db"], np.tile(nominal, (3, 1)), rtol=1e-9)
    for q in ("p5", "p50", "p95"):
        assert s["attenuation_db_quantiles"][q] == pytest.approx(nominal.min(), rel=1e-9)
    assert s["time_simulation_check"]["max_abs_difference_db"] < 1.0  # statistical: 8 s of one realisation
    for png in ("hist_min_attenuation.png", "hist_attenuation_per_sensor.png", "hist_frequencies.png",
                "hist_spectral_radius.png"):
        assert (out / png).stat().st_size > 1000


@pytest.mark.slow
def test_run_montecarlo_on_the_evaluation_plant(tmp_path):
    """plant = evaluation (the default): labelled, every old key kept, the realistic statistics added."""
    from jaxplat.app.cli import main

    out = tmp_path / "mce"
    rc = main(["run", "montecarlo", "--out", str(out), "-q", "--set", "montecarlo.samples=2",
               "--set", "montecarlo.chunk=2", "--set", "output.plots=false", "--set", "controller.steps=40",
               "--set", "montecarlo.eval_f_max_hz=2000"])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["plant"] == "evaluation_plant" and "realistic" in s["plant_description"]
    v = s["verdict"]
    assert next(iter(s)) == "verdict" and v["metric"].startswith("base force")
    p50 = s["realistic"]["base_attenuation_db_quantiles"]["p50"]  # None when no sample is stable (the paper POF)
    assert v["attenuation_db"] is None if p50 is None else v["attenuation_db"] == pytest.approx(p50, rel=1e-12)
    for k in ("samples", "stable_fraction", "attenuation_db_quantiles", "counts", "batching", "statistics",
              "nominal", "settings", "scatter", "timing"):
        assert k in s, k
    r = s["realistic"]
    for k in ("stable_fraction", "stable_2x_fraction", "sensor_attenuation_db_quantiles",
              "rwa_attenuation_db_quantiles", "base_attenuation_db_quantiles", "voltage_3sigma_v_quantiles",
              "spectral_radius_quantiles", "spectral_radius_2x_quantiles"):
        assert k in r, k
    assert s["settings"]["montecarlo.plant"] == "evaluation"
    assert s["stable_fraction"] == r["stable_fraction"] and 0.0 <= r["stable_2x_fraction"] <= r["stable_fraction"]
    assert s["time_simulation_check"] is None
    ev = s["nominal"]["evaluation_plant"]
    samples = np.load(out / "samples.npz")
    assert samples["spectral_radius"].shape == (2,) and samples["base_attenuation_db"].shape == (2, 3)
    # the paper's POF (designed on the 6-mode model) is unstable on the realistic plant
    assert ev["spectral_radius"] > 1.0 and not ev["stable"]
    assert s["evaluation_plant"]["n_modes_exact"] < s["evaluation_plant"]["n_modes"]


@pytest.mark.timeout(120)
@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_vmap_falls_back_to_map_where_the_pool_has_several_threads():
    """Two CPU devices give the XLA pool two threads even after configure(): vmap then runs as map(batch 1)."""
    script = textwrap.dedent("""
        import json
        from jaxplat.runtime import xla as xla_runtime
        xla_runtime.configure()
        import jax, jax.numpy as jnp, numpy as np
        from jaxplat.runtime import batching

        def fn(i):
            a = jnp.eye(6) * (2.0 + i) + 0.1 * jnp.ones((6, 6))
            return dict(w=jnp.linalg.eigh(a)[0], x=jnp.linalg.solve(a, jnp.ones(6)))

        out, t = batching.run_batched(fn, 6, chunk=2, strategy="vmap", progress=False, watchdog_s=None)
        ref = jax.vmap(fn)(jnp.arange(6))
        assert set(batching.fallback_record(t)) == ({"requested_strategy", "requested_batch_size", "fallback"}
                                                    if "fallback" in t else set())
        print(json.dumps(dict(devices=t["devices"], strategy=t["strategy"], requested=t.get("requested_strategy"),
                              why=t.get("fallback", ""), possible=xla_runtime.deadlock_possible(),
                              err=max(float(np.max(np.abs(out[k] - np.asarray(ref[k])))) for k in out))))
    """)
    res = {}
    for nd in (1, 2):
        env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={nd}", JAX_PLATFORMS="cpu",
                   PYTHONPATH=str(ROOT))
        env.pop("PJRT_NPROC", None)
        p = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=110)
        assert p.returncode == 0, p.stderr[-3000:]
        res[nd] = json.loads(p.stdout.strip().splitlines()[-1])
    assert res[1]["devices"] == 1 and res[1]["strategy"] == "vmap" and res[1]["requested"] is None
    assert res[2]["devices"] == 2
    if res[2]["possible"]:  # an affected jaxlib (0.10.x): the pool of 2 threads is exposed
        assert res[2]["strategy"] == "map", res
        assert res[2]["requested"] == "vmap" and "more than one thread" in res[2]["why"]
    else:
        assert res[2]["strategy"] == "vmap"
    assert res[1]["err"] < 1e-12 and res[2]["err"] < 1e-12


def test_blas_threads_pins_and_restores_every_loaded_openblas():
    import numpy as np  # noqa: F401 - NumPy's OpenBLAS is loaded

    before = runtime.blas_thread_counts()
    if not before:
        pytest.skip("no OpenBLAS found in /proc/self/maps (not Linux, or another BLAS)")
    with runtime.blas_threads(2):
        assert set(runtime.blas_thread_counts().values()) == {2}
    assert runtime.blas_thread_counts() == before


def test_blas_threads_pins_scipys_openblas_even_before_it_is_loaded():
    """In a fresh process that has not imported SciPy yet, the block still runs SciPy's OpenBLAS
    (the one jaxlib's LAPACK kernels call) at the asked count: once it ran at the default count,
    so the first run of a process differed at round-off from the later ones."""
    code = ("import json, sys\n"
            "import numpy\n"
            "from jaxplat.runtime.process import blas_thread_counts, blas_threads\n"
            "before = blas_thread_counts()\n"
            "with blas_threads(1):\n"
            "    inside = blas_thread_counts()\n"
            "import scipy.linalg\n"
            "print(json.dumps(dict(before=before, inside=inside, later=sorted(blas_thread_counts()))))\n")
    e = dict(os.environ, PYTHONPATH=str(ROOT), OPENBLAS_NUM_THREADS="2")
    p = subprocess.run([sys.executable, "-c", code], env=e, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    r = json.loads(p.stdout.strip().splitlines()[-1])
    if not r["later"]:
        pytest.skip("no OpenBLAS found in /proc/self/maps (not Linux, or another BLAS)")
    assert sorted(r["inside"]) == r["later"], r  # every OpenBLAS SciPy uses was loaded, and pinned
    assert set(r["inside"].values()) == {1}, r
    assert set(r["before"].values()) <= {2}, r


def _cli_montecarlo(out, *extra, env=None):
    """``python -m jaxplat run montecarlo`` (the console script: it owns its process) on the
    evaluation plant, small; returns the summary and samples."""
    cmd = [sys.executable, "-m", "jaxplat", "run", "montecarlo", "--out", str(out), "-q", "--set",
           "montecarlo.samples=6", "--set", "output.plots=false", "--set", "controller.steps=40",
           "--set", "montecarlo.eval_f_max_hz=2000", *extra]
    e = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT), **(env or {}))
    for k in ("XLA_FLAGS", "PJRT_NPROC"):
        e.pop(k, None)
    p = subprocess.run(cmd, env=e, capture_output=True, text=True, timeout=400)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads((out / "summary.json").read_text()), dict(np.load(out / "samples.npz"))


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_cli_montecarlo_uses_every_core_by_default(tmp_path):
    """The console script gives a Monte Carlo run one CPU device per core (no flag); ``--local-devices 1``
    asks for one; both record devices and threads and give the same samples to round-off."""
    cores = len(os.sched_getaffinity(0))
    every, a = _cli_montecarlo(tmp_path / "every")
    one, b = _cli_montecarlo(tmp_path / "one", "--local-devices", "1")
    assert every["devices"] == every["runtime"]["devices"] == cores and every["batching"]["devices"] == cores
    assert one["devices"] == one["runtime"]["devices"] == 1 and one["batching"]["devices"] == 1
    for s in (every, one):
        rt = s["runtime"]
        assert rt["cpu_cores"] == cores and rt["pjrt_nproc"] == "1" and rt["processes"] == 1
        assert rt["xla_pool_threads"] == s["devices"]  # one pool thread per CPU device
        assert rt["openblas_threads"] and all(v == 1 for v in rt["openblas_threads"].values())  # blas_threads=1
    if cores > 1:  # several devices: run_batched's deadlock fallback ran, and says so
        assert every["batching"]["strategy"] == "map" and every["batching"]["requested_strategy"] == "vmap"
    assert one["batching"]["strategy"] == "vmap" and "fallback" not in one["batching"]
    assert sorted(a) == sorted(b)
    def reldiff(x, y):  # over the finite entries (an unstable sample's statistics are inf on both)
        x, y = np.asarray(x, float), np.asarray(y, float)
        f = np.isfinite(x) & np.isfinite(y)
        return float(np.max(np.abs(x[f] - y[f]) / np.maximum(np.abs(y[f]), 1e-300), initial=0.0))

    print(f"{cores} devices vs 1: max relative difference per samples.npz key "
          f"{ {k: reldiff(a[k], b[k]) for k in a} }")
    for k in a:
        np.testing.assert_allclose(np.asarray(a[k], float), np.asarray(b[k], float), rtol=1e-9, atol=0, err_msg=k)
    assert every["stable_fraction"] == one["stable_fraction"]
