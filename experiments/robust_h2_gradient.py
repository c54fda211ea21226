"""Where the H2 co-design's gradient check loses digits: finite differences against the reverse-mode
derivative of each robust output along fixed directions, at several steps (docs/robust.md, section 4).

One scattered platform (the robust study's draw), the H2 controller synthesised from the nominal
platform, the 3 kHz objective plant.  For a direction ``d`` (the unit AD gradient of the chosen
output, then random unit directions) it prints ``J_ad . d`` and the central differences at
``h = 1e-2 .. 1e-5``: a difference that converges to ``J_ad . d`` as ``h`` falls (and then
rises with round-off) says the derivative is right and the check's step is the limit; one
that converges elsewhere says the derivative is wrong.

    python experiments/robust_h2_gradient.py [--output decay_rate_half] [--directions 3] [--lock]
"""

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxplat.app.studies.robust import robust_problem_from_config  # noqa: E402
from jaxplat.design import paper_design  # noqa: E402
from jaxplat.optim import init_params  # noqa: E402
from jaxplat.optim.robust import ROBUST_CONSTRAINTS, h2_theta, robust_evaluate  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--output", default="decay_rate_half", choices=("log_objective",) + ROBUST_CONSTRAINTS)
    ap.add_argument("--directions", type=int, default=3)
    ap.add_argument("--lock", action="store_true", help="launch.lock = true (default: the unlocked study of then)")
    ap.add_argument("--f-obj-hz", type=float, default=3000.0)
    a = ap.parse_args()
    cfg = {"experiment": {"kind": "robust"}, "launch": {"lock": bool(a.lock)}}
    prob, lim = robust_problem_from_config(cfg, base=paper_design(), samples=1, f_obj_hz=a.f_obj_hz, controller="h2")
    params = init_params(prob.base, h2_theta(dtype=jnp.float64), split=True, gain_scale=1.0)
    k = (("log_objective",) + ROBUST_CONSTRAINTS).index(a.output)

    def f(p):
        J, g, _ = robust_evaluate(p, prob, lim)
        return jnp.concatenate([jnp.log(J)[None], g])[k]

    fj, gj = jax.jit(f), jax.jit(jax.grad(f))
    leaves, treedef = jax.tree_util.tree_flatten(params)
    g = gj(params)
    gl = [np.asarray(x, dtype=float) for x in jax.tree_util.tree_leaves(g)]
    names = [str(p) for p, _ in jax.tree_util.tree_flatten_with_path(params)[0]]
    free = [("gain_scale" not in n) for n in names]
    gvec = np.concatenate([x.ravel() for x, ok in zip(gl, free, strict=True) if ok])
    print(f"{a.output} = {float(fj(params)):.10g}; |grad| = {np.linalg.norm(gvec):.4g}", flush=True)
    rng = np.random.default_rng(0)
    dirs = [gvec / np.linalg.norm(gvec)] + [v / np.linalg.norm(v) for v in rng.standard_normal((a.directions, gvec.size))]
    for i, d in enumerate(dirs):
        pieces, o = [], 0
        for x, ok in zip(leaves, free, strict=True):
            n = int(np.size(x))
            pieces.append(d[o:o + n].reshape(np.shape(x)) if ok else np.zeros(np.shape(x)))
            o += n if ok else 0

        def at(h, pieces=pieces):
            new = [jnp.asarray(np.asarray(x) + h * p, dtype=x.dtype) for x, p in zip(leaves, pieces, strict=True)]
            return float(fj(jax.tree_util.tree_unflatten(treedef, new)))

        ad = float(gvec @ d)
        fds = {h: (at(h) - at(-h)) / (2 * h) for h in (1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5)}
        print(f"direction {i} ({'the gradient' if i == 0 else 'random'}): AD {ad:.10g}; FD " +
              ", ".join(f"h={h:g}: {v:.10g} ({abs(v - ad) / max(abs(ad), 1e-300):.1e})" for h, v in fds.items()),
              flush=True)


if __name__ == "__main__":
    main()
