"""Measurements of docs/optimize.md: batching of the optimisation loop, and the SciPy baseline.

Usage::

    python benchmarks/optimize_bench.py bench --levels 4 --steps 10 --timeout 400
    python benchmarks/optimize_bench.py baseline --seconds 240

``bench`` times the Pareto program (:func:`jaxplat.optim.run_al` over constraint
levels) three ways -- a Python loop of one jitted run, ``jax.lax.map`` and
``jax.vmap`` -- each in its own subprocess with a wall-clock timeout, so that a hang
(DESIGN.md section 3: batched LAPACK calls on this CPU) is recorded as ``"timeout"``
instead of blocking.  ``baseline`` runs :func:`jaxplat.optim.baseline.scipy_baseline`.

This is an entry point: it switches float64 on itself (the library never does).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from jaxplat import optim as o  # noqa: E402
from jaxplat.app.studies.optimize import problem_from_config  # noqa: E402
from jaxplat.control.pof import dvf_gains  # noqa: E402
from jaxplat.optim.baseline import scipy_baseline  # noqa: E402


def bench_worker(method: str, n_levels: int, steps: int) -> dict:
    """One timing of the batched AL loop (run in a subprocess by :func:`benchmark_batching`).

    The same jitted program is called twice: the first call includes compilation, the
    second is the run time alone.
    """
    prob, limits = problem_from_config({"experiment": {"kind": "optimize"}})
    p0 = o.init_params(prob.base, dvf_gains(prob.N, 8, 8, 30.0))
    levels = list(np.linspace(25.0, 100.0, n_levels))
    stacked = o.stack_limits(limits, "voltage", levels)

    def one(lim):
        return o.run_al(prob, p0, lim, steps=steps, outer=1)

    if method == "loop":
        f = jax.jit(one)

        def call():
            return [f(jax.tree_util.tree_map(lambda x, i=i: x[i], stacked)) for i in range(n_levels)]
    elif method == "lax_map":
        fm = jax.jit(lambda s: jax.lax.map(one, s))

        def call():
            return fm(stacked)
    else:
        fv = jax.jit(jax.vmap(one))

        def call():
            return fv(stacked)

    t0 = time.perf_counter()
    jax.block_until_ready(call())
    t1 = time.perf_counter()
    res = call()
    jax.block_until_ready(res)
    t2 = time.perf_counter()
    J = [float(r[1]) for r in res] if method == "loop" else [float(x) for x in np.asarray(res[1])]
    return dict(method=method, n_levels=n_levels, steps=steps, first_call_s=t1 - t0, second_call_s=t2 - t1, J=J)


def benchmark_batching(n_levels: int = 2, steps: int = 4, timeout: float = 600.0,
                       methods=("loop", "lax_map", "vmap")) -> list:
    """Time the three ways of batching the optimisation over constraint levels.

    Returns:
        list of dicts (``method``, ``first_call_s``, ``second_call_s``, ``J`` or ``error``).
    """
    out = []
    for m in methods:
        cmd = [sys.executable, str(Path(__file__).resolve()), "_worker", m, str(n_levels), str(steps)]
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
            lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
            out.append(json.loads(lines[-1]) if r.returncode == 0 and lines else
                       dict(method=m, error=(r.stderr.strip().splitlines() or ["failed"])[-1]))
        except subprocess.TimeoutExpired:
            out.append(dict(method=m, error=f"timeout after {timeout:g} s"))
    return out


def main(argv=None) -> int:
    if argv is None:
        argv = sys.argv[1:]
    if argv[:1] == ["_worker"]:  # internal: one method, in its own process
        print(json.dumps(bench_worker(argv[1], int(argv[2]), int(argv[3]))))
        return 0
    ap = argparse.ArgumentParser(prog="python benchmarks/optimize_bench.py", description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=("bench", "baseline"))
    ap.add_argument("--levels", type=int, default=2)
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--timeout", type=float, default=600.0)
    ap.add_argument("--seconds", type=float, default=240.0)
    ap.add_argument("--adam-steps", type=int, default=150)
    a = ap.parse_args(argv)
    if a.what == "bench":
        print(json.dumps(benchmark_batching(a.levels, a.steps, a.timeout), indent=2))
    else:
        prob, limits = problem_from_config({"experiment": {"kind": "optimize"}})
        p0 = o.init_params(prob.base, dvf_gains(prob.N, 8, 8, 30.0))
        print(json.dumps(scipy_baseline(prob, limits, p0, adam_steps=a.adam_steps, max_seconds=a.seconds),
                         indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
