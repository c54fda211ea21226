"""Benchmarks: jaxplat against a fair NumPy/SciPy reference, BLAS threads pinned.

Usage::

    python benchmarks/run.py --json        # full run (13 min on 2 shared, loaded cores)
    python benchmarks/run.py --quick       # fewer repeats and samples (< 5 min)
    python benchmarks/run.py --tiny        # the harness only (tests; numbers meaningless)
    python benchmarks/run.py --device gpu  # the jaxplat side on an accelerator (exits 0 without one)

Every configuration runs in its own subprocess whose environment fixes the thread
pools *before* NumPy, SciPy and jaxlib load their BLAS:

* ``one_thread`` (the headline): ``OPENBLAS_NUM_THREADS=OMP_NUM_THREADS=MKL_NUM_THREADS=1``
  and ``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1``;
* ``default``: those variables removed (the libraries' defaults), a second table.

The worker checks the setting at run time (``verify``: every loaded OpenBLAS asked for
its thread count through its own ``*_get_num_threads``, and the process's OS-thread
count).  Timings are ``min``, quartiles and ``median`` over ``repeats`` calls (the
jaxplat and SciPy calls of one comparison interleaved, ``jax.block_until_ready``
around every jaxplat call, everything warmed up first).

Measured (keys of the last JSON line with ``--json``):

* ``forward_speedup_vs_scipy``: SciPy forward (``scipy_reference.forward_cost``) /
  jaxplat jitted forward of the same scalar (assembly, eigensolver, 6-mode plant, ZOH,
  lifted POF cost), medians;
* ``montecarlo_speedup_vs_scipy``: per-sample SciPy loop
  (``scipy_reference.montecarlo_sample``, the designs sampled beforehand) / jaxplat
  :func:`jaxplat.runtime.batching.run_batched` with ``strategy="vmap"`` on one device; every
  strategy runs in its own process with a timeout, so a hang is reported as a hang;
* ``ad_speedup_vs_fd``: central differences of jaxplat's own jitted forward over every
  parameter the gradient gives (all design leaves and all gains) / one jitted
  gradient; one-sided differences reported beside it;
* ``optimize_step_ms``: one value-and-gradient of :func:`jaxplat.optim.merit` for the
  default ``jaxplat run optimize`` problem (``load_config("optimize")``);
* ``grad_compile_s``: lowering + XLA compile of the forward's gradient on the paper mesh
  (``compile`` also has n_sub = 1, 2, 4 with trace and compile apart);
* ``dlyap_n40_vs_scipy``: :func:`jaxplat.kernels.linalg.dlyap` forward + VJP over
  :func:`scipy.linalg.solve_discrete_lyapunov` forward, n = 40, random stable ``A``;
* ``blas_threads``: the thread count the headline configuration ran with (verified);
* ``realistic_eval_speedup_vs_scipy``: one platform on the realistic plant
  (:func:`jaxplat.realistic.realistic_response`: plant build, fast sampling, periodic
  covariance, decay rates) against ``scipy_realistic.evaluate``, the smallest ratio over
  the PPF bank and the robust H2 compensator on the Monte Carlo's evaluation plant and on
  the plant with every mode (``realistic_bench``);
* ``realistic_samples_per_s`` (``one_core``, ``all_cores``) and ``montecarlo_core_scaling``
  (their ratio): the realistic Monte Carlo sample through ``run_batched`` as ``jaxplat run
  montecarlo`` runs it, in a process pinned to one core and in one with every core.

* ``robust_step_s``, ``robust_compile_s``: one jitted value-and-gradient of the default
  ``jaxplat run robust`` merit (S = 16 sampled platforms, one thread) and its compile.
* ``cli_modal_cold_s``, ``cli_modal_warm_s``: wall time of the command ``python -m jaxplat
  modal`` in a fresh process, its compilation cache empty (cold) and filled by the first
  call (warm, median of the repeats); ``--no-cache`` beside them.

``--cli`` runs only the command-line section.

``--realistic`` runs only the realistic sections (the new keys; the others are None).

This is an entry point: it switches float64 on itself (the library never does).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

PIN_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
XLA_ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
CONFIGS = ("one_thread", "default")
TARGETS = dict(forward_speedup_vs_scipy=(">=", 2.0), montecarlo_speedup_vs_scipy=(">=", 5.0),
               ad_speedup_vs_fd=(">=", 100.0), optimize_step_ms=("<=", 30.0), grad_compile_s=("<=", 15.0),
               realistic_eval_speedup_vs_scipy=(">=", 10.0), montecarlo_core_scaling=(">=", 1.8),
               robust_step_s=("<=", 0.5), robust_compile_s=("<=", 20.0), cli_modal_cold_s=("<=", 10.0),
               cli_modal_warm_s=("<=", 3.0))
MODES = dict(  # repeats, Monte Carlo samples, n_sub of the compile table, dlyap n, worker timeout (s)
    tiny=dict(repeats=2, mc=2, n_subs=(), dlyap_n=12, strategies=("loop",), timeout=300, gradient=False,
              sections=("forward", "montecarlo", "dlyap")),
    quick=dict(repeats=5, mc=16, n_subs=(1, 2, 4), dlyap_n=40, strategies=("vmap",), timeout=900,
               default_sections=("forward", "dlyap"), realistic_mc=32,
               sections=("forward", "fd", "stages", "montecarlo", "dlyap", "optimize", "compile", "realistic",
                         "mc_cores", "robust", "cli")),
    full=dict(repeats=11, mc=32, n_subs=(1, 2, 4), dlyap_n=40, strategies=("vmap", "map", "loop"), timeout=1800,
              realistic_mc=64,
              sections=("forward", "fd", "stages", "montecarlo", "dlyap", "optimize", "compile", "realistic",
                        "mc_cores", "robust", "cli")),
    realistic=dict(repeats=5, mc=0, n_subs=(), dlyap_n=0, strategies=(), timeout=900, default_sections=(),
                   realistic_mc=64, sections=("realistic", "mc_cores", "robust")),
    cli=dict(repeats=5, mc=0, n_subs=(), dlyap_n=0, strategies=(), timeout=900, default_sections=(),
             sections=("cli",)),
)
#: sections repeated at the default thread counts (the second table)
DEFAULT_SECTIONS = ("forward", "montecarlo", "dlyap")
STRATEGY_TIMEOUT_S = 240.0


# --------------------------------------------------------------------------- environment
def config_env(config: str, device: str = "cpu") -> dict:
    """The environment of a worker: thread pools pinned (``one_thread``) or left alone."""
    env = dict(os.environ)
    for k in PIN_VARS:
        env.pop(k, None)
    flags = [f for f in env.get("XLA_FLAGS", "").split()
             if not f.startswith(("--xla_cpu_multi_thread_eigen", "intra_op_parallelism_threads"))]
    if config == "one_thread":
        env.update({k: "1" for k in PIN_VARS})
        flags += XLA_ONE_THREAD.split()
    elif config != "default":
        raise ValueError(f"config must be one of {CONFIGS}, got {config!r}")
    env["XLA_FLAGS"] = " ".join(flags)
    if device == "cpu":
        env["JAX_PLATFORMS"] = "cpu"
        # what jaxplat's entry points do (jaxplat.runtime.xla.configure): a one-thread XLA CPU
        # pool, so that vmapped LAPACK calls cannot deadlock (docs/batching.md)
        env["PJRT_NPROC"] = "1"
    else:
        env.pop("JAX_PLATFORMS", None)
    env["PYTHONPATH"] = os.pathsep.join([str(HERE.parent)] + [p for p in [env.get("PYTHONPATH")] if p])
    return env


def openblas_threads() -> dict:
    """``{library: threads}`` of every OpenBLAS mapped into this process (Linux; read-only)."""
    from jaxplat.runtime.process import blas_thread_counts

    return blas_thread_counts()


def verify_threads(config: str) -> dict:
    """What the worker actually runs with (called after NumPy, SciPy and jaxlib did LAPACK work)."""
    blas = openblas_threads()
    try:
        os_threads = len(os.listdir("/proc/self/task"))
    except OSError:
        os_threads = None
    ok = bool(blas) and all(v == 1 for v in blas.values()) if config == "one_thread" else True
    return dict(config=config, env={k: os.environ.get(k) for k in PIN_VARS + ("XLA_FLAGS", "JAX_PLATFORMS")},
                openblas=blas, os_threads=os_threads, verified=ok,
                blas_threads=(max(blas.values()) if blas else None))


def machine_info() -> dict:
    model = None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        nproc = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        nproc = os.cpu_count()
    return dict(cpu_model=model or platform.processor(), cores=nproc, cpu_count=os.cpu_count(),
                python=platform.python_version(), platform=platform.platform())


# --------------------------------------------------------------------------- timing
def summary(ts) -> dict:
    """min, quartiles, median, max and count of a list of seconds."""
    import numpy as np

    a = np.asarray(ts, dtype=float)
    q1, med, q3 = np.percentile(a, [25, 50, 75])
    return dict(min=float(a.min()), q1=float(q1), median=float(med), q3=float(q3), max=float(a.max()), n=int(a.size))


def interleaved(fns: dict, repeats: int) -> dict:
    """Time several zero-argument callables in turn, ``repeats`` rounds, after one warm-up each."""
    import jax

    for f in fns.values():
        jax.block_until_ready(f())
    ts = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f())
            ts[k].append(time.perf_counter() - t0)
    return {k: summary(v) for k, v in ts.items()}


# --------------------------------------------------------------------------- the problem
class Problem:
    """The benchmark problem: paper design (n_sub), the paper run's sampling and a DVF gain."""

    def __init__(self, n_sub: int = 1):
        import jax.numpy as jnp

        from jaxplat.control.pof import dvf_gains
        from jaxplat.control.sampling import sample
        from jaxplat.control.sampling_rule import choose_tau_N
        from jaxplat.design import paper_design
        from jaxplat.plant.statespace import reduced_plant

        self.n_sub = n_sub
        self.design = paper_design(n_sub, beam_theory="euler_bernoulli")
        red = reduced_plant(paper_design(1, beam_theory="euler_bernoulli"), 6)
        self.tau, self.N = choose_tau_N(red.plant, samples_per_period=40.0)
        s = sample(red.plant, self.tau, self.N)
        g = 0.5 / float(jnp.linalg.norm(red.plant.C @ s.Gamma_tau, ord=2))  # a gentle, stable DVF
        self.K = dvf_gains(self.N, 8, 8, g)
        self.q, self.r, self.w = 1e12, 0.5, 5e-4
        n = red.plant.n_states
        self.Q, self.R, self.W = self.q * jnp.eye(n), self.r * jnp.eye(8), self.w * jnp.eye(3)


def jax_objective(prob: Problem, eigensolver: str = "full"):
    """``f(design, K) -> POF cost`` (pure JAX): the benchmark's forward."""

    from jaxplat.control.pof import pof_cost
    from jaxplat.control.sampling import lifted_noise_covariance, sample
    from jaxplat.plant.statespace import projected_plant

    tau, N, Q, R, W = prob.tau, prob.N, prob.Q, prob.R, prob.W

    def f(design, K):
        plant = projected_plant(design, 6, eigensolver).plant
        s = sample(plant, tau, N)
        return pof_cost(K, s, plant.C, Q, R, X0=lifted_noise_covariance(s, W))

    return f


# --------------------------------------------------------------------------- sections
def bench_forward(prob: Problem, repeats: int, gradient: bool = True) -> dict:
    """jaxplat forward (and gradient) against the SciPy forward, interleaved."""
    import jax
    import numpy as np
    import scipy_reference as sr

    f = jax_objective(prob)
    t0 = time.perf_counter()
    fwd = jax.jit(f).lower(prob.design, prob.K).compile()
    c_fwd = time.perf_counter() - t0
    t0 = time.perf_counter()
    grad = jax.jit(jax.grad(f, argnums=(0, 1))).lower(prob.design, prob.K).compile() if gradient else None
    c_grad = time.perf_counter() - t0 if gradient else None
    p = sr.params_from_design(prob.design)
    K = np.asarray(prob.K)
    J_jax = float(fwd(prob.design, prob.K))
    J_sp = sr.forward_cost(p, K, prob.tau, prob.q, prob.r, prob.w, n_sub=prob.n_sub)
    fns = dict(jaxplat_forward=lambda: fwd(prob.design, prob.K),
               scipy_forward=lambda: sr.forward_cost(p, K, prob.tau, prob.q, prob.r, prob.w, n_sub=prob.n_sub))
    if gradient:
        fns["jaxplat_gradient"] = lambda: grad(prob.design, prob.K)
    t = interleaved(fns, repeats)
    return dict(timings=t, cost_jaxplat=J_jax, cost_scipy=J_sp, cost_rel_diff=abs(J_jax - J_sp) / abs(J_sp),
                compile_forward_s=c_fwd, compile_gradient_s=c_grad,
                forward_speedup_vs_scipy=t["scipy_forward"]["median"] / t["jaxplat_forward"]["median"],
                grad_over_forward=(t["jaxplat_gradient"]["median"] / t["jaxplat_forward"]["median"]
                                   if gradient else None))


def bench_fd(prob: Problem, repeats: int) -> dict:
    """Finite differences of jaxplat's own jitted forward over every gradient entry, vs one gradient.

    The forward takes the flat parameter vector (``ravel_pytree`` of ``(design, K)``), so a
    perturbation is one NumPy copy and one jitted call.  Steps: ``1e-6 |x_i|`` for design
    entries (``1e-6`` where ``x_i = 0``), a common ``1e-6 max|K|`` for the gains (the DVF
    start has exact zeros, and a step relative to those would be round-off).
    """
    import jax
    import numpy as np
    from jax.flatten_util import ravel_pytree

    f = jax_objective(prob)
    x0, unravel = ravel_pytree((prob.design, prob.K))
    n_design = ravel_pytree(prob.design)[0].size
    ff = jax.jit(lambda x: f(*unravel(x)))
    gf = jax.jit(jax.grad(lambda x: f(*unravel(x))))
    x0 = np.asarray(x0)
    n_p = x0.size
    h = 1e-6 * np.where(x0 != 0, np.abs(x0), 1.0)
    h[n_design:] = 1e-6 * np.max(np.abs(x0[n_design:]))
    E = np.eye(n_p)
    steps = [x0 + h[i] * E[i] for i in range(n_p)]
    steps_m = [x0 - h[i] * E[i] for i in range(n_p)]
    jax.block_until_ready(ff(x0))

    def central():
        return np.array([float(ff(a)) - float(ff(b)) for a, b in zip(steps, steps_m, strict=True)]) / (2 * h)

    def one_sided():
        f0 = float(ff(x0))
        return (np.array([float(ff(a)) for a in steps]) - f0) / h

    g = np.asarray(gf(x0))
    t = interleaved(dict(fd_central=central, fd_one_sided=one_sided, ad_gradient=lambda: gf(x0)), repeats)
    gc = central()
    sens_ad, sens_fd = x0 * g, x0 * gc  # relative sensitivities x dJ/dx (entries span 20 decades)
    d, k = slice(0, n_design), slice(n_design, None)
    ok = np.isfinite(gc)

    def normwise(a, b, s):
        m = ok[s]
        return float(np.linalg.norm(a[s][m] - b[s][m]) / np.linalg.norm(b[s][m])) if m.any() else None

    return dict(timings=t, n_parameters=int(n_p), n_design=int(n_design), n_gains=int(n_p - n_design),
                evaluations_central=2 * int(n_p), evaluations_one_sided=int(n_p) + 1,
                ad_speedup_vs_fd=t["fd_central"]["median"] / t["ad_gradient"]["median"],
                ad_speedup_vs_fd_one_sided=t["fd_one_sided"]["median"] / t["ad_gradient"]["median"],
                fd_nonfinite=int((~ok).sum()),
                ad_vs_fd_normwise_rel_diff_design_sensitivities=normwise(sens_fd, sens_ad, d),
                ad_vs_fd_normwise_rel_diff_gains=normwise(gc, g, k))


def bench_stages(prob: Problem, repeats: int) -> dict:
    """Where the forward time goes: jitted jaxplat stages and the SciPy stages."""
    import jax
    import numpy as np
    import scipy_reference as sr

    from jaxplat.control.pof import pof_cost
    from jaxplat.control.sampling import lifted_noise_covariance, sample
    from jaxplat.kernels.linalg import generalized_eigh_lowest
    from jaxplat.plant.statespace import projected_plant
    from jaxplat.structure.constraints import constrained_matrices

    d = prob.design
    Kc, Mc, _, _ = constrained_matrices(d)
    plant = projected_plant(d, 6, "full").plant
    s = sample(plant, prob.tau, prob.N)
    X0 = lifted_noise_covariance(s, prob.W)
    fa = jax.jit(lambda d: constrained_matrices(d)[:2])
    fe = jax.jit(generalized_eigh_lowest)
    fm = jax.jit(lambda d: projected_plant(d, 6, "full").plant)
    fs = jax.jit(lambda p: sample(p, prob.tau, prob.N))
    fc = jax.jit(lambda K, s, X0: pof_cost(K, s, plant.C, prob.Q, prob.R, X0=X0))
    jx = interleaved(dict(assembly_constraints=lambda: fa(d), eigensolver_all_modes=lambda: fe(Kc, Mc),
                          plant_total=lambda: fm(d), sampling_expm=lambda: fs(plant),
                          lifted_cost_dlyap=lambda: fc(prob.K, s, X0)), repeats)
    p = sr.params_from_design(d)
    K = np.asarray(prob.K)
    Kf, Mf, _, _, xyz, nn = sr.assemble(p, d.n_sub)
    Kc_, Mc_, _ = sr.constrain(p, Kf, Mf, xyz, nn)
    pl = sr.reduced_plant(p, 6, d.n_sub)
    n = pl["A"].shape[0]
    sp = interleaved(dict(
        assembly=lambda: sr.assemble(p, d.n_sub), constraints=lambda: sr.constrain(p, Kf, Mf, xyz, nn),
        eigensolver_6_of_n_inverse=lambda: sr.modes(Kc_, Mc_, 6, "inverse"),
        eigensolver_6_of_n_direct=lambda: sr.modes(Kc_, Mc_, 6, "direct"),
        plant_total=lambda: sr.reduced_plant(p, 6, d.n_sub),
        sampling_expm=lambda: sr.sample(pl["A"], pl["B"], pl["E"], prob.tau, prob.N),
        lifted_cost_dlyap=lambda: sr.pof_cost(pl, K, prob.tau, prob.q * np.eye(n), prob.r * np.eye(8),
                                              prob.w * np.eye(3))), repeats)
    return dict(jaxplat=jx, scipy=sp, dof=int(Kc.shape[0]))


def bench_montecarlo(n: int, repeats: int, strategies, timeout: float) -> dict:
    """Each batched strategy in its own process (timeout: a hang is reported as a hang)."""
    out = {}
    for strat in strategies:
        print(f"    strategy {strat} ...", file=sys.stderr, flush=True)
        cmd = [sys.executable, str(Path(__file__).resolve()), "--_mc", strat, "--_n", str(n),
               "--_repeats", str(repeats)]
        t0 = time.perf_counter()
        try:
            p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=dict(os.environ))
        except subprocess.TimeoutExpired:
            out[strat] = dict(error=f"hung: no result after {timeout:.0f} s (killed)", hung=True)
            continue
        lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
        if p.returncode != 0 or not lines:
            out[strat] = dict(error=f"exit status {p.returncode}: {p.stderr.strip().splitlines()[-1:]}",
                              wall_s=time.perf_counter() - t0)
            continue
        out[strat] = json.loads(lines[-1])
    return out


def mc_worker(strategy: str, n: int, repeats: int) -> dict:
    """One strategy: jaxplat ``run_batched`` and the SciPy loop on the same designs, interleaved."""
    import jax
    import numpy as np
    import scipy_reference as sr

    from jaxplat import montecarlo as mc
    from jaxplat.runtime.batching import run_batched

    prob = Problem(1)
    study = mc.MonteCarloStudy(nominal=prob.design, K=prob.K, tau=prob.tau, W=prob.W)
    fn = study.sample_fn()
    params = [sr.params_from_design(study.design(i)) for i in range(n)]
    K = np.asarray(prob.K)
    state = {}

    def jx():
        res, tm = run_batched(fn, n, chunk=n, strategy=strategy, batch_size=1, progress=False,
                              watchdog_s=None, timeout_s=None)
        state["res"], state["compile_s"] = res, state.get("compile_s", tm["compile_s"])
        state["ran"] = tm["strategy"]  # what ran: run_batched falls back from vmap where it could hang
        return tm["run_s"]

    def sp():
        t0 = time.perf_counter()
        state["sp"] = [sr.montecarlo_sample(q, K, prob.tau, prob.w, full=True) for q in params]
        return time.perf_counter() - t0

    jx()  # compiles (run_batched compiles on every call: its run_s excludes that)
    sp()
    tj, ts = [], []
    for _ in range(repeats):
        tj.append(jx() / n)
        ts.append(sp() / n)
    res, spr = state["res"], state["sp"]
    stable = np.asarray(res["stable"], dtype=bool)
    att_sp = np.array([s["attenuation_db"] for s in spr])
    rwa_sp = np.array([s["rwa_attenuation_db"] for s in spr])
    both = stable & np.array([s["stable"] for s in spr])

    def maxdiff(a, b):
        return float(np.max(np.abs(a[both] - np.asarray(b)[both]))) if both.any() else None

    sj, ss = summary(tj), summary(ts)
    return dict(strategy=strategy, ran_strategy=state["ran"], samples=n, devices=len(jax.devices()),
                compile_s=state["compile_s"],
                per_sample_jaxplat=sj, per_sample_scipy=ss, speedup_vs_scipy=ss["median"] / sj["median"],
                samples_stable=int(stable.sum()),
                stability_agrees=bool(np.array_equal(stable, np.array([s["stable"] for s in spr]))),
                attenuation_max_abs_diff_db=maxdiff(att_sp, res["attenuation_db"]),
                rwa_attenuation_max_abs_diff_db=maxdiff(rwa_sp, res["rwa_attenuation_db"]),
                threads=verify_threads(os.environ.get("_JAXPLAT_BENCH_CONFIG", "?")))


def bench_mc_cores(n: int, timeout: float) -> dict:
    """The realistic Monte Carlo throughput pinned to one core and on every core (own processes)."""
    import numpy as np

    out = {}
    for name in ("one_core", "all_cores"):
        print(f"    realistic Monte Carlo, {name} ...", file=sys.stderr, flush=True)
        cmd = [sys.executable, str(Path(__file__).resolve()), "--_mc_cores", name, "--_n", str(n)]
        try:
            p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=dict(os.environ))
        except subprocess.TimeoutExpired:
            out[name] = dict(error=f"no result after {timeout:.0f} s (killed)")
            continue
        lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
        if p.returncode != 0 or not lines:
            out[name] = dict(error=f"exit status {p.returncode}: {p.stderr.strip().splitlines()[-1:]}")
            continue
        out[name] = json.loads(lines[-1])
    ok = all("samples_per_s" in out[k] for k in out)
    if ok:
        a, b = (np.asarray(out[k].pop("spectral_radius")) for k in ("one_core", "all_cores"))
        out["spectral_radius_max_rel_diff"] = float(np.max(np.abs(a - b) / np.abs(a)))
        out["montecarlo_core_scaling"] = out["all_cores"]["samples_per_s"] / out["one_core"]["samples_per_s"]
    return out


def bench_dlyap(n: int, repeats: int) -> dict:
    """jaxplat ``dlyap`` forward + VJP against SciPy's forward, random stable A (seeded)."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import scipy.linalg as sla

    from jaxplat.kernels.linalg import dlyap

    rng = np.random.default_rng(0)
    a = rng.standard_normal((n, n))
    a *= 0.9 / np.max(np.abs(np.linalg.eigvals(a)))
    b = rng.standard_normal((n, n))
    q = b @ b.T
    xbar = rng.standard_normal((n, n))
    aj, qj, xj = jnp.asarray(a), jnp.asarray(q), jnp.asarray(xbar)
    fwd = jax.jit(dlyap)

    def _fv(a, q, xb):
        x, vjp = jax.vjp(dlyap, a, q)
        return x, vjp(xb)

    fv = jax.jit(_fv)
    t0 = time.perf_counter()
    jax.block_until_ready(fv(aj, qj, xj))
    c = time.perf_counter() - t0
    t = interleaved(dict(jaxplat_forward=lambda: fwd(aj, qj), jaxplat_forward_vjp=lambda: fv(aj, qj, xj),
                         scipy_forward=lambda: sla.solve_discrete_lyapunov(a, q)), repeats)
    x_sp = sla.solve_discrete_lyapunov(a, q)
    rel = float(np.linalg.norm(np.asarray(fwd(aj, qj)) - x_sp) / np.linalg.norm(x_sp))
    return dict(n=n, timings=t, compile_forward_vjp_s=c, rel_diff_vs_scipy=rel,
                ratio=t["jaxplat_forward_vjp"]["median"] / t["scipy_forward"]["median"],
                ratio_forward_only=t["jaxplat_forward"]["median"] / t["scipy_forward"]["median"])


def bench_optimize(repeats: int) -> dict:
    """One value-and-gradient of the default ``jaxplat run optimize`` merit, and its stages."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxplat import optim as o
    from jaxplat.app import config as cfgmod
    from jaxplat.app.studies.optimize import problem_from_config
    from jaxplat.control.pof import dvf_gains
    from jaxplat.kernels.linalg import dlyap

    cfg = cfgmod.load_config("optimize")
    prob, limits = problem_from_config(cfg)
    dt = prob.base.geometry.radius.dtype
    K0 = dvf_gains(prob.N, 8, 8, float(cfgmod.get(cfg, "optimize.initial_gain"))).astype(dt)
    p0 = o.init_params(prob.base, K0, mode=cfgmod.get(cfg, "optimize.mode"))
    lam, mu = jnp.zeros(len(o.CONSTRAINT_NAMES), dtype=dt), jnp.asarray(float(cfgmod.get(cfg, "optimize.mu0")), dt)
    vg = jax.jit(jax.value_and_grad(o.merit, has_aux=True))
    t0 = time.perf_counter()
    jax.block_until_ready(vg(p0, lam, mu, prob, limits))
    c = time.perf_counter() - t0
    design = o.to_design(p0, prob.base)
    K = o.gains_of(p0)
    fwd = jax.jit(o.evaluate)
    dpart = jax.jit(o.design_part)
    model, _, _ = dpart(design, prob, limits)
    cpart = jax.jit(o.control_part)
    plant = o.truncate(model, prob.n_modes)[0]
    n_loop = plant.n_states + (0 if prob.filt is None else int(prob.filt.Af.shape[0]))
    rng = np.random.default_rng(1)
    a = rng.standard_normal((n_loop, n_loop))
    a = jnp.asarray(a * 0.9 / np.max(np.abs(np.linalg.eigvals(a))))
    qq = jnp.asarray(np.eye(n_loop))
    dl = jax.jit(lambda a, q: jax.vjp(dlyap, a, q)[1](q))
    t = interleaved(dict(value_and_grad=lambda: vg(p0, lam, mu, prob, limits),
                         evaluate_forward=lambda: fwd(design, K, prob, limits),
                         design_part_forward=lambda: dpart(design, prob, limits),
                         control_part_forward=lambda: cpart(model, design, K, prob, limits),
                         dlyap_loop_size_forward_vjp=lambda: dl(a, qq)), repeats)
    (val, _), g = vg(p0, lam, mu, prob, limits)
    finite = bool(np.isfinite(float(val)) and all(np.all(np.isfinite(np.asarray(x)))
                                                  for x in jax.tree_util.tree_leaves(g)))
    return dict(timings=t, compile_s=c, merit=float(val), gradient_finite=finite, loop_states=int(n_loop),
                n_modes=int(prob.n_modes), stability_orders=[int(r) for r in prob.stab_orders],
                optimize_step_ms=1e3 * t["value_and_grad"]["median"])


def bench_compile(n_subs, repeats: int) -> list:
    """Trace+lower and XLA compile of the forward's gradient per n_sub, and the HLO size."""
    import jax

    from jaxplat.structure.constraints import constrained_matrices

    base = Problem(1)
    rows = []
    for ns in n_subs:
        prob = Problem.__new__(Problem)
        prob.__dict__.update(base.__dict__)
        from jaxplat.design import paper_design

        prob.design, prob.n_sub = paper_design(ns, beam_theory="euler_bernoulli"), ns
        f = jax_objective(prob)
        g = jax.jit(jax.grad(f, argnums=(0, 1)))
        t0 = time.perf_counter()
        low = g.lower(prob.design, prob.K)
        t1 = time.perf_counter()
        comp = low.compile()
        t2 = time.perf_counter()
        hlo = low.as_text()
        run = interleaved(dict(gradient=lambda comp=comp, d=prob.design, k=prob.K: comp(d, k)), max(1, repeats // 2))
        rows.append(dict(n_sub=ns, dof=int(constrained_matrices(prob.design)[3].n_dof), trace_lower_s=t1 - t0,
                         xla_compile_s=t2 - t1, grad_compile_s=t2 - t0, stablehlo_lines=hlo.count("\n"),
                         gradient=run["gradient"]))
        print(f"    n_sub={ns}: compile {t2 - t0:.1f} s (trace {t1 - t0:.1f} s)", file=sys.stderr, flush=True)
    return rows


def bench_cli(repeats: int) -> dict:
    """Wall time of ``python -m jaxplat modal`` in fresh processes: the compilation cache empty
    (cold), then filled by that call (warm), and with ``--no-cache``."""
    import tempfile

    import numpy as np

    def once(env, *extra):
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, "-m", "jaxplat", "modal", *extra], capture_output=True, text=True,
                           env=env, timeout=600)
        dt = time.perf_counter() - t0
        if p.returncode != 0:
            raise RuntimeError(f"jaxplat modal exited {p.returncode}: {p.stderr.strip().splitlines()[-1:]}")
        return dt

    with tempfile.TemporaryDirectory(prefix="jaxplat-bench-cache-") as tmp:
        env = dict(os.environ)
        env.pop("JAXPLAT_NO_CACHE", None)
        env["JAXPLAT_CACHE_DIR"] = tmp
        cold = once(env)
        warm = [once(env) for _ in range(repeats)]
        nocache = [once(env, "--no-cache") for _ in range(max(1, repeats // 2))]
        n_files = sum(len(f) for _, _, f in os.walk(tmp))
    return dict(cli_modal_cold_s=cold, cli_modal_warm_s=float(np.median(warm)), warm=summary(warm),
                no_cache=summary(nocache), cache_files=n_files)


# --------------------------------------------------------------------------- worker / orchestrator
def worker(config: str, mode: str, device: str, sections) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np
    import scipy.linalg as sla

    m = MODES[mode]
    # LAPACK work on both sides first, so that every BLAS is loaded before it is checked
    sla.eigh(np.eye(4) * 2.0)
    jax.block_until_ready(jax.numpy.linalg.eigh(jax.numpy.eye(4) * 2.0))
    if device == "gpu" and jax.default_backend() == "cpu":
        return dict(error="no accelerator visible to JAX")
    os.environ["_JAXPLAT_BENCH_CONFIG"] = config  # read by the Monte Carlo sub-processes
    res = dict(config=config, mode=mode, load_average_start=list(os.getloadavg()),
               jax=jax.__version__, jaxlib=getattr(__import__("jaxlib"), "__version__", None),
               numpy=np.__version__, scipy=__import__("scipy").__version__,
               backend=jax.default_backend(), devices=[str(d) for d in jax.devices()])
    res["threads"] = verify_threads(config)
    r = m["repeats"]
    prob = Problem(1)
    res.update(tau=prob.tau, N=prob.N)
    steps = dict(forward=lambda: bench_forward(prob, r, m.get("gradient", True)), fd=lambda: bench_fd(prob, max(1, r // 3)),
                 stages=lambda: bench_stages(prob, r),
                 montecarlo=lambda: bench_montecarlo(m["mc"], max(2, r // 2), m["strategies"], STRATEGY_TIMEOUT_S),
                 dlyap=lambda: bench_dlyap(m["dlyap_n"], r), optimize=lambda: bench_optimize(r),
                 compile=lambda: bench_compile(m["n_subs"], r),
                 realistic=lambda: __import__("realistic_bench").bench_realistic(r),
                 mc_cores=lambda: bench_mc_cores(m.get("realistic_mc", 8), STRATEGY_TIMEOUT_S),
                 robust=lambda: __import__("realistic_bench").bench_robust_step(max(2, r // 2)),
                 cli=lambda: bench_cli(r))
    for name in sections:
        print(f"  [{config}] {name} ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        res[name] = steps[name]()
        print(f"  [{config}] {name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    res["threads_end"] = verify_threads(config)
    res["load_average_end"] = list(os.getloadavg())
    return res


def run_config(config: str, mode: str, device: str, sections) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--_worker", config, "--_mode", mode, "--device", device,
           "--_sections", ",".join(sections)]
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=MODES[mode]["timeout"],
                           env=config_env(config, device))
    except subprocess.TimeoutExpired as e:
        return dict(config=config, error=f"no result after {e.timeout:.0f} s (killed)")
    sys.stderr.write(p.stderr if p.returncode else "".join(ln + "\n" for ln in p.stderr.splitlines()
                                                            if ln.startswith("  ")))
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        return dict(config=config, error=f"exit status {p.returncode}: {p.stderr.strip().splitlines()[-1:]}")
    out = json.loads(lines[-1])
    out["wall_s"] = time.perf_counter() - t0
    return out


def headline(one: dict) -> dict:
    """The issue's keys from the one-thread configuration (None where not measured)."""
    mc = one.get("montecarlo", {}).get("vmap", {})
    comp = [row for row in one.get("compile", []) if row["n_sub"] == 1]
    return dict(
        forward_speedup_vs_scipy=one.get("forward", {}).get("forward_speedup_vs_scipy"),
        montecarlo_speedup_vs_scipy=mc.get("speedup_vs_scipy"),
        ad_speedup_vs_fd=one.get("fd", {}).get("ad_speedup_vs_fd"),
        optimize_step_ms=one.get("optimize", {}).get("optimize_step_ms"),
        grad_compile_s=comp[0]["grad_compile_s"] if comp else one.get("forward", {}).get("compile_gradient_s"),
        dlyap_n40_vs_scipy=(one["dlyap"]["ratio"] if one.get("dlyap", {}).get("n") == 40 else None),
        blas_threads=one.get("threads", {}).get("blas_threads"),
        realistic_eval_speedup_vs_scipy=one.get("realistic", {}).get("realistic_eval_speedup_vs_scipy"),
        montecarlo_core_scaling=one.get("mc_cores", {}).get("montecarlo_core_scaling"),
        robust_step_s=one.get("robust", {}).get("robust_step_s"),
        robust_compile_s=one.get("robust", {}).get("robust_compile_s"),
        cli_modal_cold_s=one.get("cli", {}).get("cli_modal_cold_s"),
        cli_modal_warm_s=one.get("cli", {}).get("cli_modal_warm_s"),
        realistic_samples_per_s=({k: one["mc_cores"][k].get("samples_per_s") for k in ("one_core", "all_cores")}
                                 if "mc_cores" in one else None),
    )


def _ms(s) -> str:
    return "-" if s is None else (f"{s * 1e3:.2f} ms" if s < 1 else f"{s:.2f} s")


def print_report(res: dict) -> None:
    print(f"machine: {res['machine']['cores']} cores, {res['machine']['cpu_model']}; load average "
          f"{res['load_average_start']} -> {res['load_average_end']}")
    for cfg in res["configs"]:
        r = res["configs"][cfg]
        print(f"\n== {cfg} ({'HEADLINE: ' if cfg == 'one_thread' else ''}threads {r.get('threads', {}).get('openblas')}"
              f", verified {r.get('threads', {}).get('verified')}, os threads {r.get('threads', {}).get('os_threads')})")
        if "error" in r:
            print("  error:", r["error"])
            continue
        for sec in ("forward", "stages", "dlyap", "optimize", "fd"):
            for k, v in r.get(sec, {}).get("timings", {}).items():
                print(f"  {sec:9s} {k:30s} median {_ms(v['median']):>10s}  min {_ms(v['min']):>10s}  "
                      f"q1-q3 {_ms(v['q1'])} - {_ms(v['q3'])}  (n={v['n']})")
        for side in ("jaxplat", "scipy"):
            for k, v in r.get("stages", {}).get(side, {}).items():
                print(f"  stage     {side:8s} {k:28s} median {_ms(v['median']):>10s}  min {_ms(v['min'])}")
        for k, v in r.get("montecarlo", {}).items():
            if "error" in v:
                print(f"  montecarlo {k:6s} {v['error']}")
            else:
                print(f"  montecarlo {k:6s} per sample jaxplat {_ms(v['per_sample_jaxplat']['median'])}, scipy "
                      f"{_ms(v['per_sample_scipy']['median'])}, speedup {v['speedup_vs_scipy']:.2f} "
                      f"(compile {v['compile_s']:.1f} s, att. diff {v['attenuation_max_abs_diff_db']})")
        for row in r.get("compile", []):
            print(f"  compile n_sub={row['n_sub']} ({row['dof']} DOF): {row['grad_compile_s']:.1f} s (trace+lower "
                  f"{row['trace_lower_s']:.1f} s, XLA {row['xla_compile_s']:.1f} s, {row['stablehlo_lines']} "
                  f"StableHLO lines), gradient {_ms(row['gradient']['median'])}")
        for plant, pr in r.get("realistic", {}).items():
            if not isinstance(pr, dict):
                continue
            print(f"  realistic {plant}: {pr['n_modes_exact']} of {pr['n_modes']} modes exact, "
                  f"{pr['plant_states']} plant states, {pr['squarings']} squarings")
            for c, v in pr["controllers"].items():
                t = v["timings"]
                print(f"    {c}: {v['loop_states']} loop states; jaxplat {_ms(t['jaxplat']['median'])}, scipy "
                      f"{_ms(t['scipy']['median'])} (loop only {_ms(t['scipy_loop_only']['median'])}, bilinear "
                      f"dlyap {_ms(t['scipy_loop_only_bilinear_dlyap']['median'])}); speedup "
                      f"{v['speedup_vs_scipy']:.2f}; agreement z {v['agreement']['z_rms']:.1e}")
            for c, stages in pr["profile"].items():
                print(f"    profile {c}: " + ", ".join(
                    f"{k} {_ms(x['median_s'])}" + (f" ({x['gflop_per_s']:.2f} GFLOP/s)" if x["gflop_per_s"] else "")
                    for k, x in stages.items()))
        for k, v in r.get("mc_cores", {}).items():
            if isinstance(v, dict):
                print(f"  realistic Monte Carlo {k}: " + (v["error"] if "error" in v else
                      f"{v['samples_per_s']:.1f} samples/s on {v['devices']} device(s) ({v['strategy']}, "
                      f"compile {v['compile_s']:.1f} s)"))
    print("\nheadline (one thread; target):")
    for k, v in res["headline"].items():
        op, tv = TARGETS.get(k, (None, None))
        met = res["targets_met"].get(k)
        vs = "-" if v is None else (str({a: round(b, 2) for a, b in v.items()}) if isinstance(v, dict)
                                    else f"{v:10.4g}")
        print(f"  {k:30s} {vs}" + (f"   ({op} {tv:g}) "
              f"{'met' if met else 'MISSED' if met is not None else 'not measured'}" if op else ""))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="fewer repeats and samples (< 5 min)")
    g.add_argument("--tiny", action="store_true", help="the harness only, one configuration (tests)")
    g.add_argument("--realistic", action="store_true",
                   help="only the realistic workload and the Monte Carlo core scaling (the new keys)")
    g.add_argument("--cli", action="store_true", help="only the command line's start-up (jaxplat modal)")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    ap.add_argument("--device", choices=("cpu", "gpu"), default="cpu")
    ap.add_argument("--out", default=None, help="also write the JSON to this file")
    ap.add_argument("--_worker", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--_mode", default="full", help=argparse.SUPPRESS)
    ap.add_argument("--_sections", default="", help=argparse.SUPPRESS)
    ap.add_argument("--_mc", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--_mc_cores", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--_n", type=int, default=8, help=argparse.SUPPRESS)
    ap.add_argument("--_repeats", type=int, default=2, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a._mc_cores:
        import realistic_bench

        print(json.dumps(realistic_bench.mc_cores_worker(a._n, a._mc_cores == "one_core"), default=float))
        return 0
    if a._mc:
        import jax

        jax.config.update("jax_enable_x64", True)
        print(json.dumps(mc_worker(a._mc, a._n, a._repeats)))
        return 0
    if a._worker:
        print(json.dumps(worker(a._worker, a._mode, a.device, [s for s in a._sections.split(",") if s])))
        return 0
    mode = ("tiny" if a.tiny else "quick" if a.quick else "realistic" if a.realistic else "cli" if a.cli
            else "full")
    if a.device == "gpu":
        probe = subprocess.run([sys.executable, "-c", "import jax; print(jax.default_backend())"],
                               capture_output=True, text=True, env=config_env("default", "gpu"))
        if probe.stdout.strip() in ("", "cpu"):
            print("--device gpu: no accelerator is visible to JAX on this machine; nothing measured.")
            return 0
    t0 = time.perf_counter()
    res = dict(machine=machine_info(), mode=mode, device=a.device, load_average_start=list(os.getloadavg()),
               started_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), configs={})
    configs = ("one_thread",) if mode in ("tiny", "realistic", "cli") else CONFIGS
    for cfg in configs:
        secs = MODES[mode]["sections"] if cfg == "one_thread" else MODES[mode].get("default_sections",
                                                                                    DEFAULT_SECTIONS)
        print(f"configuration {cfg}: {', '.join(secs)} ...", file=sys.stderr, flush=True)
        res["configs"][cfg] = run_config(cfg, mode, a.device, secs)
    res["load_average_end"] = list(os.getloadavg())
    res["wall_time_s"] = time.perf_counter() - t0
    res["headline"] = headline(res["configs"]["one_thread"])
    vm = res["configs"]["one_thread"].get("montecarlo", {}).get("vmap", {})
    if "error" in vm:  # the headline Monte Carlo strategy hung or failed: say so beside the None
        res["headline_notes"] = dict(montecarlo_speedup_vs_scipy=f"vmap: {vm['error']}")
    res["targets_met"] = {k: (None if res["headline"].get(k) is None else
                              (res["headline"][k] >= v if op == ">=" else res["headline"][k] <= v))
                          for k, (op, v) in TARGETS.items()}
    print_report(res)
    for k, v in res.get("headline_notes", {}).items():
        print(f"  note: {k}: {v}")
    res.update(res["headline"])
    if a.out:
        Path(a.out).write_text(json.dumps(res, indent=1, default=float) + "\n")
    if a.json:
        print(json.dumps(res, default=float))
    failed = [c for c, r in res["configs"].items() if "error" in r]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
