"""Calibrate the geometry the paper leaves out to Table 3 ("Dynamic equation" column).

Gradient-based model updating with jaxplat's own gradients: the unknowns are the
folded beams' radius, the RWA centroid height above their tops, the fold direction
and the length of the top and bottom vertical segments (equal).  The middle
vertical segment keeps the paper's 5 mm ("5 x 20 x 5 mm": 5 mm thick, 20 mm wide,
5 mm long); with all three at 5 mm no geometry reaches the 76.28 Hz vertical mode
(it stays above 90 Hz), see docs/model.md.  The physical
constants the paper gives (materials, piezo beam dimensions, the 5 x 20 mm strip
section, the RWA mass and inertia) are not tuned.

The residual is on the four distinct frequencies; the rock and horizontal pairs
enter as the mean of their cluster (a subspace-invariant, smooth quantity).

Run:  python experiments/calibrate_table3.py   (prints the fitted values and residuals)
"""

import jax

jax.config.update("jax_enable_x64", True)

import json  # noqa: E402
import sys  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.optimize as so  # noqa: E402

from jaxplat.design import paper_design  # noqa: E402
from jaxplat.modal import PAPER_MODE_KINDS, PAPER_TABLE3_EQUATION, classify_modes, modes  # noqa: E402

TARGET = np.array([46.01, 76.28, 123.29, 197.90])


LV_MID = 0.005  # m, the paper's vertical beam length


def unpack(p):
    radius, height, angle, lv_end = jnp.exp(p[0]), jnp.exp(p[1]), p[2], jnp.exp(p[3])
    lv_mid = jnp.asarray(LV_MID)
    return dict(radius=radius, rwa_height=height, fold_angle=angle, vertical_lengths=(lv_end, lv_mid, lv_end))


def build(p):
    v = unpack(p)
    d = paper_design()
    g = d.geometry
    g = g.__class__(
        radius=jnp.full(4, v["radius"]),
        rwa_height=v["rwa_height"],
        fold_angle=jnp.full(4, v["fold_angle"]),
        vertical_lengths=jnp.tile(jnp.stack(v["vertical_lengths"]), (4, 1)),
        horizontal_lengths=g.horizontal_lengths,
    )
    return d.replace(geometry=g)


@jax.jit
def cluster_freqs(p):
    m = modes(build(p), 6, check=False)
    w2 = m.omega2
    # cluster means of omega^2 (pairs kept whole: subspace invariant)
    c = jnp.stack([0.5 * (w2[0] + w2[1]), w2[2], w2[3], 0.5 * (w2[4] + w2[5])])
    return jnp.sqrt(c) / (2 * jnp.pi)


def loss(p):
    return jnp.sum((cluster_freqs(p) / TARGET - 1.0) ** 2)


vg = jax.jit(jax.value_and_grad(loss))


def main(argv=None):
    best = None
    starts = [
        [np.log(0.06), np.log(0.03), 1.0, np.log(0.01)],
        [np.log(0.06), np.log(0.05), np.pi / 2, np.log(0.01)],
        [np.log(0.08), np.log(0.03), np.pi / 4, np.log(0.015)],
    ]
    for p0 in starts:
        r = so.minimize(lambda p: tuple(np.asarray(x) for x in vg(jnp.asarray(p))), np.asarray(p0),
                        jac=True, method="L-BFGS-B", options=dict(maxiter=500, ftol=1e-16, gtol=1e-12))
        f = np.asarray(cluster_freqs(jnp.asarray(r.x)))
        print(f"start {np.round(p0, 3)} -> loss {r.fun:.3e} freqs {np.round(f, 3)}", file=sys.stderr)
        if best is None or r.fun < best.fun:
            best = r
    v = {k: (np.asarray(x).tolist() if not isinstance(x, tuple) else [float(y) for y in x])
         for k, x in unpack(jnp.asarray(best.x)).items()}
    d = build(jnp.asarray(best.x))
    m = modes(d, 6)
    f = np.asarray(m.frequencies_hz)
    kinds = classify_modes(m, d)
    rel = f / np.asarray(PAPER_TABLE3_EQUATION) - 1
    out = dict(parameters=v, frequencies_hz=f.tolist(), relative_error=rel.tolist(), mode_kinds=list(kinds),
               kinds_match_paper=list(kinds) == list(PAPER_MODE_KINDS))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
