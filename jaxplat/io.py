"""File formats: neutral model JSON, OpenSeesPy and ANSYS APDL exports, NPZ, design.json.

Neutral model (``model_dict`` / ``export_json``), ``schema_version`` 1
======================================================================

A plain JSON object that any beam FE code can rebuild the platform from, in SI
units (m, N, kg, Pa, s).  Top-level keys:

``schema_version`` (int, 1), ``units`` ("SI"), ``generator`` ("jaxplat X.Y.Z"),
``dof_order`` (["ux", "uy", "uz", "rx", "ry", "rz"]: 6 DOF per node),
``n_sub`` (elements per paper beam), ``n_dof`` (DOF after supports and rigid links;
102 for the paper's mesh), ``conventions`` (the strings below, for the reader),

``nodes``: list of ``{"id": int (1-based), "xyz": [x, y, z]}``.  Ids 1-25 are the
paper's nodes (Fig. 3: 1 = RWA centroid, 2-5 beam tops, 22-25 base); ids above 25
are interior nodes of subdivided beams.

``elements``: list of 2-node Euler-Bernoulli space-frame elements::

    {"id": int, "beam": paper element 1..20, "nodes": [i, j] (1-based node ids),
     "vecxz": [vx, vy, vz], "L": m,
     "EA": N, "EIy": N m^2, "EIz": N m^2, "GJ": N m^2, "rhoA": kg/m, "rhoJ": kg m,
     "laminated": bool, "piezo": null | {"a": m, "b": m, "dEA", "dEIy", "dEIz",
                                          "dGJ", "drhoA", "drhoJ"}}

* Local axes: x from node i to node j; z in the plane of x and ``vecxz`` (the
  component of ``vecxz`` normal to x); y = z cross x.  This is OpenSees'
  ``geomTransf`` convention.
* ``EIy`` is the bending rigidity about local y (deflection w along local z),
  ``EIz`` about local z (deflection v along local y); ``GJ`` the Saint-Venant
  torsional rigidity; ``rhoA`` the mass per length; ``rhoJ`` the polar mass
  moment of inertia per length (torsional inertia).
* The section fields are the rigidities of the element's section where it is
  uniform.  For a piezo (laminated) element whose PZT layers cover the whole
  element (the paper's layout) they are the *summed* laminate section
  (aluminium base + both PZT layers, Eq. 8-11), ``laminated`` is true and
  ``piezo`` is null, so a plain uniform beam element rebuilds it.  For partial
  coverage the section fields are the bare aluminium base and ``piezo`` gives
  the patch ``[a, b]`` (m from node i) and the increments ``d*`` to *add* to the
  base over it (piecewise-constant section; jaxplat integrates the cubic Hermite
  element over the three pieces).
* Element matrices (what jaxplat assembles): standard 12-DOF stiffness
  (Przemieniecki), consistent mass with cubic Hermite bending and ``rhoA``
  (rotary inertia of the section neglected), linear axial (``rhoA``) and linear
  torsion (``rhoJ``) shape functions.

``supports``: node ids clamped in all 6 DOF ([22, 23, 24, 25]).

``rigid_links``: list of ``{"master": 1, "slaves": [2, 3, 4, 5]}``; a slave's
translation is ``u_m + theta_m x (x_s - x_m)``, its rotation ``theta_m``.

``lumped_masses``: list of ``{"node": 1, "m": kg, "Ixx", "Iyy", "Izz": kg m^2}``
(global axes, added to the node's 6 DOF).

``damping``: ``{"type": "rayleigh", "stiffness_coef": s, "mass_coef": 1/s}``
(``C = stiffness_coef K + mass_coef M``).

``piezo_pairs``: list of ``{"pair": 1..8, "beam": paper element}`` (Table 1).

``frequencies_hz``, ``mode_kinds``: jaxplat's lowest natural frequencies (Hz) and
their classification, the reference for a rebuild.

``design``: :func:`design_to_dict` of the design (every parameter).

Other formats
=============

* :func:`export_opensees`: a runnable OpenSeesPy script (prints its frequencies as
  JSON).  :func:`export_apdl`: an ANSYS Mechanical APDL input like the paper's
  model.  Both are documented in ``docs/export.md``.
* :func:`save_npz` / :func:`load_npz`: arrays only (``allow_pickle=False``).
* :func:`save_statespace` / :func:`load_statespace`, :func:`to_control`.
* :func:`save_design` / :func:`load_design`: ``design.json``, exact round trip.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
from pathlib import Path

import numpy as np


def json_safe(obj):
    """A result tree made strict-JSON safe: non-finite floats (an unstable loop's inf RMS)
    become ``None`` and NumPy scalars become Python numbers; dicts, lists and tuples recurse."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj

__all__ = [
    "SCHEMA_VERSION",
    "model_dict",
    "export_json",
    "load_model_json",
    "export_opensees",
    "opensees_script",
    "export_apdl",
    "apdl_input",
    "save_npz",
    "load_npz",
    "save_statespace",
    "load_statespace",
    "to_control",
    "design_to_dict",
    "design_from_dict",
    "save_design",
    "load_design",
]

SCHEMA_VERSION = 1
DESIGN_SCHEMA_VERSION = 1
_SECTION_KEYS = ("EA", "EIy", "EIz", "GJ", "rhoA", "rhoJ")
_COVER_TOL = 1e-12


def _version() -> str:
    from . import __version__

    return __version__


def _f(x) -> float:
    return float(np.asarray(x, dtype=np.float64))


# --------------------------------------------------------------------------- neutral model
def model_dict(design, n_modes: int = 6, *, frequencies: bool = True) -> dict:
    """The neutral model of ``design`` as a JSON-serialisable dict (schema in the module docstring).

    Args:
        design: a concrete :class:`jaxplat.design.Design`.
        n_modes: number of reference frequencies to include.
        frequencies: compute ``frequencies_hz``/``mode_kinds`` with :mod:`jaxplat.modal`
            (set False to skip the eigen-solution).
    """
    from .design import CLAMPED_NODES, LINKED_NODES, RWA_NODE, validate_design
    from .frame import element_data

    validate_design(design)
    data = element_data(design)
    msh = data["mesh"]
    xyz = np.asarray(data["xyz"], dtype=np.float64)
    L = np.asarray(data["L"], dtype=np.float64)
    vecxz = np.asarray(data["vecxz"], dtype=np.float64)
    a = np.asarray(data["a"], dtype=np.float64)
    b = np.asarray(data["b"], dtype=np.float64)
    base = {k: np.asarray(getattr(data["base"], k), dtype=np.float64) for k in _SECTION_KEYS}
    patch = {k: np.asarray(getattr(data["patch"], k), dtype=np.float64) for k in _SECTION_KEYS}

    nodes = [{"id": i + 1, "xyz": xyz[i].tolist()} for i in range(msh.n_nodes)]
    elements = []
    for e in range(msh.n_elements):
        Le = L[e]
        has_patch = bool(patch["EA"][e] > 0 and (b[e] - a[e]) > _COVER_TOL * Le)
        full = has_patch and a[e] <= _COVER_TOL * Le and b[e] >= Le * (1 - _COVER_TOL)
        sec = {k: float(base[k][e] + (patch[k][e] if full else 0.0)) for k in _SECTION_KEYS}
        el = {
            "id": e + 1,
            "beam": int(msh.beam[e]),
            "nodes": [int(msh.conn[e, 0]) + 1, int(msh.conn[e, 1]) + 1],
            "vecxz": vecxz[e].tolist(),
            "L": float(Le),
            **sec,
            "laminated": has_patch,
            "piezo": None,
        }
        if has_patch and not full:
            el["piezo"] = {"a": float(a[e]), "b": float(b[e]),
                           **{f"d{k}": float(patch[k][e]) for k in _SECTION_KEYS}}
        elements.append(el)

    r = design.rwa
    inertia = np.asarray(r.inertia, dtype=np.float64)
    supports = [int(n) for n in CLAMPED_NODES]
    slaves = [int(n) for n in LINKED_NODES]
    out = {
        "schema_version": SCHEMA_VERSION,
        "units": "SI",
        "generator": f"jaxplat {_version()}",
        "dof_order": ["ux", "uy", "uz", "rx", "ry", "rz"],
        "n_sub": int(design.n_sub),
        "n_dof": 6 * (msh.n_nodes - len(supports) - len(slaves)),
        "conventions": {
            "local_axes": "x from node i to node j; z in the plane of x and vecxz; y = z cross x",
            "EIy": "bending rigidity about local y (deflection along local z)",
            "EIz": "bending rigidity about local z (deflection along local y)",
            "rhoJ": "polar mass moment of inertia per unit length (torsional inertia)",
            "mass": "consistent: cubic Hermite bending with rhoA (no rotary inertia), "
                    "linear axial (rhoA) and torsion (rhoJ)",
            "sections": "full-coverage laminated elements carry the summed section (piezo = null); "
                        "partial coverage: base section plus piezo increments over [a, b] from node i",
        },
        "nodes": nodes,
        "elements": elements,
        "supports": supports,
        "rigid_links": [{"master": int(RWA_NODE), "slaves": slaves}],
        "lumped_masses": [{"node": int(RWA_NODE), "m": _f(r.mass), "Ixx": float(inertia[0]),
                           "Iyy": float(inertia[1]), "Izz": float(inertia[2])}],
        "damping": {"type": "rayleigh", "stiffness_coef": _f(design.damping.stiffness_coef),
                    "mass_coef": _f(design.damping.mass_coef)},
        "piezo_pairs": [{"pair": i + 1, "beam": int(bm)} for i, bm in enumerate(design.piezo.beams)],
    }
    if frequencies:
        from .modal import classify_modes

        m = _checked_modes(design, n_modes)
        out["frequencies_hz"] = np.asarray(m.frequencies_hz, dtype=np.float64).tolist()
        out["mode_kinds"] = list(classify_modes(m, design))
    out["design"] = design_to_dict(design)
    return out


def _checked_modes(design, n_modes):
    """``jaxplat.modal.modes`` with an absolute rigid-body check (lowest mode above 1 mHz).

    ``modes(check=True)`` compares the lowest eigenvalue with the largest one, which
    rejects sound meshes with ``n_sub >= 2`` (their stiffest modes exceed 1e9 times
    the lowest); an absolute floor is used here instead.
    """
    from .modal import modes

    m = modes(design, n_modes, check=False)
    lam0 = float(np.asarray(m.omega2)[0])
    if not lam0 > (2 * np.pi * 1e-3) ** 2:
        raise ValueError(f"structure has rigid-body/mechanism modes: lowest omega^2 = {lam0:.3e} (rad/s)^2")
    return m


def _write_text(path, text: str) -> Path:
    path = Path(path)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def export_json(design, path, n_modes: int = 6) -> Path:
    """Write :func:`model_dict` to ``path`` (JSON).  Returns the path."""
    return _write_text(path, json.dumps(model_dict(design, n_modes), indent=1) + "\n")


_REQUIRED_MODEL_KEYS = ("schema_version", "units", "nodes", "elements", "supports", "rigid_links",
                        "lumped_masses")


def load_model_json(path) -> dict:
    """Read a neutral model JSON file and check its schema version and top-level keys.

    Raises:
        ValueError: not a model file, or an unsupported ``schema_version``.
    """
    path = Path(path)
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not a valid JSON file: {e}") from None
    if not isinstance(d, dict):
        raise ValueError(f"{path}: expected a JSON object (jaxplat model), got {type(d).__name__}")
    missing = [k for k in _REQUIRED_MODEL_KEYS if k not in d]
    if missing:
        raise ValueError(f"{path}: not a jaxplat model file: missing key(s) {missing}")
    if d["schema_version"] != SCHEMA_VERSION:
        raise ValueError(f"{path}: unsupported schema_version {d['schema_version']!r} "
                         f"(this jaxplat reads {SCHEMA_VERSION})")
    if d["units"] != "SI":
        raise ValueError(f"{path}: unsupported units {d['units']!r} (expected 'SI')")
    return d


def _uniform_pieces(model: dict):
    """Nodes and uniform elements of the model, splitting partially covered elements at a and b.

    Returns:
        ``(nodes, elements)``: ``nodes`` a list of ``(id, x, y, z)``; ``elements`` a
        list of dicts with ``id``, ``nodes``, ``vecxz``, ``L``, the six section
        fields and ``source`` (the model element id).
    """
    nodes = [(n["id"], *n["xyz"]) for n in model["nodes"]]
    coords = {n["id"]: np.asarray(n["xyz"], dtype=np.float64) for n in model["nodes"]}
    next_node = max(coords) + 1
    out = []
    for el in model["elements"]:
        i, j = el["nodes"]
        p = el["piezo"]
        if p is None:
            out.append({**{k: el[k] for k in ("nodes", "vecxz", "L", *_SECTION_KEYS)}, "source": el["id"]})
            continue
        Le = el["L"]
        cuts = [0.0, p["a"], p["b"], Le]
        chain = [i]
        pieces = []
        for s in range(3):
            x0, x1 = cuts[s], cuts[s + 1]
            if x1 - x0 <= _COVER_TOL * Le:
                continue
            pieces.append((x0, x1, s == 1))
        for k, (_, x1, _) in enumerate(pieces):
            if k == len(pieces) - 1:
                chain.append(j)
            else:
                xyz = coords[i] + (coords[j] - coords[i]) * (x1 / Le)
                nodes.append((next_node, *xyz.tolist()))
                coords[next_node] = xyz
                chain.append(next_node)
                next_node += 1
        for k, (x0, x1, on) in enumerate(pieces):
            sec = {key: el[key] + (p["d" + key] if on else 0.0) for key in _SECTION_KEYS}
            out.append({"nodes": [chain[k], chain[k + 1]], "vecxz": el["vecxz"], "L": x1 - x0, **sec,
                        "source": el["id"]})
    for n, el in enumerate(out):
        el["id"] = n + 1
    return nodes, out


# --------------------------------------------------------------------------- OpenSees
_OPENSEES_TEMPLATE = '''"""OpenSeesPy model of the jaxplat piezoelectric micro-vibration platform.

Generated by {generator} on {date} from the neutral model (docs/export.md).
Units: SI (m, N, kg).  Run:   python {name}
It prints one JSON line {{"frequencies_hz": [...]}} with the lowest {n_modes} natural
frequencies; jaxplat's own values are in JAXPLAT_FREQUENCIES_HZ below.

Model: elasticBeamColumn elements (Euler-Bernoulli, geomTransf Linear with the
element's vecxz) with E = 1 and the rigidities passed as A = EA, Iy = EIy, Iz = EIz;
G and J are chosen per element so that G*J = GJ and the consistent mass's
torsional inertia (OpenSees: rhoA * J / A) equals rhoJ.  -cMass: consistent mass,
as in jaxplat.  Nodes 22-25 clamped; nodes 2-5 rigidly linked to node 1
(rigidLink beam, Transformation constraint handler); the RWA lumped at node 1.
Elements with partial PZT coverage are split at the patch ends.
"""

import json
import math

import openseespy.opensees as ops

JAXPLAT_FREQUENCIES_HZ = {freqs}
N_MODES = {n_modes}

# (tag, x, y, z)
NODES = [
{nodes}
]

# (tag, node_i, node_j, EA, GJ, EIy, EIz, rhoA, rhoJ, vecxz_x, vecxz_y, vecxz_z)
ELEMENTS = [
{elements}
]

SUPPORTS = {supports}
RIGID_LINKS = {links}  # (master, slave)
# (node, m, Ixx, Iyy, Izz)
LUMPED_MASSES = {masses}


def build():
    ops.wipe()
    ops.model("basic", "-ndm", 3, "-ndf", 6)
    for tag, x, y, z in NODES:
        ops.node(tag, x, y, z)
    for n in SUPPORTS:
        ops.fix(n, 1, 1, 1, 1, 1, 1)
    for node, m, ixx, iyy, izz in LUMPED_MASSES:
        ops.mass(node, m, m, m, ixx, iyy, izz)
    for tag, i, j, ea, gj, eiy, eiz, rhoa, rhoj, vx, vy, vz in ELEMENTS:
        ops.geomTransf("Linear", tag, vx, vy, vz)
        g = gj * rhoa / (ea * rhoj) if rhoj > 0 else 1.0
        ops.element("elasticBeamColumn", tag, i, j, ea, 1.0, g, gj / g, eiy, eiz, tag,
                    "-mass", rhoa, "-cMass")
    for master, slave in RIGID_LINKS:
        ops.rigidLink("beam", master, slave)
    ops.constraints("Transformation")
    ops.numberer("RCM")
    ops.system("BandGeneral")
    ops.algorithm("Linear")
    ops.integrator("LoadControl", 1.0)
    ops.analysis("Static")


def frequencies(n=N_MODES):
    build()
    try:
        lam = ops.eigen(n)
    except Exception:  # fall back to the dense solver
        lam = []
    if len(lam) != n or min(lam) <= 0:
        lam = ops.eigen("-fullGenLapack", n)
    return [math.sqrt(v) / (2.0 * math.pi) for v in lam]


if __name__ == "__main__":
    print(json.dumps({{"frequencies_hz": frequencies(), "jaxplat_frequencies_hz": JAXPLAT_FREQUENCIES_HZ}}))
'''


def _rows(rows) -> str:
    return "\n".join("    (" + ", ".join(repr(v) for v in r) + ")," for r in rows)


def opensees_script(design_or_model, n_modes: int = 6, name: str = "platform_opensees.py") -> str:
    """The OpenSeesPy script text for a design (or a :func:`model_dict`)."""
    model = design_or_model if isinstance(design_or_model, dict) else model_dict(design_or_model, n_modes)
    nodes, elements = _uniform_pieces(model)
    node_rows = [(int(t), float(x), float(y), float(z)) for t, x, y, z in nodes]
    el_rows = [(el["id"], *el["nodes"], *(float(el[k]) for k in ("EA", "GJ", "EIy", "EIz", "rhoA", "rhoJ")),
                *(float(v) for v in el["vecxz"])) for el in elements]
    links = [(lk["master"], s) for lk in model["rigid_links"] for s in lk["slaves"]]
    masses = [(lm["node"], lm["m"], lm["Ixx"], lm["Iyy"], lm["Izz"]) for lm in model["lumped_masses"]]
    return _OPENSEES_TEMPLATE.format(
        generator=model.get("generator", "jaxplat"),
        date=_dt.date.today().isoformat(),
        name=name,
        n_modes=int(n_modes),
        freqs=repr(list(model.get("frequencies_hz", []))),
        nodes=_rows(node_rows),
        elements=_rows(el_rows),
        supports=repr(list(model["supports"])),
        links=repr(links),
        masses=repr(masses),
    )


def export_opensees(design, path, n_modes: int = 6) -> Path:
    """Write a runnable OpenSeesPy script of the platform (``python path`` prints frequencies as JSON).

    OpenSeesPy is not a jaxplat dependency; the script needs it only when it runs.
    """
    path = Path(path)
    return _write_text(path, opensees_script(design, n_modes, name=path.name))


# --------------------------------------------------------------------------- ANSYS APDL
def apdl_input(design_or_model, n_modes: int = 6, element: str = "BEAM188") -> str:
    """ANSYS Mechanical APDL input text (see :func:`export_apdl`)."""
    model = design_or_model if isinstance(design_or_model, dict) else model_dict(design_or_model, n_modes)
    element = element.upper()
    if element not in ("BEAM188", "BEAM4"):
        raise ValueError(f"export_apdl: element must be 'BEAM188' or 'BEAM4', got {element!r}")
    nodes, elements = _uniform_pieces(model)
    al = model.get("design", {}).get("aluminium", {})
    e_ref = float(al.get("E", 73.1e9))
    g_ref = float(al.get("G", 30e9))
    nu_ref = e_ref / (2 * g_ref) - 1.0
    props: dict = {}
    for el in elements:
        key = tuple(float(el[k]) for k in _SECTION_KEYS)
        el["prop"] = props.setdefault(key, len(props) + 1)
    n_max = max(t for t, *_ in nodes)
    k_base = 10 ** len(str(n_max + len(elements)))  # orientation nodes K: k_base + element id
    coords = {t: np.array([x, y, z]) for t, x, y, z in nodes}
    r = repr
    out = [
        f"! ANSYS Mechanical APDL model of the jaxplat platform ({model.get('generator', 'jaxplat')},"
        f" {_dt.date.today().isoformat()}).",
        "! Units: SI (m, N, kg, Pa).  Neutral model and conventions: docs/export.md.",
        "! Modal analysis like the paper's (Sec. 4.1, Fig. 6): beams, MASS21 at the RWA centroid,",
        "! rigid regions (CERIG) from node 1 to the beam tops, base nodes clamped, Block Lanczos.",
        f"! jaxplat frequencies (Hz): {', '.join(f'{v:.6f}' for v in model.get('frequencies_hz', []))}",
        "! Section properties are equivalent rigidities: for property set p, EX = E_ref and",
        "!   A = EA/E_ref, Iyy = EIy/E_ref, Izz = EIz/E_ref, J = GJ/G_ref, DENS = rhoA/A,",
        "! so EA, EI, GJ and the mass per length are exact (laminated piezo beams included).",
        "! Orientation node K (id = %d + element id) = node I + vecxz: local z lies in the" % k_base,
        "! plane of I, J and K, as in jaxplat (EIy: bending about local y).",
        "/PREP7",
    ]
    if element == "BEAM188":
        out += ["ET,1,BEAM188", "KEYOPT,1,3,3              ! cubic shape functions along the length"]
    else:
        out += ["ET,1,BEAM4                ! 3-D elastic beam (Euler-Bernoulli), as in the paper"]
    out += ["ET,2,MASS21", "KEYOPT,2,3,0              ! 3-D mass with rotary inertia", ""]
    out.append("! ---- materials and sections (one set per distinct section)")
    for key, p in props.items():
        ea, eiy, eiz, gj, rhoa, rhoj = key
        area = ea / e_ref
        out += [f"! set {p}: EA={r(ea)} EIy={r(eiy)} EIz={r(eiz)} GJ={r(gj)} rhoA={r(rhoa)} rhoJ={r(rhoj)}",
                f"MP,EX,{p},{r(e_ref)}", f"MP,PRXY,{p},{r(nu_ref)}", f"MP,GXY,{p},{r(g_ref)}",
                f"MP,DENS,{p},{r(rhoa / area)}"]
        if element == "BEAM188":
            out += [f"SECTYPE,{p},BEAM,ASEC",
                    f"SECDATA,{r(area)},{r(eiy / e_ref)},0,{r(eiz / e_ref)},0,{r(gj / g_ref)}",
                    f"SECCONTROL,{r(1e6 * g_ref * area)},{r(1e6 * g_ref * area)}"
                    "   ! shear-rigid: Euler-Bernoulli like jaxplat"]
        else:
            izz, iyy = eiz / e_ref, eiy / e_ref
            tkz, tky = (12 * iyy / area) ** 0.5, (12 * izz / area) ** 0.5
            out += [f"R,{p},{r(area)},{r(izz)},{r(iyy)},{r(tkz)},{r(tky)},0",
                    f"RMORE,0,{r(gj / g_ref)}"]
    out += ["", "! ---- nodes (id, x, y, z)"]
    out += [f"N,{t},{r(float(x))},{r(float(y))},{r(float(z))}" for t, x, y, z in nodes]
    out += ["! orientation nodes K"]
    for el in elements:
        i = el["nodes"][0]
        k = coords[i] + np.asarray(el["vecxz"], dtype=np.float64) * el["L"]
        out.append(f"N,{k_base + el['id']},{r(float(k[0]))},{r(float(k[1]))},{r(float(k[2]))}")
    out += ["", "! ---- beam elements (EN, id, I, J, K)", "TYPE,1"]
    for el in elements:
        p = el["prop"]
        sel = f"SECNUM,{p}" if element == "BEAM188" else f"REAL,{p}"
        out.append(f"MAT,{p}$ {sel}$ EN,{el['id']},{el['nodes'][0]},{el['nodes'][1]},{k_base + el['id']}")
    n_el = len(elements)
    out += ["", "! ---- RWA: MASS21 (MASSX, MASSY, MASSZ, IXX, IYY, IZZ)", "TYPE,2"]
    for q, lm in enumerate(model["lumped_masses"]):
        rs = 1000 + q + 1
        out += [f"R,{rs},{r(lm['m'])},{r(lm['m'])},{r(lm['m'])},{r(lm['Ixx'])},{r(lm['Iyy'])},{r(lm['Izz'])}",
                f"REAL,{rs}$ EN,{n_el + q + 1},{lm['node']}"]
    out += ["", "! ---- rigid regions: beam tops follow the RWA centroid (all 6 DOF)"]
    for lk in model["rigid_links"]:
        out += [f"CERIG,{lk['master']},{s},ALL" for s in lk["slaves"]]
    out += ["", "! ---- supports: base nodes clamped"]
    out += [f"D,{n},ALL,0" for n in model["supports"]]
    out += ["FINISH", "", "/SOLU", "ANTYPE,MODAL", f"MODOPT,LANB,{int(n_modes)}", f"MXPAND,{int(n_modes)}",
            "SOLVE", "FINISH", "", "/POST1", "SET,LIST",
            f"*DIM,FRQ,ARRAY,{int(n_modes)}", f"*DO,II,1,{int(n_modes)}", "*GET,FRQ(II),MODE,II,FREQ",
            "*ENDDO", "*CFOPEN,jaxplat_frequencies,txt", "*VWRITE,FRQ(1)", "(E24.15)", "*CFCLOS",
            "FINISH", ""]
    return "\n".join(out)


def export_apdl(design, path, n_modes: int = 6, element: str = "BEAM188") -> Path:
    """Write an ANSYS Mechanical APDL input of the platform's modal analysis.

    Beam elements (``element="BEAM188"``, shear-rigid with cubic shape functions,
    or ``"BEAM4"`` as in the paper) with equivalent section properties, MASS21
    at node 1 with the RWA's mass and rotary inertias, CERIG rigid regions from
    node 1 to nodes 2-5, ``D,ALL`` at nodes 22-25, ``ANTYPE,MODAL`` with
    ``MODOPT,LANB``.  Not runnable without ANSYS; see ``docs/export.md``.
    """
    return _write_text(path, apdl_input(design, n_modes, element))


# --------------------------------------------------------------------------- arrays
def save_npz(path, **arrays) -> Path:
    """Save arrays to a compressed ``.npz`` that loads with ``allow_pickle=False``.

    Raises:
        ValueError: an array has ``dtype=object`` (it would need pickle).
    """
    out = {}
    for k, v in arrays.items():
        a = np.asarray(v)
        if a.dtype == object:
            raise ValueError(f"save_npz: array {k!r} has dtype=object (would need pickle); "
                             "convert it to a numeric or string array")
        out[k] = a
    path = Path(path)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **out)
    return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")


def load_npz(path) -> dict:
    """Load every array of an ``.npz`` with ``allow_pickle=False``.

    Raises:
        ValueError: the file holds an object (pickled) array.
    """
    out = {}
    with np.load(path, allow_pickle=False) as f:
        for k in f.files:
            try:
                out[k] = f[k]
            except ValueError as e:
                raise ValueError(f"{path}: array {k!r} is an object array and cannot be loaded "
                                 f"with allow_pickle=False ({e})") from None
    return out


def _plant_arrays(plant):
    return {k: np.asarray(getattr(plant, k), dtype=np.float64) for k in ("A", "B", "C", "E")}


def save_statespace(path, plant, noise_psd=None, **extra) -> Path:
    """Save a :class:`jaxplat.statespace.Plant` (``A, B, C, E`` and optional ``noise_psd``).

    ``.mat`` paths are written with :func:`scipy.io.savemat`; anything else as
    ``.npz`` (:func:`save_npz`).  Input/output names ``u1..um``, ``w1..wq``,
    ``y1..yp`` are stored alongside.

    Args:
        path: output file.
        plant: the plant (``x' = A x + B u + E w``, ``y = C x``).
        noise_psd: optional disturbance intensity (q, q) or (q,), N^2 s (two-sided PSD).
        **extra: more arrays to store.
    """
    arrs = _plant_arrays(plant)
    m, q, p = arrs["B"].shape[1], arrs["E"].shape[1], arrs["C"].shape[0]
    arrs["input_names"] = np.array([f"u{i + 1}" for i in range(m)] + [f"w{i + 1}" for i in range(q)])
    arrs["output_names"] = np.array([f"y{i + 1}" for i in range(p)])
    if noise_psd is not None:
        arrs["noise_psd"] = np.asarray(noise_psd, dtype=np.float64)
    for k, v in extra.items():
        arrs[k] = np.asarray(v)
    path = Path(path)
    if path.suffix == ".mat":
        from scipy.io import savemat

        if path.parent and not path.parent.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
        savemat(path, arrs)
        return path
    return save_npz(path, **arrs)


def load_statespace(path):
    """Read a file written by :func:`save_statespace`.

    Returns:
        ``(plant, extras)``: a :class:`jaxplat.statespace.Plant` (NumPy-backed arrays
        converted with ``jnp.asarray``) and a dict of the other arrays.
    """
    import jax.numpy as jnp

    from .statespace import Plant

    path = Path(path)
    if path.suffix == ".mat":
        from scipy.io import loadmat

        d = {k: v for k, v in loadmat(path).items() if not k.startswith("__")}
    else:
        d = load_npz(path)
    try:
        plant = Plant(*(jnp.asarray(d.pop(k)) for k in ("A", "B", "C", "E")))
    except KeyError as e:
        raise ValueError(f"{path}: not a state-space file (missing {e.args[0]!r})") from None
    return plant, d


def to_control(plant):
    """A ``control.StateSpace`` of the plant with inputs ``[u, w]`` and outputs ``y``.

    Raises:
        ImportError: python-control is not installed (it is optional).
    """
    try:
        import control
    except ImportError as e:
        raise ImportError("jaxplat.io.to_control needs the optional package python-control "
                          "(pip install control)") from e
    a = _plant_arrays(plant)
    m, q, p = a["B"].shape[1], a["E"].shape[1], a["C"].shape[0]
    return control.ss(a["A"], np.hstack([a["B"], a["E"]]), a["C"], np.zeros((p, m + q)),
                      inputs=[f"u{i + 1}" for i in range(m)] + [f"w{i + 1}" for i in range(q)],
                      outputs=[f"y{i + 1}" for i in range(p)], name="jaxplat_platform")


# --------------------------------------------------------------------------- design.json
def _is_static(f) -> bool:
    return bool(f.metadata.get("static", False))


def design_to_dict(design) -> dict:
    """Every leaf of a :class:`jaxplat.design.Design` as nested lists, plus its static fields.

    Layout: ``{"schema_version": 1, "n_sub": int, "aluminium": {"E": ..., ...}, ...,
    "piezo": {..., "beams": [5, 6, 7, 8, 13, 14, 15, 16]}}``.  Floats are written
    with Python's shortest round-trip repr, so :func:`design_from_dict` restores
    float64 leaves exactly.
    """
    out: dict = {"schema_version": DESIGN_SCHEMA_VERSION}
    for f in dataclasses.fields(design):
        v = getattr(design, f.name)
        if _is_static(f):
            out[f.name] = int(v) if isinstance(v, (int, np.integer)) else v
            continue
        sub = {}
        for g in dataclasses.fields(v):
            x = getattr(v, g.name)
            if _is_static(g):
                sub[g.name] = [int(t) for t in x] if isinstance(x, (tuple, list)) else x
            else:
                sub[g.name] = np.asarray(x, dtype=np.float64).tolist()
        out[f.name] = sub
    return out


def design_from_dict(d: dict, dtype=None):
    """Inverse of :func:`design_to_dict`; validates the result.

    Args:
        d: the dict.
        dtype: leaf dtype (default: JAX's default float; float64 needs ``jax_enable_x64``).

    Raises:
        ValueError: missing or unknown keys, wrong shapes or values.
    """
    import jax.numpy as jnp

    from .design import Design, validate_design

    if not isinstance(d, dict):
        raise ValueError(f"design dict: expected a dict, got {type(d).__name__}")
    ver = d.get("schema_version", DESIGN_SCHEMA_VERSION)
    if ver != DESIGN_SCHEMA_VERSION:
        raise ValueError(f"design dict: unsupported schema_version {ver!r}")
    dt = dtype or jnp.zeros(()).dtype
    kwargs = {}
    fields = {f.name: f for f in dataclasses.fields(Design)}
    unknown = set(d) - set(fields) - {"schema_version"}
    if unknown:
        raise ValueError(f"design dict: unknown key(s) {sorted(unknown)}; valid: {sorted(fields)}")
    for name, f in fields.items():
        if name not in d:
            if _is_static(f):
                continue  # keep the default
            raise ValueError(f"design dict: missing section {name!r}")
        v = d[name]
        if _is_static(f):
            kwargs[name] = int(v)
            continue
        cls = f.type if isinstance(f.type, type) else _resolve_type(name)
        sub_fields = {g.name: g for g in dataclasses.fields(cls)}
        if not isinstance(v, dict):
            raise ValueError(f"design dict: {name!r} must be an object, got {type(v).__name__}")
        unknown = set(v) - set(sub_fields)
        if unknown:
            raise ValueError(f"design dict: unknown key(s) {sorted(unknown)} in {name!r}; "
                             f"valid: {sorted(sub_fields)}")
        sub = {}
        for g_name, g in sub_fields.items():
            if g_name not in v:
                if _is_static(g):
                    continue
                raise ValueError(f"design dict: missing key {name}.{g_name}")
            x = v[g_name]
            if _is_static(g):
                sub[g_name] = tuple(int(t) for t in x)
            else:
                try:
                    sub[g_name] = jnp.asarray(np.asarray(x, dtype=np.float64), dtype=dt)
                except (TypeError, ValueError):
                    raise ValueError(f"design dict: {name}.{g_name} is not a numeric array: {x!r}") from None
        kwargs[name] = cls(**sub)
    return validate_design(Design(**kwargs))


def _resolve_type(name: str):
    from . import design as dmod

    return {"aluminium": dmod.Aluminium, "pzt": dmod.PZT, "geometry": dmod.Geometry,
            "sections": dmod.Sections, "piezo": dmod.PiezoLayout, "rwa": dmod.RWA,
            "damping": dmod.Damping}[name]


def save_design(design, path) -> Path:
    """Write ``design.json`` (:func:`design_to_dict`)."""
    return _write_text(path, json.dumps(design_to_dict(design), indent=1) + "\n")


def load_design(path, dtype=None):
    """Read a ``design.json`` written by :func:`save_design`."""
    path = Path(path)
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not a valid JSON file: {e}") from None
    try:
        return design_from_dict(d, dtype)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
