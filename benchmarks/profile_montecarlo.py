"""Where the time of one Monte Carlo sample goes, per sample, jitted loop vs ``vmap``.

Usage (pin the pools first, as ``benchmarks/run.py`` does)::

    OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 JAX_PLATFORMS=cpu \\
    XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" \\
        python benchmarks/profile_montecarlo.py [--n 16] [--repeats 5] [--out FILE]

Stages of :func:`jaxplat.montecarlo.evaluate_design` on the sampled designs of the
benchmark's study: the design sample (scatter), the 6-mode plant
(:func:`jaxplat.plant.statespace.projected_plant`), the ZOH (:func:`jaxplat.control.sampling.zoh`, one
``expm``), one :func:`jaxplat.control.response.steady_state_covariance` (the sample does two: open
and closed loop) and the whole sample.  Each stage is timed as a Python loop of one jitted
call per sample and as one jitted ``vmap`` over all samples; the numbers are per sample.
This is an entry point: it switches float64 on itself.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    from run import Problem, interleaved, verify_threads

    from jaxplat import montecarlo as mc
    from jaxplat.control.response import steady_state_covariance
    from jaxplat.control.sampling import zoh
    from jaxplat.plant.scatter import sample_design, sample_key
    from jaxplat.plant.statespace import projected_plant

    prob = Problem(1)
    study = mc.MonteCarloStudy(nominal=prob.design, K=prob.K, tau=prob.tau, W=prob.W)
    n = a.n
    idx = jnp.arange(n, dtype=jnp.int32)
    designs = jax.vmap(lambda i: sample_design(study.nominal, sample_key(study.seed, i), study.scatter))(idx)
    one = lambda tree, i: jax.tree_util.tree_map(lambda x: x[i], tree)  # noqa: E731
    plants = jax.vmap(lambda d: projected_plant(d, 6, "full").plant)(designs)
    dt = prob.tau / prob.N
    stages = dict(
        design_sample=(lambda i: sample_design(study.nominal, sample_key(study.seed, i), study.scatter), idx),
        plant=(lambda d: projected_plant(d, 6, "full").plant, designs),
        zoh_expm=(lambda p: zoh(p.A, jnp.concatenate([p.B, p.E], axis=1), dt), plants),
        covariance_one_loop=(lambda p: steady_state_covariance(p, prob.K, prob.tau, prob.W).sensor_rms, plants),
        whole_sample=(study.sample_fn(), idx),
    )
    out = dict(n=n, threads=verify_threads("one_thread"), per_sample={})
    for name, (f, xs) in stages.items():
        fj = jax.jit(f)
        fv = jax.jit(jax.vmap(f))

        items = [jax.block_until_ready(one(xs, i)) for i in range(n)]  # sliced beforehand: not timed

        def loop(fj=fj, items=items):
            return [fj(x) for x in items]

        t = interleaved(dict(loop=loop, vmap=lambda fv=fv, xs=xs: fv(xs)), a.repeats)
        out["per_sample"][name] = {k: v["median"] / n for k, v in t.items()}
        print(f"{name:22s} loop {1e3 * t['loop']['median'] / n:7.3f} ms  vmap {1e3 * t['vmap']['median'] / n:7.3f} ms"
              " per sample", flush=True)
    if a.out:
        Path(a.out).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
