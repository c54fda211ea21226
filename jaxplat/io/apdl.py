"""ANSYS Mechanical APDL export of the neutral model (docs/export.md)."""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from .files import write_text
from .model_json import SECTION_KEYS, model_dict, uniform_pieces

__all__ = ["apdl_input", "export_apdl"]


def _comment_safe(text) -> str:
    """``text`` reduced to printable ASCII on one line (it goes into an APDL ``!`` comment)."""
    return "".join(c if 32 <= ord(c) < 127 else "?" for c in str(text))[:200]


def apdl_input(design_or_model, n_modes: int = 6, element: str = "BEAM188") -> str:
    """ANSYS Mechanical APDL input text (see :func:`export_apdl`)."""
    model = design_or_model if isinstance(design_or_model, dict) else model_dict(design_or_model, n_modes)
    element = element.upper()
    if element not in ("BEAM188", "BEAM4"):
        raise ConfigError(f"export_apdl: element must be 'BEAM188' or 'BEAM4', got {element!r}")
    nodes, elements = uniform_pieces(model)
    al = model.get("design", {}).get("aluminium", {})
    e_ref = float(al.get("E", 73.1e9))
    g_ref = float(al.get("G", 30e9))
    nu_ref = e_ref / (2 * g_ref) - 1.0
    timoshenko = model.get("beam_theory") == "timoshenko" and element == "BEAM188"
    props: dict = {}
    shear: dict = {}
    for el in elements:
        key = tuple(float(el[k]) for k in SECTION_KEYS)
        sh = (float(el.get("GAy", 0.0)), float(el.get("GAz", 0.0)))
        el["prop"] = props.setdefault(key + (sh if timoshenko else ()), len(props) + 1)
        shear[el["prop"]] = sh
    n_max = max(t for t, *_ in nodes)
    k_base = 10 ** len(str(n_max + len(elements)))  # orientation nodes K: k_base + element id
    coords = {t: np.array([x, y, z]) for t, x, y, z in nodes}
    r = repr
    out = [
        f"! ANSYS Mechanical APDL model of the jaxplat platform ({_comment_safe(model.get('generator', 'jaxplat'))},"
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
        ea, eiy, eiz, gj, rhoa, rhoj = key[:6]
        area = ea / e_ref
        out += [f"! set {p}: EA={r(ea)} EIy={r(eiy)} EIz={r(eiz)} GJ={r(gj)} rhoA={r(rhoa)} rhoJ={r(rhoj)}",
                f"MP,EX,{p},{r(e_ref)}", f"MP,PRXY,{p},{r(nu_ref)}", f"MP,GXY,{p},{r(g_ref)}",
                f"MP,DENS,{p},{r(rhoa / area)}"]
        if element == "BEAM188":
            out += [f"SECTYPE,{p},BEAM,ASEC",
                    f"SECDATA,{r(area)},{r(eiy / e_ref)},0,{r(eiz / e_ref)},0,{r(gj / g_ref)}",
                    (f"SECCONTROL,{r(shear[p][1])},{r(shear[p][0])}   ! transverse shear stiffness GAz, GAy"
                     " (Timoshenko, like jaxplat)" if timoshenko else
                     f"SECCONTROL,{r(1e6 * g_ref * area)},{r(1e6 * g_ref * area)}"
                     "   ! shear-rigid: Euler-Bernoulli like jaxplat")]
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
    return write_text(path, apdl_input(design, n_modes, element))
