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
* :func:`save_statespace` / :func:`load_statespace`, :func:`to_control` (the open-loop plant) and
  :func:`loop_to_control` (the realistic loop at the fast rate: plant, compensator, the loop at the
  plant input, the closed loop) as python-control objects.
* :func:`save_design` / :func:`load_design`: ``design.json``, exact round trip.
* :func:`read_json`, :func:`read_npz`, :func:`controller_from_arrays`: the validated
  readers of every file read back from disk (:mod:`jaxplat.io.runfiles`).
"""

from .apdl import apdl_input, export_apdl
from .arrays import (
    load_npz,
    load_statespace,
    loop_to_control,
    save_npz,
    save_statespace,
    to_control,
)
from .design_json import (
    DESIGN_SCHEMA_VERSION,
    design_from_dict,
    design_to_dict,
    load_design,
    save_design,
)
from .files import json_safe, replace_atomically, strict_json, write_bytes, write_text
from .model_json import SCHEMA_VERSION, export_json, load_model_json, model_dict, uniform_pieces
from .opensees import export_opensees, opensees_script
from .runfiles import CONTROLLER_SPEC, ArraySpec, controller_from_arrays, read_json, read_npz

__all__ = [
    "SCHEMA_VERSION", "DESIGN_SCHEMA_VERSION", "model_dict", "export_json", "load_model_json", "uniform_pieces",
    "export_opensees", "opensees_script", "export_apdl", "apdl_input", "save_npz", "load_npz",
    "save_statespace", "load_statespace", "to_control", "loop_to_control", "design_to_dict", "design_from_dict", "save_design",
    "load_design", "json_safe", "strict_json", "write_text", "write_bytes", "replace_atomically",
    "read_json", "read_npz", "ArraySpec", "CONTROLLER_SPEC", "controller_from_arrays",
]
