"""Calibrate the geometry the paper leaves out to Table 3 ("Dynamic equation" column).

Gradient-based model updating with jaxplat's own gradients (L-BFGS-B, bounded).  The
unknowns are the folded beams' radius, the RWA centroid height above their tops, the
fold direction and the vertical segment lengths: by default the top and bottom ones
(equal) with the middle one at the paper's 5 mm ("5 x 20 x 5 mm": 5 mm thick, 20 mm
wide, 5 mm long); with all three at 5 mm no geometry reaches the 76.28 Hz vertical mode
(docs/model.md).  The physical constants the paper gives (materials, piezo beam
dimensions, the 5 x 20 mm strip section, the RWA mass and inertia) are not tuned.

Targets: the four distinct frequencies (the rock and horizontal pairs enter as the mean
of their cluster's omega^2, a subspace-invariant, smooth quantity) and, with
``--ratios``, the actuator-coupling ratios of the paper's B matrix (Sec. 5.3): for a
mode cluster c, ``rho_c = tr(B3_c B4_c^T) / tr(B3_c B3_c^T)``, where B3 holds the
actuators on the first horizontal segments (beams 5-8) and B4 those on the second ones
(13-16).  The ratio does not depend on mode normalisation, sign, the basis inside a
repeated pair or the sensor gain.  The paper's rows give the torsion (row 3) and
horizontal (row 4) targets; its row 2 is not the vertical mode (docs/model.md), so the
vertical and rock ratios are reported, not fitted.

``--actuator paper_eq38`` computes the ratios with the paper's Eq. 38 actuator vector
(coupling to ``w2 - w1``) instead of jaxplat's physical one (docs/model.md: with it the
calibrated geometry already reproduces the paper's torsion and horizontal ratios).

Run:  python experiments/calibrate_table3.py --theory timoshenko [--ratios] [--free-lengths]
      [--actuator paper_eq38]
(prints the fitted values, residuals and ratios as JSON).
"""

import jax

jax.config.update("jax_enable_x64", True)

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.optimize as so  # noqa: E402

from jaxplat.design import PIEZO_BEAMS, paper_design  # noqa: E402
from jaxplat.kernels.linalg import generalized_eigh_lowest  # noqa: E402
from jaxplat.structure import frame  # noqa: E402
from jaxplat.structure.constraints import constrained_matrices  # noqa: E402
from jaxplat.structure.modal import PAPER_MODE_KINDS, PAPER_TABLE3_EQUATION, classify_modes, modes  # noqa: E402
from jaxplat.structure.piezo import actuator_matrix  # noqa: E402

TARGET = np.array([46.01, 76.28, 123.29, 197.90])
LV_MID = 0.005  # m, the paper's vertical beam length

#: The paper's B3 and B4 (Sec. 5.3), rows = its four modal coordinates.
PAPER_B3 = np.array([[-2.05e-4, -3.04e-4, 2.05e-4, 3.04e-4],
                     [3.55e-4, -2.34e-4, -3.55e-4, 2.34e-4],
                     [7.73e-4, 7.73e-4, 7.73e-4, 7.73e-4],
                     [9.57e-5, -1.70e-3, -9.57e-5, 1.70e-3]])
PAPER_B4 = np.array([[-2.07e-4, 3.03e-4, 2.07e-4, -3.03e-4],
                     [-3.55e-4, -2.37e-4, 3.55e-4, 2.37e-4],
                     [-7.64e-4, -7.64e-4, -7.64e-4, -7.64e-4],
                     [-8.36e-6, 1.70e-3, 8.36e-6, -1.70e-3]])
CLUSTERS = {"rock": [0, 1], "vertical": [2], "torsion": [3], "horizontal": [4, 5]}
PAPER_ROWS = {"rock": [0, 1], "torsion": [2], "horizontal": [3]}  # row 2 (index 1): see docstring


def ls_ratio(b3, b4):
    return float(np.sum(b3 * b4) / np.sum(b3 * b3))


PAPER_RATIOS = {k: ls_ratio(PAPER_B3[r], PAPER_B4[r]) for k, r in PAPER_ROWS.items()}
FIT_RATIOS = ("torsion", "horizontal")

# parameter vector: log radius, log height, fold angle, log(top, middle, bottom lengths)
NAMES = ("radius", "rwa_height", "fold_angle", "lv_top", "lv_mid", "lv_bot")
LOG = np.array([True, True, False, True, True, True])
BOUNDS = {  # physically sensible ranges (m, rad)
    "radius": (0.03, 0.10), "rwa_height": (0.002, 0.08), "fold_angle": (0.0, np.pi),
    "lv_top": (0.002, 0.03), "lv_mid": (0.002, 0.03), "lv_bot": (0.002, 0.03),
}


def physical(p):
    return [jnp.exp(x) if lg else x for x, lg in zip(p, LOG, strict=True)]


def build(p, theory):
    r, hgt, ang, lt, lm, lb = physical(p)
    d = paper_design(beam_theory=theory)
    g = d.geometry
    g = g.__class__(
        radius=jnp.full(4, r), rwa_height=hgt, fold_angle=jnp.full(4, ang),
        vertical_lengths=jnp.tile(jnp.stack([lt, lm, lb]), (4, 1)),
        horizontal_lengths=g.horizontal_lengths,
    )
    return d.replace(geometry=g)


def eq38_actuator(d):
    """The paper's Eq. 38 actuator on the full DOF (n_full, 8), up to its constant factor.

    ``h = b E_p d31 zbar [-1, 0, 1, 0]`` on ``[w1, th1, w2, th2]``: it couples to the
    relative transverse end displacement ``w2 - w1`` of each piezo beam (local z), where
    the bending moments of a layer couple to the end-rotation difference (jaxplat.structure.piezo).
    """
    data = frame.element_data(d)
    msh = data["mesh"]
    n = msh.n_dof
    h = jnp.zeros((n, len(PIEZO_BEAMS)), dtype=data["L"].dtype)
    loc = jnp.zeros(12, dtype=data["L"].dtype).at[2].set(-1.0).at[8].set(1.0)
    for j, beam in enumerate(PIEZO_BEAMS):
        e = beam - 1  # n_sub = 1
        dofs = (6 * msh.conn[e][:, None] + np.arange(6)[None, :]).reshape(12)
        h = h.at[dofs, j].add(frame.transform(data["R"][e]).T @ loc)
    return h


def make_observables(theory, actuator="physical"):
    @jax.jit
    def observables(p):
        d = build(p, theory)
        K, M, T, _ = constrained_matrices(d)
        w2, phi = generalized_eigh_lowest(K, M)
        phi = phi[:, :6]
        c = jnp.stack([0.5 * (w2[0] + w2[1]), w2[2], w2[3], 0.5 * (w2[4] + w2[5])])
        freqs = jnp.sqrt(c) / (2 * jnp.pi)
        h = actuator_matrix(d, T) if actuator == "physical" else T.T @ eq38_actuator(d)
        B = phi.T @ h  # (6, 8) modal actuator rows (mass-normalised)
        ratios = jnp.stack([jnp.sum(B[ix, :4] * B[ix, 4:]) / jnp.sum(B[ix, :4] ** 2)
                            for ix in (np.array(v) for v in CLUSTERS.values())])
        return freqs, ratios
    return observables


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--theory", default="timoshenko", choices=("euler_bernoulli", "timoshenko"))
    ap.add_argument("--ratios", action="store_true", help="add the B4/B3 ratios as targets")
    ap.add_argument("--ratio-weight", type=float, default=1.0)
    ap.add_argument("--actuator", default="physical", choices=("physical", "paper_eq38"),
                    help="actuator vector of the ratios: jaxplat's (end moments and forces) or the paper's Eq. 38")
    ap.add_argument("--free-lengths", action="store_true",
                    help="top, middle and bottom vertical lengths all free (default: top = bottom, middle 5 mm)")
    args = ap.parse_args(argv)
    obs = make_observables(args.theory, args.actuator)
    names_k = list(CLUSTERS)
    fit_idx = np.array([names_k.index(k) for k in FIT_RATIOS])
    rt = jnp.asarray([PAPER_RATIOS[k] for k in FIT_RATIOS])

    free = [0, 1, 2, 3] + ([4, 5] if args.free_lengths else [])

    def full(q):
        q = jnp.asarray(q)
        lt = q[3]
        lm = q[4] if args.free_lengths else jnp.log(jnp.asarray(LV_MID))
        lb = q[5] if args.free_lengths else lt
        return jnp.stack([q[0], q[1], q[2], lt, lm, lb])

    def loss(q):
        f, r = obs(full(q))
        out = jnp.sum((f / TARGET - 1.0) ** 2)
        if args.ratios:
            out = out + args.ratio_weight * jnp.sum(((r[fit_idx] - rt) / jnp.abs(rt)) ** 2)
        return out

    vg = jax.jit(jax.value_and_grad(loss))
    bounds = []
    for i in free:
        lo, hi = BOUNDS[NAMES[i]]
        bounds.append((np.log(lo), np.log(hi)) if LOG[i] else (lo, hi))
    starts = [[0.06, 0.03, 1.0, 0.01, 0.005, 0.01], [0.06, 0.05, np.pi / 2, 0.01, 0.005, 0.01],
              [0.08, 0.03, np.pi / 4, 0.015, 0.005, 0.015], [0.05, 0.02, 1.8, 0.013, 0.005, 0.013]]
    if args.ratios:
        starts += [[0.05, 0.02, 0.3, 0.02, 0.003, 0.01], [0.05, 0.02, 2.8, 0.01, 0.01, 0.02]]
    best = None
    for s in starts:
        q0 = np.array([np.log(x) if LOG[i] else x for i, x in enumerate(s)])[free]
        res = so.minimize(lambda q: tuple(np.asarray(x, dtype=np.float64) for x in vg(jnp.asarray(q))), q0,
                          jac=True, method="L-BFGS-B", bounds=bounds,
                          options=dict(maxiter=1000, ftol=1e-18, gtol=1e-13))
        print(f"start {np.round(s, 4).tolist()} -> loss {res.fun:.3e}", file=sys.stderr)
        if best is None or res.fun < best.fun:
            best = res
    p = full(best.x)
    v = {n: float(x) for n, x in zip(NAMES, physical(p), strict=True)}
    d = build(p, args.theory)
    m = modes(d, 6)
    f = np.asarray(m.frequencies_hz)
    kinds = classify_modes(m, d)
    _, r = obs(p)
    out = dict(
        theory=args.theory, ratios_fitted=bool(args.ratios), actuator=args.actuator, free_lengths=bool(args.free_lengths),
        loss=float(best.fun), parameters=v, frequencies_hz=f.tolist(),
        relative_error=(f / np.asarray(PAPER_TABLE3_EQUATION) - 1).tolist(),
        mode_kinds=list(kinds), kinds_match_paper=list(kinds) == list(PAPER_MODE_KINDS),
        b4_b3_ratio={k: float(x) for k, x in zip(names_k, np.asarray(r), strict=True)},
        paper_b4_b3_ratio=PAPER_RATIOS,
        at_bounds=[NAMES[i] for i, x, (lo, hi) in zip(free, best.x, bounds, strict=True)
                   if min(x - lo, hi - x) < 1e-6 * max(1.0, abs(x))],
    )
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
