"""The NumPy/SciPy reference (benchmarks/scipy_reference.py) agrees with jaxplat."""

import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplat import montecarlo as mc
from jaxplat.design import paper_design
from jaxplat.modal import modes
from jaxplat.pof import pof_cost
from jaxplat.runtime import set_blas_threads

set_blas_threads(1)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import scipy_reference as sr  # noqa: E402


@pytest.fixture(scope="module")
def prob(paper_dvf):
    return paper_dvf


def test_reference_shares_no_code_with_jaxplat():
    src = (ROOT / "benchmarks" / "scipy_reference.py").read_text()
    assert "import jaxplat" not in src and "from jaxplat" not in src and "import jax" not in src


def test_frequencies_agree(prob):
    fj = np.asarray(modes(paper_design(), 6).frequencies_hz)
    p = sr.params_from_design(paper_design())
    f_inv = sr.reduced_plant(p, 6, 1, "inverse")["omega"] / (2 * np.pi)
    f_dir = sr.reduced_plant(p, 6, 1, "direct")["omega"] / (2 * np.pi)
    err_inv = np.max(np.abs(f_inv - fj) / fj)
    err_dir = np.max(np.abs(f_dir - fj) / fj)
    print(f"frequency rel. diff: inverse eigh {err_inv:.2e}, direct eigh {err_dir:.2e}")
    assert err_inv < 1e-8
    # the direct form scipy.linalg.eigh(K, M) loses relative accuracy at the low end
    # (omega^2 spans 8e4 .. 2e13): measured ~1.1e-8, documented in docs/performance.md
    assert err_dir < 1e-7


def test_pof_cost_agrees(prob):
    red, tau, N, K, s = prob["red"], prob["tau"], prob["N"], prob["K"], prob["sys"]
    W = 5e-4 * jnp.eye(3)
    X0 = s.Gamma_w_lift @ jnp.kron(jnp.eye(N), W / s.delta) @ s.Gamma_w_lift.T
    n = red.plant.n_states
    J_jax = float(pof_cost(K, s, red.plant.C, 1e12 * jnp.eye(n), 0.5 * jnp.eye(8), X0=X0))
    J_sp = sr.forward_cost(sr.params_from_design(paper_design()), np.asarray(K), tau)
    print(f"POF cost: jaxplat {J_jax:.15e} scipy {J_sp:.15e} rel {abs(J_jax - J_sp) / J_sp:.2e}")
    assert abs(J_jax - J_sp) / abs(J_sp) < 1e-8


@pytest.mark.timeout(180)
def test_montecarlo_sample_agrees(prob):
    tau, K = prob["tau"], prob["K"]
    study = mc.MonteCarloStudy(nominal=paper_design(), K=K, tau=tau, W=5e-4 * jnp.eye(3), seed=5)
    f = jax.jit(study.sample_fn())
    for i in (0, 1):
        r = f(jnp.int32(i))
        att, rho = sr.montecarlo_sample(sr.params_from_design(study.design(i)), np.asarray(K), tau)
        np.testing.assert_allclose(np.asarray(r["attenuation_db"]), att, rtol=0, atol=1e-8)
        assert float(r["spectral_radius"]) == pytest.approx(rho, rel=1e-9)


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_benchmark_quick_runs(tmp_path):
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "run.py"), "--quick", "--json", "--no-fd",
                        "--mc-samples", "8", "--repeats", "2"], capture_output=True, text=True, timeout=1700)
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    for k in ("forward_speedup_vs_scipy", "grad_over_forward", "montecarlo_speedup_vs_scipy", "compile_s"):
        assert res[k] > 0
    assert res["core"]["cost_rel_diff"] < 1e-8
