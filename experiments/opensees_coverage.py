"""Partial piezo coverage against OpenSeesPy: jaxplat's Timoshenko element vs ElasticTimoshenkoBeam.

Builds the platform (Timoshenko geometry, patches on 20-70 % of each piezo beam) in
OpenSeesPy directly from :func:`jaxplat.structure.frame.element_data` / :func:`jaxplat.structure.frame.section_data`,
with every partially covered element split at the patch ends into uniform
``ElasticTimoshenkoBeam`` elements (consistent mass), and compares its lowest six
frequencies with jaxplat's at ``n_sub = 1`` (one element per beam, coverage exact
inside the element).  Section constants: E = 1 so that A, Iy, Iz carry EA, EIy, EIz,
and G chosen per element so that G J = GJ, G Avy = GAy, G Avz = GAz and OpenSees'
torsional mass ``rhoA J / A`` equals rhoJ (as jaxplat.io's export does).

OpenSeesPy is optional: ``pip install --target DIR openseespy`` and run with
``PYTHONPATH=DIR LD_LIBRARY_PATH=DIR/openseespylinux/lib`` where the system has no libblas.

Run:  python experiments/opensees_coverage.py
"""

import jax

jax.config.update("jax_enable_x64", True)

import json  # noqa: E402
import math  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import openseespy.opensees as ops  # noqa: E402

from jaxplat.design import CLAMPED_NODES, LINKED_NODES, RWA_NODE, paper_design  # noqa: E402
from jaxplat.structure import frame  # noqa: E402
from jaxplat.structure.modal import modes  # noqa: E402


def with_patch(d, start, extent):
    p = d.piezo
    return d.replace(piezo=p.__class__(thickness=p.thickness, start=jnp.full(8, start),
                                       extent=jnp.full(8, extent), gc=p.gc, beams=p.beams))


def opensees_frequencies(d, n=6, timoshenko=True):
    data = frame.element_data(d)
    sd = frame.section_data(d)
    msh = data["mesh"]
    xyz = np.asarray(data["xyz"])
    ops.wipe()
    ops.model("basic", "-ndm", 3, "-ndf", 6)
    for k, p in enumerate(xyz):
        ops.node(k + 1, *p.tolist())
    next_node = len(xyz) + 1
    tag = 0
    for e in range(msh.n_elements):
        i, j = (int(x) + 1 for x in msh.conn[e])
        L, a, b = (float(data[k][e]) for k in ("L", "a", "b"))
        cuts = [0.0, a, b, L]
        pieces = [(cuts[s], cuts[s + 1], s == 1) for s in range(3) if cuts[s + 1] - cuts[s] > 1e-12 * L]
        chain = [i]
        for _, x1, _ in pieces[:-1]:
            ops.node(next_node, *(xyz[i - 1] + (xyz[j - 1] - xyz[i - 1]) * x1 / L).tolist())
            chain.append(next_node)
            next_node += 1
        chain.append(j)
        for k, (_, _, on) in enumerate(pieces):
            sec = {f: float(sd["base"]._asdict()[f][e] + (sd["patch"]._asdict()[f][e] if on else 0.0))
                   for f in frame.TimoshenkoSection._fields}
            tag += 1
            ops.geomTransf("Linear", tag, *np.asarray(data["vecxz"][e]).tolist())
            g = sec["GJ"] * sec["rhoA"] / (sec["EA"] * sec["rhoJ"])
            if timoshenko:
                ops.element("ElasticTimoshenkoBeam", tag, chain[k], chain[k + 1], 1.0, g, sec["EA"],
                            sec["GJ"] / g, sec["EIy"], sec["EIz"], sec["GAy"] / g, sec["GAz"] / g, tag,
                            "-mass", sec["rhoA"], "-cMass")
            else:
                ops.element("elasticBeamColumn", tag, chain[k], chain[k + 1], sec["EA"], 1.0, g, sec["GJ"] / g,
                            sec["EIy"], sec["EIz"], tag, "-mass", sec["rhoA"], "-cMass")
    for c in CLAMPED_NODES:
        ops.fix(c, 1, 1, 1, 1, 1, 1)
    r = d.rwa
    ops.mass(RWA_NODE, float(r.mass), float(r.mass), float(r.mass), *np.asarray(r.inertia).tolist())
    for s in LINKED_NODES:
        ops.rigidLink("beam", RWA_NODE, s)
    ops.constraints("Transformation")
    ops.numberer("RCM")
    ops.system("BandGeneral")
    ops.algorithm("Linear")
    ops.integrator("LoadControl", 1.0)
    ops.analysis("Static")
    lam = ops.eigen(n)
    return [math.sqrt(v) / (2 * math.pi) for v in lam]


def main():
    out = {}
    for theory in ("timoshenko", "euler_bernoulli"):
        d = with_patch(paper_design(beam_theory=theory), 0.2, 0.5)
        ours = np.asarray(modes(d, 6).frequencies_hz)
        ref = np.asarray(opensees_frequencies(d, timoshenko=theory == "timoshenko"))
        out[theory] = dict(jaxplat_n_sub_1=ours.round(4).tolist(), opensees_split=ref.round(4).tolist(),
                           relative_difference=(ours / ref - 1).tolist())
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
