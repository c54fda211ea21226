"""Benchmarks: jaxplat against a NumPy/SciPy reference of the same model, side by side.

Usage::

    python benchmarks/run.py            # full run (several minutes on 2 cores)
    python benchmarks/run.py --quick    # n_sub up to 4, fewer repeats (~3-5 min)
    python benchmarks/run.py --json     # also print one JSON object as the last line

Measured in one process, medians of repeats (``jax.block_until_ready`` around every
jaxplat call):

* ``forward_speedup_vs_scipy``: SciPy forward (assembly, eigh, reduction, ZOH, lifted POF
  cost) / jaxplat jitted forward of the same scalar;
* ``grad_over_forward``: jaxplat gradient of that cost w.r.t. every design leaf and every
  gain / forward;
* ``ad_speedup_vs_fd``: SciPy central finite differences over the same parameters (the
  reduced plant is reused for the gain perturbations, as a careful SciPy user would) /
  jaxplat gradient.  The reference supports full piezo coverage only, so the 16 coverage
  leaves (start, extent) are not perturbed; the FD time is scaled by the parameter count
  (``fd_time_measured_s`` is what ran);
* ``montecarlo_speedup_vs_scipy``: per-sample time of a SciPy loop (assembly, eigh,
  reduction, stationary covariance open and closed) / jaxplat batched
  (:func:`jaxplat.batching.run_batched`);
* ``compile_s``: first-call compile of the forward and of the gradient (the larger; both
  reported);
* a mesh-subdivision table (n_sub 1..16: DOF, forward and gradient time with the full
  eigensolver and with :func:`jaxplat.subspace.subspace_eigh`, and the eigensolvers
  alone);
* vmap vs lax.map vs loop per-sample Monte Carlo times;
* a stage profile of both forwards.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

TARGETS = dict(forward_speedup_vs_scipy=(">=", 1.0), grad_over_forward=("<=", 5.0),
               ad_speedup_vs_fd=(">=", 100.0), montecarlo_speedup_vs_scipy=(">=", 5.0),
               compile_s=("<=", 15.0))


def machine_info() -> dict:
    import jax
    import numpy as np
    import scipy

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
    except AttributeError:  # pragma: no cover
        nproc = os.cpu_count()
    return dict(nproc=nproc, cpu_model=model or platform.processor(), jax=jax.__version__,
                jaxlib=getattr(__import__("jaxlib"), "__version__", None), numpy=np.__version__,
                scipy=scipy.__version__, python=platform.python_version(),
                devices=[str(d) for d in jax.devices()], load_average=list(os.getloadavg()))


def _median_time(fn, repeats, warm=True):
    import jax

    if warm:
        jax.block_until_ready(fn())
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def _np_time(fn, repeats):
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


class Problem:
    """The benchmark problem: a design, sampling (tau, N), weights and DVF gains K."""

    def __init__(self, n_sub=1):
        import jax.numpy as jnp

        from jaxplat.design import paper_design
        from jaxplat.discrete import choose_tau_N, sample
        from jaxplat.pof import best_dvf_gain
        from jaxplat.statespace import reduced_plant

        self.design = paper_design(n_sub)
        red = reduced_plant(paper_design(1), 6)
        self.tau, self.N = choose_tau_N(red.plant, samples_per_period=40.0)
        self.q, self.r, self.w = 1e12, 0.5, 5e-4
        n, m = red.plant.n_states, red.plant.n_inputs
        self.Q, self.R, self.W = self.q * jnp.eye(n), self.r * jnp.eye(m), self.w * jnp.eye(3)
        sys_ = sample(red.plant, self.tau, self.N)
        self.K = best_dvf_gain(sys_, red.plant.C, self.Q, self.R).K


def jax_objective(prob: Problem, eigensolver="full"):
    """``f(design, K) -> POF cost`` (pure JAX)."""
    import jax.numpy as jnp

    from jaxplat.discrete import sample
    from jaxplat.pof import pof_cost
    from jaxplat.statespace import projected_plant

    tau, N, Q, R, W = prob.tau, prob.N, prob.Q, prob.R, prob.W

    def f(design, K):
        plant = projected_plant(design, 6, eigensolver).plant
        s = sample(plant, tau, N)
        X0 = s.Gamma_w_lift @ jnp.kron(jnp.eye(N), W / s.delta) @ s.Gamma_w_lift.T
        return pof_cost(K, s, plant.C, Q, R, X0=X0)

    return f


def bench_core(prob: Problem, repeats: int, fd: bool = True) -> dict:
    import jax
    import numpy as np
    import scipy_reference as sr

    f = jax_objective(prob)
    fwd = jax.jit(f)
    grad = jax.jit(jax.grad(f, argnums=(0, 1)))
    t0 = time.perf_counter()
    fwd_c = fwd.lower(prob.design, prob.K).compile()
    c_fwd = time.perf_counter() - t0
    t0 = time.perf_counter()
    grad_c = grad.lower(prob.design, prob.K).compile()
    c_grad = time.perf_counter() - t0
    J_jax = float(fwd_c(prob.design, prob.K))
    t_fwd = _median_time(lambda: fwd_c(prob.design, prob.K), repeats)
    t_grad = _median_time(lambda: grad_c(prob.design, prob.K), repeats)

    p = sr.params_from_design(prob.design)
    K = np.asarray(prob.K)
    J_sp = sr.forward_cost(p, K, prob.tau, prob.q, prob.r, prob.w)
    t_sp = _np_time(lambda: sr.forward_cost(p, K, prob.tau, prob.q, prob.r, prob.w), repeats)
    out = dict(cost_jaxplat=J_jax, cost_scipy=J_sp, cost_rel_diff=abs(J_jax - J_sp) / abs(J_sp),
               forward_jaxplat_s=t_fwd, gradient_jaxplat_s=t_grad, forward_scipy_s=t_sp,
               compile_forward_s=c_fwd, compile_gradient_s=c_grad,
               forward_speedup_vs_scipy=t_sp / t_fwd, grad_over_forward=t_grad / t_fwd,
               compile_s=max(c_fwd, c_grad), compile_total_s=c_fwd + c_grad)
    g_design, g_K = grad_c(prob.design, prob.K)
    leaves = jax.tree_util.tree_leaves(g_design)
    n_design = int(sum(np.size(x) for x in leaves))
    n_gain = int(np.size(g_K))
    out.update(n_design_parameters=n_design, n_gains=n_gain,
               gradient_finite=bool(all(np.all(np.isfinite(np.asarray(x))) for x in leaves + [g_K])))
    if fd:
        out.update(_fd(prob, p, K, g_design, g_K, n_design, n_gain, t_grad))
    return out


def _fd(prob, p, K, g_design, g_K, n_design, n_gain, t_grad):
    """Central differences in SciPy over every supported design scalar and every gain."""
    import numpy as np
    import scipy_reference as sr

    keys = {  # reference parameter -> path of the design leaf
        "al_E": "aluminium.E", "al_G": "aluminium.G", "al_rho": "aluminium.rho", "pz_E": "pzt.E",
        "pz_G": "pzt.G", "pz_rho": "pzt.rho", "pz_d31": "pzt.d31", "radius": "geometry.radius",
        "rwa_height": "geometry.rwa_height", "fold_angle": "geometry.fold_angle",
        "vertical_lengths": "geometry.vertical_lengths", "horizontal_lengths": "geometry.horizontal_lengths",
        "width": "sections.width", "thickness": "sections.thickness", "pz_thickness": "piezo.thickness",
        "gc": "piezo.gc", "rwa_mass": "rwa.mass", "rwa_inertia": "rwa.inertia",
        "damp_k": "damping.stiffness_coef", "damp_m": "damping.mass_coef",
    }

    def leaf(tree, path):
        for part in path.split("."):
            tree = getattr(tree, part)
        return np.asarray(tree)

    t0 = time.perf_counter()
    n_ev = 0
    fd_vals, ad_vals = [], []
    for k, path in keys.items():
        base = np.asarray(p[k], dtype=np.float64)
        ad = leaf(g_design, path).reshape(-1)
        for i in range(base.size):
            x0 = base.reshape(-1)[i]
            h = 1e-6 * (abs(x0) if x0 != 0 else 1e-6)
            vals = []
            for s in (1.0, -1.0):
                q = dict(p)
                arr = base.copy().reshape(-1)
                arr[i] = x0 + s * h
                q[k] = arr.reshape(base.shape) if base.ndim else float(arr[0])
                vals.append(sr.forward_cost(q, K, prob.tau, prob.q, prob.r, prob.w))
                n_ev += 1
            # compared as relative sensitivities x dJ/dx: the raw entries span 20 decades
            # (E ~ 7e10 Pa against a damping coefficient of 2e-4 s)
            fd_vals.append(x0 * (vals[0] - vals[1]) / (2 * h))
            ad_vals.append(x0 * float(ad[i]))
    t_design = time.perf_counter() - t0
    # gains: the plant is reused (only the lifted cost is re-evaluated)
    pl = sr.reduced_plant(p, 6)
    n, m = pl["A"].shape[0], pl["B"].shape[1]
    Qm, Rm, Wm = prob.q * np.eye(n), prob.r * np.eye(m), prob.w * np.eye(3)
    t1 = time.perf_counter()
    gk_fd = np.zeros(K.size)
    for i in range(K.size):
        # one step for every gain, relative to the largest: the DVF start has exact zeros,
        # and a step relative to |K_i| (1e-9 there) is pure round-off (cost ~1e5)
        h = 1e-6 * float(np.max(np.abs(K)))
        vals = []
        for s in (1.0, -1.0):
            Kp = K.copy().reshape(-1)
            Kp[i] += s * h
            vals.append(sr.pof_cost(pl, Kp.reshape(K.shape), prob.tau, Qm, Rm, Wm))
        gk_fd[i] = (vals[0] - vals[1]) / (2 * h)
    t_gain = time.perf_counter() - t1
    fd_vals, ad_vals = np.asarray(fd_vals), np.asarray(ad_vals)
    scale = np.maximum(np.abs(ad_vals), 1e-12 * np.max(np.abs(ad_vals)))
    rel_design = np.abs(fd_vals - ad_vals) / scale
    gk = np.asarray(g_K).reshape(-1)
    rel_gain = np.abs(gk_fd - gk) / np.maximum(np.abs(gk), 1e-12 * np.max(np.abs(gk)))
    n_fd_design = len(fd_vals)
    # the 16 coverage leaves the reference cannot perturb: same per-evaluation cost
    t_design_all = t_design * n_design / n_fd_design
    t_fd = t_design_all + t_gain
    big = np.abs(ad_vals) > 1e-6 * np.max(np.abs(ad_vals))
    return dict(fd_time_s=t_fd, fd_time_measured_s=t_design + t_gain, fd_design_evaluations=n_ev,
                fd_design_parameters_perturbed=n_fd_design, fd_design_time_s=t_design, fd_gain_time_s=t_gain,
                ad_speedup_vs_fd=t_fd / t_grad,
                ad_vs_fd_max_rel_diff_design=float(np.max(rel_design[big])) if big.any() else None,
                ad_vs_fd_median_rel_diff_design=float(np.median(rel_design[big])) if big.any() else None,
                ad_vs_fd_n_design_compared=int(big.sum()),
                ad_vs_fd_normwise_rel_diff_design=float(np.linalg.norm(fd_vals - ad_vals) / np.linalg.norm(ad_vals)),
                ad_vs_fd_max_rel_diff_gains=float(np.max(rel_gain[np.abs(gk) > 1e-6 * np.max(np.abs(gk))])),
                ad_vs_fd_normwise_rel_diff_gains=float(np.linalg.norm(gk_fd - gk) / np.linalg.norm(gk)))


def bench_stages(prob: Problem, repeats: int) -> dict:
    """Where the forward time goes, jaxplat (jitted stages) and SciPy."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import scipy_reference as sr

    from jaxplat.constraints import constrained_matrices
    from jaxplat.discrete import sample
    from jaxplat.linalg import generalized_eigh_lowest
    from jaxplat.pof import pof_cost
    from jaxplat.statespace import projected_plant

    d = prob.design
    Kc, Mc, T, _ = constrained_matrices(d)
    plant = projected_plant(d, 6, "full").plant
    s = sample(plant, prob.tau, prob.N)
    X0 = s.Gamma_w_lift @ jnp.kron(jnp.eye(prob.N), prob.W / s.delta) @ s.Gamma_w_lift.T
    st = {}
    fa = jax.jit(lambda d: constrained_matrices(d)[:2])
    st["assembly_constraints"] = _median_time(lambda: fa(d), repeats)
    fe = jax.jit(generalized_eigh_lowest)
    st["eigensolver_full"] = _median_time(lambda: fe(Kc, Mc), repeats)
    fm = jax.jit(lambda d: projected_plant(d, 6, "full").plant)
    st["reduced_plant_total"] = _median_time(lambda: fm(d), repeats)
    fs = jax.jit(lambda p: sample(p, prob.tau, prob.N))
    st["sampling_expm"] = _median_time(lambda: fs(plant), repeats)
    fc = jax.jit(lambda K, s, X0: pof_cost(K, s, plant.C, prob.Q, prob.R, X0=X0))
    st["lifted_cost_dlyap"] = _median_time(lambda: fc(prob.K, s, X0), repeats)
    p = sr.params_from_design(d)
    K = np.asarray(prob.K)
    sp = {}
    sp["assembly"] = _np_time(lambda: sr.assemble(p, d.n_sub), repeats)
    Kf, Mf, act, sen, xyz, nn = sr.assemble(p, d.n_sub)
    sp["constraints"] = _np_time(lambda: sr.constrain(p, Kf, Mf, xyz, nn), repeats)
    Kc_, Mc_, _ = sr.constrain(p, Kf, Mf, xyz, nn)
    sp["eigensolver_subset_inverse"] = _np_time(lambda: sr.modes(Kc_, Mc_, 6, "inverse"), repeats)
    sp["eigensolver_subset_direct"] = _np_time(lambda: sr.modes(Kc_, Mc_, 6, "direct"), repeats)
    pl = sr.reduced_plant(p, 6, d.n_sub)
    n, m = pl["A"].shape[0], pl["B"].shape[1]
    sp["sampling_expm"] = _np_time(lambda: sr.sample(pl["A"], pl["B"], pl["E"], prob.tau, prob.N), repeats)
    sp["lifted_cost_dlyap"] = _np_time(
        lambda: sr.pof_cost(pl, K, prob.tau, prob.q * np.eye(n), prob.r * np.eye(m), prob.w * np.eye(3)), repeats)
    return dict(jaxplat=st, scipy=sp)


def bench_montecarlo(prob: Problem, n: int, repeats: int, strategies: bool = True) -> dict:
    import jax
    import numpy as np
    import scipy_reference as sr

    from jaxplat import montecarlo as mc
    from jaxplat.batching import run_batched
    from jaxplat.studies.fields import MONTECARLO as MC_FIELDS

    study = mc.MonteCarloStudy(nominal=prob.design, K=prob.K, tau=prob.tau, W=prob.W)
    fn = study.sample_fn()
    out = {}
    if strategies:
        out["strategies"] = {}
        for strat, b in (("loop", 1), ("map", 1), ("map", 4), ("map", 8), ("vmap", 1)):
            name = strat if strat != "map" else f"map(batch_size={b})"
            print(f"  strategy {name} ...", file=sys.stderr, flush=True)
            out["strategies"][name] = _strategy_subprocess(strat, b, n, repeats)
    times = []
    res = None
    for _ in range(repeats):
        res, tm = run_batched(fn, n, chunk=n, strategy=MC_FIELDS["montecarlo.strategy"].default,
                                 batch_size=MC_FIELDS["montecarlo.batch_size"].default, progress=False,
                                 watchdog_s=120.0, timeout_s=600.0)
        times.append(tm["run_s"])
    t_jax = statistics.median(times) / n
    designs = [study.design(i) for i in range(n)]
    params = [sr.params_from_design(d) for d in designs]
    K = np.asarray(prob.K)
    t0 = time.perf_counter()
    sp = [sr.montecarlo_sample(q, K, prob.tau, prob.w) for q in params]
    t_sp = (time.perf_counter() - t0) / n
    att_sp = np.array([a for a, _ in sp])
    rho_sp = np.array([r for _, r in sp])
    stable = np.asarray(res["stable"], dtype=bool)
    # an unstable loop has no stationary RMS (jaxplat: -inf; SciPy's Lyapunov solve returns
    # a meaningless number), so the attenuations are compared on the stable samples only
    diff = float(np.max(np.abs(att_sp[stable] - np.asarray(res["attenuation_db"])[stable]))) if stable.any() else None
    out.update(per_sample_jaxplat_s=t_jax, per_sample_scipy_s=t_sp, montecarlo_speedup_vs_scipy=t_sp / t_jax,
               samples=n, samples_stable=int(stable.sum()),
               stability_agrees=bool(np.array_equal(stable, rho_sp < 1.0)),
               attenuation_max_abs_diff_db=diff, strategy=MC_FIELDS["montecarlo.strategy"].default,
               batch_size=MC_FIELDS["montecarlo.batch_size"].default, devices=len(jax.devices()))
    return out


STRATEGY_TIMEOUT_S = 240.0


def _strategy_subprocess(strategy: str, batch_size: int, n: int, repeats: int) -> dict:
    """One Monte Carlo batching strategy, timed in its own process.

    A batched LAPACK call can deadlock on jaxlib 0.10 (docs/montecarlo.md); a hang is
    recorded as ``{"error": "hung ..."}`` instead of taking the whole benchmark with it.
    """
    import subprocess

    cmd = [sys.executable, str(Path(__file__).resolve()), "--_strategy", strategy, "--_batch-size",
           str(batch_size), "--mc-samples", str(n), "--repeats", str(repeats)]
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=STRATEGY_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return dict(error=f"hung: no result after {STRATEGY_TIMEOUT_S:.0f} s (killed)")
    if p.returncode != 0:
        return dict(error=f"exit status {p.returncode}: {p.stderr.strip().splitlines()[-1:]}",
                    wall_s=time.perf_counter() - t0)
    return json.loads(p.stdout.strip().splitlines()[-1])


def _strategy_worker(strategy: str, batch_size: int, n: int, repeats: int) -> dict:
    from jaxplat import montecarlo as mc
    from jaxplat.batching import run_batched

    prob = Problem(1)
    study = mc.MonteCarloStudy(nominal=prob.design, K=prob.K, tau=prob.tau, W=prob.W)
    fn = study.sample_fn()
    times, comp = [], None
    for _ in range(repeats):
        _, tm = run_batched(fn, n, chunk=n, strategy=strategy, batch_size=batch_size, progress=False,
                               watchdog_s=None, timeout_s=None)
        times.append(tm["run_s"])
        comp = tm["compile_s"] if comp is None else comp
    return dict(per_sample_s=statistics.median(times) / n, compile_s=comp)


def bench_scaling(n_subs, repeats: int, grad_max_nsub: int = 16) -> list:
    """DOF, forward and gradient time per mesh subdivision, full vs subspace eigensolver."""
    import jax

    from jaxplat.constraints import constrained_matrices
    from jaxplat.linalg import generalized_eigh_lowest
    from jaxplat.subspace import subspace_eigh

    base = Problem(1)
    rows = []
    for ns in n_subs:
        prob = Problem.__new__(Problem)
        prob.__dict__.update(base.__dict__)
        from jaxplat.design import paper_design

        prob.design = paper_design(ns)
        Kc, Mc, _, cmap = constrained_matrices(prob.design)
        row = dict(n_sub=ns, dof=int(cmap.n_dof))
        fe = jax.jit(generalized_eigh_lowest)
        fs = jax.jit(lambda k, m: subspace_eigh(k, m, 6))
        r = max(1, repeats if ns <= 4 else 1)
        row["eigh_full_s"] = _median_time(lambda fe=fe, Kc=Kc, Mc=Mc: fe(Kc, Mc), r)
        row["eigh_subspace_s"] = _median_time(lambda fs=fs, Kc=Kc, Mc=Mc: fs(Kc, Mc), r)
        for solver in ("full", "subspace"):
            f = jax_objective(prob, solver)
            fwd = jax.jit(f)
            t0 = time.perf_counter()
            fwd_c = fwd.lower(prob.design, prob.K).compile()
            row[f"compile_forward_{solver}_s"] = time.perf_counter() - t0
            row[f"cost_{solver}"] = float(fwd_c(prob.design, prob.K))
            row[f"forward_{solver}_s"] = _median_time(lambda fwd_c=fwd_c, d=prob.design, k=prob.K: fwd_c(d, k), r)
            if ns <= grad_max_nsub:
                grad = jax.jit(jax.grad(f, argnums=(0, 1)))
                t0 = time.perf_counter()
                grad_c = grad.lower(prob.design, prob.K).compile()
                row[f"compile_gradient_{solver}_s"] = time.perf_counter() - t0
                row[f"gradient_{solver}_s"] = _median_time(
                    lambda grad_c=grad_c, d=prob.design, k=prob.K: grad_c(d, k), r)
            print(f"  n_sub={ns} {solver}: forward {row[f'forward_{solver}_s'] * 1e3:.1f} ms"
                  + (f", gradient {row[f'gradient_{solver}_s'] * 1e3:.1f} ms" if f"gradient_{solver}_s" in row else ""),
                  file=sys.stderr, flush=True)
        row["cost_rel_diff_subspace_vs_full"] = abs(row["cost_subspace"] - row["cost_full"]) / abs(row["cost_full"])
        rows.append(row)
    return rows


def bench_eig_accuracy() -> dict:
    """Relative error of SciPy's direct and inverse generalised eigh vs jaxplat (n_sub = 1)."""
    import numpy as np
    import scipy_reference as sr

    from jaxplat.design import paper_design
    from jaxplat.modal import modes

    d = paper_design(1)
    fj = np.asarray(modes(d, 6).frequencies_hz)
    p = sr.params_from_design(d)
    out = {}
    for eig in ("inverse", "direct"):
        f = sr.reduced_plant(p, 6, 1, eig)["omega"] / (2 * np.pi)
        out[f"freq_max_rel_diff_{eig}"] = float(np.max(np.abs(f - fj) / fj))
    return out


def _fmt_table(rows) -> str:
    cols = ["n_sub", "dof", "eigh_full_s", "eigh_subspace_s", "forward_full_s", "gradient_full_s",
            "forward_subspace_s", "gradient_subspace_s", "cost_rel_diff_subspace_vs_full"]
    head = "| " + " | ".join(cols) + " |"
    lines = [head, "|" + "---|" * len(cols)]
    for r in rows:
        vals = []
        for c in cols:
            v = r.get(c)
            if v is None:
                vals.append("-")
            elif isinstance(v, int):
                vals.append(str(v))
            elif c.endswith("_s"):
                vals.append(f"{v * 1e3:.1f} ms" if v < 1 else f"{v:.2f} s")
            else:
                vals.append(f"{v:.1e}")
        lines.append("| " + " | ".join(vals) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="n_sub up to 4, fewer repeats")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--mc-samples", type=int, default=None)
    ap.add_argument("--no-fd", action="store_true", help="skip the finite-difference gradient")
    ap.add_argument("--no-scaling", action="store_true", help="skip the mesh-subdivision table")
    ap.add_argument("--_strategy", default=None, help=argparse.SUPPRESS)  # internal: one MC strategy
    ap.add_argument("--_batch-size", type=int, default=1, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    if args._strategy:
        print(json.dumps(_strategy_worker(args._strategy, args._batch_size, args.mc_samples or 16,
                                          args.repeats or 2)))
        return 0
    repeats = args.repeats or (3 if args.quick else 7)
    n_mc = args.mc_samples or (16 if args.quick else 64)
    n_subs = (1, 2, 4) if args.quick else (1, 2, 4, 8, 16)
    t_all = time.perf_counter()
    info = machine_info()
    print(f"machine: {info['nproc']} cores, {info['cpu_model']}, jax {info['jax']}, load {info['load_average']}",
          file=sys.stderr, flush=True)
    prob = Problem(1)
    res = dict(machine=info, quick=bool(args.quick), repeats=repeats, tau=prob.tau, N=prob.N)
    print("core (forward, gradient, finite differences) ...", file=sys.stderr, flush=True)
    res["core"] = bench_core(prob, repeats, fd=not args.no_fd)
    res["eig_accuracy"] = bench_eig_accuracy()
    print("stage profile ...", file=sys.stderr, flush=True)
    res["stages"] = bench_stages(prob, repeats)
    print(f"Monte Carlo ({n_mc} samples) ...", file=sys.stderr, flush=True)
    res["montecarlo"] = bench_montecarlo(prob, n_mc, max(2, repeats // 2))
    if not args.no_scaling:
        print(f"mesh scaling {n_subs} ...", file=sys.stderr, flush=True)
        res["scaling"] = bench_scaling(n_subs, repeats)
    c = res["core"]
    headline = dict(
        forward_speedup_vs_scipy=c["forward_speedup_vs_scipy"],
        grad_over_forward=c["grad_over_forward"],
        ad_speedup_vs_fd=c.get("ad_speedup_vs_fd"),
        montecarlo_speedup_vs_scipy=res["montecarlo"]["montecarlo_speedup_vs_scipy"],
        compile_s=c["compile_s"],
    )
    res.update(headline)
    met = {}
    for k, (op, v) in TARGETS.items():
        x = headline.get(k)
        met[k] = None if x is None else (x >= v if op == ">=" else x <= v)
    res["targets_met"] = met
    res["load_average_end"] = list(os.getloadavg())
    res["wall_time_s"] = time.perf_counter() - t_all
    # human-readable summary
    print("\nheadline (target):")
    for k, (op, v) in TARGETS.items():
        x = headline.get(k)
        print(f"  {k:32s} {'-' if x is None else f'{x:10.3g}'}   ({op} {v:g}) {'ok' if met[k] else 'MISSED'}")
    print(f"  cost jaxplat {c['cost_jaxplat']:.12e} scipy {c['cost_scipy']:.12e} rel {c['cost_rel_diff']:.2e}")
    print(f"  frequencies: {res['eig_accuracy']}")
    if "scaling" in res:
        print("\n" + _fmt_table(res["scaling"]))
    if "strategies" in res["montecarlo"]:
        print("\nMonte Carlo per-sample time by strategy:")
        for k, v in res["montecarlo"]["strategies"].items():
            if "error" in v:
                print(f"  {k:22s} {v['error']}")
            else:
                print(f"  {k:22s} {v['per_sample_s'] * 1e3:8.2f} ms/sample  (compile {v['compile_s']:.1f} s)")
    if args.json:
        print(json.dumps(res, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
