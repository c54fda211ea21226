"""Why the B4/B3 actuator ratios differ from the paper's: per-mode decomposition and sweeps.

For each of the six modes of the calibrated platform, the modal force of actuator i is
``phi^T h_i = N_p (du_i - z_p dpsi_i) . phi`` (jaxplat.structure.piezo): an axial part (the patch's
end-to-end stretch) and a bending part (its end-rotation difference).  This script prints
both parts for the first (beams 5-8) and second (13-16) horizontal segments of folded
beam 1, the cluster ratios rho_c = tr(B3 B4^T) / tr(B3 B3^T), and how rho_c moves when the
unknown geometry is swept (each sweep re-fits nothing: it shows the ratios' sensitivity).

Run:  python experiments/actuator_coupling.py [--theory timoshenko]
"""

import jax

jax.config.update("jax_enable_x64", True)

import argparse  # noqa: E402
import json  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxplat.design import paper_design  # noqa: E402
from jaxplat.structure import frame  # noqa: E402
from jaxplat.structure.modal import classify_modes, modes  # noqa: E402
from jaxplat.structure.piezo import actuator_matrix  # noqa: E402

CLUSTERS = {"rock": [0, 1], "vertical": [2], "torsion": [3], "horizontal": [4, 5]}


def ratios(d):
    m = modes(d, 6)
    B = np.asarray(m.phi.T @ actuator_matrix(d, m.T))
    return {k: float(np.sum(B[ix, :4] * B[ix, 4:]) / np.sum(B[ix, :4] ** 2)) for k, ix in CLUSTERS.items()}, m


def decomposition(d, m):
    """Axial and bending modal actuator forces (N/V per unit modal coordinate), folded beam 1."""
    data = frame.element_data(d)
    msh = data["mesh"]
    phi = np.asarray(m.full_shapes())
    zp = float(d.sections.thickness[4] / 2 + d.piezo.thickness[0] / 2)
    Np = float(d.sections.width[4] * d.pzt.E * d.pzt.d31)
    out = []
    for i in range(6):
        row = {}
        for beam in (5, 13):
            e = beam - 1
            dofs = (6 * msh.conn[e][:, None] + np.arange(6)[None, :]).reshape(12)
            T = np.asarray(frame.transform(data["R"][e]))
            base = jax.tree_util.tree_map(lambda x, e=e: x[e], data["base"])
            patch = jax.tree_util.tree_map(lambda x, e=e: x[e], data["patch"])
            du, dpsi = (np.asarray(v) for v in frame.patch_end_vectors(data["L"][e], base, patch,
                                                                         data["a"][e], data["b"][e]))
            q = T @ phi[dofs, i]
            row[f"beam{beam}_axial"] = Np * float(du @ q)
            row[f"beam{beam}_bending"] = -Np * zp * float(dpsi @ q)
        out.append(row)
    return out


def with_geometry(d, **kw):
    g = d.geometry
    vals = dict(radius=g.radius, rwa_height=g.rwa_height, fold_angle=g.fold_angle,
                vertical_lengths=g.vertical_lengths, horizontal_lengths=g.horizontal_lengths)
    vals.update({k: jnp.asarray(v) for k, v in kw.items()})
    return d.replace(geometry=g.__class__(**vals))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--theory", default="timoshenko", choices=("euler_bernoulli", "timoshenko"))
    args = ap.parse_args(argv)
    d = paper_design(beam_theory=args.theory)
    r, m = ratios(d)
    out = dict(theory=args.theory, kinds=list(classify_modes(m, d)), ratios=r, decomposition=decomposition(d, m))
    g = d.geometry
    lv = np.asarray(g.vertical_lengths[0])
    sweeps = {}
    for ang in (0.0, 0.5, 1.0, 1.5708, 2.2, 2.8, 3.1416):
        dd = with_geometry(d, fold_angle=jnp.full(4, ang))
        sweeps[f"fold_angle={ang:.3f}"] = ratios(dd)[0]
    for top, bot in ((0.005, 0.022), (0.022, 0.005), (0.013, 0.013), (0.003, 0.003), (0.03, 0.03)):
        dd = with_geometry(d, vertical_lengths=jnp.tile(jnp.asarray([top, lv[1], bot]), (4, 1)))
        sweeps[f"lv_top={top},lv_bot={bot}"] = ratios(dd)[0]
    for hgt in (0.002, 0.04, 0.08):
        sweeps[f"rwa_height={hgt}"] = ratios(with_geometry(d, rwa_height=hgt))[0]
    out["sweeps"] = sweeps
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
