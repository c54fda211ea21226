"""The NumPy/SciPy reference (benchmarks/scipy_reference.py) agrees with jaxplat; the harness runs."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplat import montecarlo as mc
from jaxplat.control.pof import pof_cost
from jaxplat.design import paper_design
from jaxplat.runtime.process import set_blas_threads
from jaxplat.structure.constraints import constrained_matrices
from jaxplat.structure.modal import modes

set_blas_threads(1)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import run as bench  # noqa: E402
import scipy_reference as sr  # noqa: E402


@pytest.fixture(scope="module")
def prob():
    # the SciPy reference implements the Euler-Bernoulli element
    from conftest import paper_dvf_problem

    return paper_dvf_problem(beam_theory="euler_bernoulli")


@pytest.mark.parametrize("name", ["scipy_reference.py", "scipy_realistic.py"])
def test_reference_shares_no_code_with_jaxplat(name):
    src = (ROOT / "benchmarks" / name).read_text()
    assert "import jaxplat" not in src and "from jaxplat" not in src and "import jax" not in src


@pytest.mark.slow
def test_frequencies_agree(prob):
    fj = np.asarray(modes(paper_design(beam_theory="euler_bernoulli"), 6).frequencies_hz)
    p = sr.params_from_design(paper_design(beam_theory="euler_bernoulli"))
    f_inv = sr.reduced_plant(p, 6, 1, "inverse")["omega"] / (2 * np.pi)
    f_dir = sr.reduced_plant(p, 6, 1, "direct")["omega"] / (2 * np.pi)
    err_inv = np.max(np.abs(f_inv - fj) / fj)
    err_dir = np.max(np.abs(f_dir - fj) / fj)
    print(f"frequency rel. diff: inverse eigh {err_inv:.2e}, direct eigh {err_dir:.2e}")
    assert err_inv < 1e-8
    # the direct form scipy.linalg.eigh(K, M) loses relative accuracy at the low end
    # (omega^2 spans 8e4 .. 2e13): measured ~1.1e-8, documented in docs/performance.md
    assert err_dir < 1e-7


@pytest.mark.slow
def test_subdivided_mesh_frequencies_and_dof_agree():
    """n_sub = 2: the cached index arrays (interior nodes, links, bincount scatter) hold."""
    d = paper_design(2, beam_theory="euler_bernoulli")
    p = sr.params_from_design(d)
    assert sr.topology(2).nf == int(constrained_matrices(d)[3].n_dof)
    fj = np.asarray(modes(d, 6).frequencies_hz)
    f = sr.reduced_plant(p, 6, 2)["omega"] / (2 * np.pi)
    assert np.max(np.abs(f - fj) / fj) < 1e-8


def test_links_by_index_equal_the_dense_transformation():
    p = sr.paper_params()
    rng = np.random.default_rng(3)
    K, M, act, sen, xyz, nn = sr.assemble(p, 1)
    links = sr.constrain(p, K, M, xyz, nn)[2]
    T = links.dense()
    A = rng.standard_normal(K.shape)
    X = rng.standard_normal((K.shape[0], 5))
    np.testing.assert_allclose(links.ttkt(A), T.T @ A @ T, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(links.tt(X), T.T @ X, rtol=1e-13, atol=1e-13)
    # the bincount assembly is symmetric
    assert np.max(np.abs(K - K.T)) <= 1e-9 * np.max(np.abs(K))


@pytest.mark.slow
def test_pof_cost_agrees(prob):
    red, tau, N, K, s = prob["red"], prob["tau"], prob["N"], prob["K"], prob["sys"]
    W = 5e-4 * jnp.eye(3)
    X0 = s.Gamma_w_lift @ jnp.kron(jnp.eye(N), W / s.delta) @ s.Gamma_w_lift.T
    n = red.plant.n_states
    J_jax = float(pof_cost(K, s, red.plant.C, 1e12 * jnp.eye(n), 0.5 * jnp.eye(8), X0=X0))
    J_sp = sr.forward_cost(sr.params_from_design(paper_design(beam_theory="euler_bernoulli")), np.asarray(K), tau)
    print(f"POF cost: jaxplat {J_jax:.15e} scipy {J_sp:.15e} rel {abs(J_jax - J_sp) / J_sp:.2e}")
    assert abs(J_jax - J_sp) / abs(J_sp) < 1e-8


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_montecarlo_sample_agrees(prob):
    tau, K = prob["tau"], prob["K"]
    study = mc.MonteCarloStudy(nominal=paper_design(beam_theory="euler_bernoulli"), K=K, tau=tau, W=5e-4 * jnp.eye(3), seed=5)
    f = jax.jit(study.sample_fn())
    for i in (0, 1):
        r = f(jnp.int32(i))
        s = sr.montecarlo_sample(sr.params_from_design(study.design(i)), np.asarray(K), tau, full=True)
        np.testing.assert_allclose(np.asarray(r["attenuation_db"]), s["attenuation_db"], rtol=0, atol=1e-8)
        np.testing.assert_allclose(np.asarray(r["rwa_attenuation_db"]), s["rwa_attenuation_db"], rtol=0, atol=1e-8)
        np.testing.assert_allclose(np.asarray(r["actuator_peak_v"]), s["actuator_peak_v"], rtol=1e-8)
        np.testing.assert_allclose(np.asarray(r["frequencies_hz"]), s["frequencies_hz"], rtol=1e-9)
        assert float(r["spectral_radius"]) == pytest.approx(s["spectral_radius"], rel=1e-9)
        att, rho = sr.montecarlo_sample(sr.params_from_design(study.design(i)), np.asarray(K), tau)
        np.testing.assert_array_equal(att, s["attenuation_db"])


def test_unstable_loop_has_no_stationary_rms():
    p = sr.paper_params()
    pl = sr.reduced_plant(p)
    K = np.full((4, 8, 8), 1e3)  # far beyond any stabilising gain
    rms, _, rho = sr.covariance(pl, K, 1.27e-4, 5e-4 * np.eye(3))
    assert rho >= 1 and np.all(np.isinf(rms))


def test_summary_statistics():
    s = bench.summary([5.0, 1.0, 3.0, 2.0, 4.0])
    assert (s["min"], s["q1"], s["median"], s["q3"], s["max"], s["n"]) == (1.0, 2.0, 3.0, 4.0, 5.0, 5)


def test_config_env_pins_or_clears_the_pools(monkeypatch):
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "7")
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true --xla_dump_to=/tmp/x")
    one = bench.config_env("one_thread")
    assert all(one[k] == "1" for k in bench.PIN_VARS)
    assert one["XLA_FLAGS"].split() == ["--xla_dump_to=/tmp/x", "--xla_cpu_multi_thread_eigen=false",
                                        "intra_op_parallelism_threads=1"]
    default = bench.config_env("default")
    assert not any(k in default for k in bench.PIN_VARS)
    assert default["XLA_FLAGS"] == "--xla_dump_to=/tmp/x"
    with pytest.raises(ValueError, match="config"):
        bench.config_env("two_threads")


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (5 s on the 2-core machine)
def test_gpu_request_without_accelerator_exits_cleanly():
    if jax.default_backend() != "cpu":
        pytest.skip("an accelerator is visible")
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "run.py"), "--device", "gpu"],
                       capture_output=True, text=True, timeout=120, env={**os.environ, "JAX_PLATFORMS": ""})
    assert p.returncode == 0, p.stderr[-2000:]
    assert "no accelerator" in p.stdout


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_harness_runs_tiny():
    """``--tiny``: one pinned configuration, forward, a loop Monte Carlo and dlyap (numbers not judged)."""
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "run.py"), "--tiny", "--json"],
                       capture_output=True, text=True, timeout=230)
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    for k in ("forward_speedup_vs_scipy", "montecarlo_speedup_vs_scipy", "ad_speedup_vs_fd", "optimize_step_ms",
              "grad_compile_s", "dlyap_n40_vs_scipy", "blas_threads"):
        assert k in res
    one = res["configs"]["one_thread"]
    assert res["blas_threads"] == 1 and one["threads"]["verified"]
    assert res["forward_speedup_vs_scipy"] > 0
    assert one["forward"]["cost_rel_diff"] < 1e-8
    loop = one["montecarlo"]["loop"]
    assert loop["stability_agrees"] and loop["attenuation_max_abs_diff_db"] < 1e-8
    assert one["dlyap"]["rel_diff_vs_scipy"] < 1e-10
    for key in ("min", "q1", "median", "q3", "max"):
        assert one["forward"]["timings"]["jaxplat_forward"][key] > 0
    assert len(res["load_average_start"]) == 3 and res["machine"]["cores"] >= 1


@pytest.fixture(scope="module")
def realistic():
    """The realistic workload of the benchmark (Monte Carlo evaluation plant, PPF and robust LQG)."""
    import realistic_bench as rb

    nominal, loop, comps = rb.workload()
    return rb, nominal, loop, comps, rb.loop_plant_arrays(nominal, loop)


@pytest.mark.slow  # the realistic fixture builds two plants (38 s): the 5-minute budget
def test_scipy_realistic_sampling_agrees(realistic):
    """ZOH and the Van Loan noise covariance by scipy.linalg.expm equal jaxplat's scaled Taylor sampling."""
    import scipy_realistic as spr

    from jaxplat.realistic import realistic_response

    rb, nominal, loop, comps, lp = realistic
    fs = realistic_response(nominal, comps["ppf"], loop).fs
    phi, gam, qd = spr.sample(lp["A"], lp["B"], lp["E"], lp["W"], lp["scale"], lp["delta"])
    for got, want in ((phi, fs.Phi), (gam, fs.Gamma), (qd, fs.Qd)):
        want = np.asarray(want)
        assert np.linalg.norm(got - want) / np.linalg.norm(want) < 1e-12
    np.testing.assert_array_equal(lp["C"], np.asarray(fs.C))


@pytest.mark.parametrize("controller", ["ppf", "lqg"])
@pytest.mark.slow  # the realistic fixture builds two plants (38 s): the 5-minute budget
def test_scipy_realistic_evaluation_agrees(realistic, controller):
    """The SciPy re-analysis (FE + eigh of every mode, expm, a Lyapunov solve) gives jaxplat's statistics."""
    import scipy_realistic as spr

    from jaxplat.realistic import realistic_response

    rb, nominal, loop, comps, lp = realistic
    comp = comps[controller]
    rr = realistic_response(nominal, comp, loop)
    ref = spr.evaluate(sr.params_from_design(nominal), nominal.n_sub, lp, rb.comp_arrays(comp), loop.delay_steps,
                       loop.N, loop.tau, loop.gain_margin)
    ag = rb.agreement(rr, ref)
    print(f"{controller}: jaxplat vs SciPy, largest relative differences {ag}")
    assert bool(rr.closed.stable) and ref["spectral_radius"] < 1.0
    assert ag["omega"] < 1e-6  # every mode of the FE model (102), Euler-Bernoulli on both sides
    assert ag["spectral_radius"] < 1e-10 and ag["decay"] < 1e-6 and ag["decay_2x"] < 1e-6
    assert ag["z_rms"] < 1e-8 and ag["u_rms"] < 1e-8 and ag["y_rms"] < 1e-8


@pytest.mark.slow  # the realistic fixture builds two plants (38 s): the 5-minute budget
def test_bilinear_dlyap_is_inaccurate_on_the_realistic_loop(realistic):
    """Why the reference solves the Lyapunov equation by doubling: SciPy's solve_discrete_lyapunov
    (bilinear, its choice for n > 10) leaves a large residual on these near-critical loops."""
    import scipy_realistic as spr

    rb, nominal, loop, comps, lp = realistic
    phi, gam, qd = spr.sample(lp["A"], lp["B"], lp["E"], lp["W"], lp["scale"], lp["delta"])
    Ac, Bc, Cc, Dc = spr.delayed(*rb.comp_arrays(comps["ppf"]), loop.delay_steps)
    A = spr._closed(phi, gam, lp["C"], Ac, Bc, Cc, Dc)
    s = np.concatenate([lp["scale"], np.ones(A.shape[0] - len(lp["scale"]))])
    At = A * (s[None, :] / s[:, None])
    Q = np.zeros_like(A)
    Q[:len(qd), :len(qd)] = qd / (s[:len(qd), None] * s[None, :len(qd)])

    def residual(X):
        return np.linalg.norm(At @ X @ At.T + Q - X) / np.linalg.norm(X)

    r_dbl = residual(spr.stein(At, Q))
    with np.errstate(all="ignore"), __import__("warnings").catch_warnings():
        __import__("warnings").simplefilter("ignore")
        r_bil = residual(spr.stein(At, Q, "bilinear"))
    print(f"Lyapunov residual: doubling {r_dbl:.1e}, solve_discrete_lyapunov {r_bil:.1e}")
    assert r_dbl < 1e-13 and r_bil > 1e3 * r_dbl
