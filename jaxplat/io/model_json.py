"""The neutral model JSON (``schema_version`` 1): build, write, read (docs/export.md)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..design import CLAMPED_NODES, LINKED_NODES, RWA_NODE, validate_design
from ..errors import ConfigError
from ..structure.frame import element_data, section_data
from ..structure.modal import checked_modes, classify_modes
from .design_json import design_to_dict
from .files import as_float, generator_version, strict_json, write_text

__all__ = ["SCHEMA_VERSION", "SECTION_KEYS", "TIMOSHENKO_KEYS", "COVER_TOL", "model_dict", "export_json", "load_model_json",
           "uniform_pieces"]

SCHEMA_VERSION = 1
SECTION_KEYS = ("EA", "EIy", "EIz", "GJ", "rhoA", "rhoJ")
#: Shear rigidities (N) and rotary inertias per length (kg m) of every section: what a
#: Timoshenko rebuild needs (``beam_theory = "timoshenko"``); written for every model.
TIMOSHENKO_KEYS = ("GAy", "GAz", "rhoIy", "rhoIz")
COVER_TOL = 1e-12


def model_dict(design, n_modes: int = 6, *, frequencies: bool = True) -> dict:
    """The neutral model of ``design`` as a JSON-serialisable dict (schema in the module docstring).

    Args:
        design: a concrete :class:`jaxplat.design.Design`.
        n_modes: number of reference frequencies to include.
        frequencies: compute ``frequencies_hz``/``mode_kinds`` with :mod:`jaxplat.structure.modal`
            (set False to skip the eigen-solution).
    """
    validate_design(design)
    data = element_data(design)
    msh = data["mesh"]
    xyz = np.asarray(data["xyz"], dtype=np.float64)
    L = np.asarray(data["L"], dtype=np.float64)
    vecxz = np.asarray(data["vecxz"], dtype=np.float64)
    a = np.asarray(data["a"], dtype=np.float64)
    b = np.asarray(data["b"], dtype=np.float64)
    sd = section_data(design)  # the Timoshenko section set (shear rigidities, rotary inertias)
    keys = SECTION_KEYS + TIMOSHENKO_KEYS
    base = {k: np.asarray(getattr(sd["base"], k), dtype=np.float64) for k in keys}
    patch = {k: np.asarray(getattr(sd["patch"], k), dtype=np.float64) for k in keys}

    nodes = [{"id": i + 1, "xyz": xyz[i].tolist()} for i in range(msh.n_nodes)]
    elements = []
    for e in range(msh.n_elements):
        Le = L[e]
        has_patch = bool(patch["EA"][e] > 0 and (b[e] - a[e]) > COVER_TOL * Le)
        full = has_patch and a[e] <= COVER_TOL * Le and b[e] >= Le * (1 - COVER_TOL)
        sec = {k: float(base[k][e] + (patch[k][e] if full else 0.0)) for k in keys}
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
                           **{f"d{k}": float(patch[k][e]) for k in keys}}
        elements.append(el)

    r = design.rwa
    inertia = np.asarray(r.inertia, dtype=np.float64)
    supports = [int(n) for n in CLAMPED_NODES]
    slaves = [int(n) for n in LINKED_NODES]
    out = {
        "schema_version": SCHEMA_VERSION,
        "units": "SI",
        "generator": f"jaxplat {generator_version()}",
        "dof_order": ["ux", "uy", "uz", "rx", "ry", "rz"],
        "n_sub": int(design.n_sub),
        "beam_theory": str(design.beam_theory),
        "n_dof": 6 * (msh.n_nodes - len(supports) - len(slaves)),
        "conventions": {
            "local_axes": "x from node i to node j; z in the plane of x and vecxz; y = z cross x",
            "EIy": "bending rigidity about local y (deflection along local z)",
            "EIz": "bending rigidity about local z (deflection along local y)",
            "rhoJ": "polar mass moment of inertia per unit length (torsional inertia)",
            "mass": "euler_bernoulli: consistent, cubic Hermite bending with rhoA (no rotary inertia), "
                    "linear axial (rhoA) and torsion (rhoJ); timoshenko: consistent with shear "
                    "deformation (GAy, GAz) and rotary inertia (rhoIy, rhoIz)",
            "GAy": "shear rigidity for deflection along local y (k G A), N; GAz likewise along z",
            "rhoIy": "rotary inertia per length about local y (rho I), kg m; rhoIz about local z",
            "sections": "full-coverage laminated elements carry the summed section (piezo = null); "
                        "partial coverage: base section plus piezo increments over [a, b] from node i",
        },
        "nodes": nodes,
        "elements": elements,
        "supports": supports,
        "rigid_links": [{"master": int(RWA_NODE), "slaves": slaves}],
        "lumped_masses": [{"node": int(RWA_NODE), "m": as_float(r.mass), "Ixx": float(inertia[0]),
                           "Iyy": float(inertia[1]), "Izz": float(inertia[2])}],
        "damping": {"type": "rayleigh", "stiffness_coef": as_float(design.damping.stiffness_coef),
                    "mass_coef": as_float(design.damping.mass_coef)},
        "piezo_pairs": [{"pair": i + 1, "beam": int(bm)} for i, bm in enumerate(design.piezo.beams)],
    }
    if frequencies:
        m = checked_modes(design, n_modes)
        out["frequencies_hz"] = np.asarray(m.frequencies_hz, dtype=np.float64).tolist()
        out["mode_kinds"] = list(classify_modes(m, design))
    out["design"] = design_to_dict(design)
    return out


def export_json(design, path, n_modes: int = 6) -> Path:
    """Write :func:`model_dict` to ``path`` (JSON).  Returns the path."""
    return write_text(path, json.dumps(strict_json(model_dict(design, n_modes), name="model"), indent=1, allow_nan=False) + "\n")


_REQUIRED_MODEL_KEYS = ("schema_version", "units", "nodes", "elements", "supports", "rigid_links",
                        "lumped_masses")


def load_model_json(path) -> dict:
    """Read a neutral model JSON file and check its schema version and top-level keys.

    Raises:
        ConfigError: not a model file (:func:`jaxplat.io.runfiles.read_json`), or an
            unsupported ``schema_version``.
    """
    from .runfiles import read_json

    path = Path(path)
    d = read_json(path)
    if not isinstance(d, dict):
        raise ConfigError(f"{path}: expected a JSON object (jaxplat model), got {type(d).__name__}")
    missing = [k for k in _REQUIRED_MODEL_KEYS if k not in d]
    if missing:
        raise ConfigError(f"{path}: not a jaxplat model file: missing key(s) {missing}")
    if d["schema_version"] != SCHEMA_VERSION:
        raise ConfigError(f"{path}: unsupported schema_version {d['schema_version']!r} "
                         f"(this jaxplat reads {SCHEMA_VERSION})")
    if d["units"] != "SI":
        raise ConfigError(f"{path}: unsupported units {d['units']!r} (expected 'SI')")
    return d


def _keys(el) -> tuple:
    """The section keys an element carries (models written before the Timoshenko keys lack them)."""
    return SECTION_KEYS + tuple(k for k in TIMOSHENKO_KEYS if k in el)


def uniform_pieces(model: dict):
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
            out.append({**{k: el[k] for k in ("nodes", "vecxz", "L", *_keys(el))}, "source": el["id"]})
            continue
        Le = el["L"]
        cuts = [0.0, p["a"], p["b"], Le]
        chain = [i]
        pieces = []
        for s in range(3):
            x0, x1 = cuts[s], cuts[s + 1]
            if x1 - x0 <= COVER_TOL * Le:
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
            sec = {key: el[key] + (p["d" + key] if on else 0.0) for key in _keys(el)}
            out.append({"nodes": [chain[k], chain[k + 1]], "vecxz": el["vecxz"], "L": x1 - x0, **sec,
                        "source": el["id"]})
    for n, el in enumerate(out):
        el["id"] = n + 1
    return nodes, out
