"""The platform design as a PyTree (paper Sec. 2-3, Tables 1-2).

Every geometric and material quantity a designer could change is an array
leaf in SI units and is differentiable; topology (node and element numbering of
Fig. 3, which beams carry piezo pairs, Table 1, the mesh subdivision) is static
metadata.

Numbering (Fig. 3 as reconstructed in docs/model.md), folded beam
``k = 0..3`` at azimuth ``k * 90 deg``:

=========  =========================================  =====================
element    nodes (i -> j)                             kind
=========  =========================================  =====================
1 + k      top ``2+k`` -> ``6+k``                     vertical, aluminium
5 + k      ``6+k`` -> ``10+k``                        horizontal, piezo
9 + k      ``10+k`` -> ``14+k``                       vertical, aluminium
13 + k     ``14+k`` -> ``18+k``                       horizontal, piezo
17 + k     ``18+k`` -> base ``22+k``                  vertical, aluminium
=========  =========================================  =====================

Node 1 is the RWA centroid, rigidly linked to the tops 2-5; nodes 22-25 are
clamped.  Each folded beam is one 20 mm wide aluminium strip folded
vertical-horizontal-vertical-horizontal-vertical: the first horizontal segment
runs along the fold direction ``d_k`` and the second one back along ``-d_k``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import field, replace

import jax
import jax.numpy as jnp
import numpy as np

from .errors import DesignError

__all__ = [
    "Aluminium",
    "PZT",
    "Geometry",
    "Sections",
    "PiezoLayout",
    "RWA",
    "Damping",
    "Design",
    "paper_design",
    "validate_design",
    "static_field",
    "N_FOLDED",
    "N_ELEMENTS",
    "N_NODES",
    "PIEZO_BEAMS",
    "VERTICAL_BEAMS",
    "HORIZONTAL_BEAMS",
    "BEAM_THEORIES",
    "PIEZO_LAYOUTS",
    "DAMPING_MODELS",
]

N_FOLDED = 4
N_ELEMENTS = 20
N_NODES = 25
#: Beams carrying actuator/sensor pair i = 1..8 (Table 1).
PIEZO_BEAMS = (5, 6, 7, 8, 13, 14, 15, 16)
VERTICAL_BEAMS = (1, 2, 3, 4, 9, 10, 11, 12, 17, 18, 19, 20)
HORIZONTAL_BEAMS = (5, 6, 7, 8, 13, 14, 15, 16)
CLAMPED_NODES = (22, 23, 24, 25)
#: Transducer layouts of :class:`PiezoLayout` (static), the first is the default.
PIEZO_LAYOUTS = ("opposite_face", "same_face_split", "bimorph_differential")
#: Damping models of :class:`Damping` (static), the first is the default.
DAMPING_MODELS = ("rayleigh", "modal")
RWA_NODE = 1
LINKED_NODES = (2, 3, 4, 5)
#: Values of the static ``Design.beam_theory``: the legacy Euler-Bernoulli element, or the
#: Timoshenko element (shear deformation, rotary inertia, exact piecewise coverage).
BEAM_THEORIES = ("euler_bernoulli", "timoshenko")
#: Most finite elements per beam (``n_sub``; 64 gives 7686 DOF): the configuration's limit too.
N_SUB_MAX = 64


def static_field(default=dataclasses.MISSING):
    """A dataclass field that is static metadata of a registered PyTree (hashable, never traced;
    required when no ``default`` is given).

    The one helper of the package for it (``jax.tree_util.register_dataclass`` reads
    ``metadata["static"]``).
    """
    return field(default=default, metadata=dict(static=True))


def _dc(cls):
    return jax.tree_util.register_dataclass(dataclasses.dataclass(frozen=True)(cls))


@_dc
class Aluminium:
    """Isotropic beam material (Table 2): Young's modulus E (Pa), shear modulus G (Pa), density rho (kg/m^3)."""

    E: jax.Array
    G: jax.Array
    rho: jax.Array


@_dc
class PZT:
    """Piezoceramic layer material (Table 2).

    Attributes:
        E: Young's modulus, Pa (paper: 109.9 GPa).
        G: shear modulus, Pa; not given by the paper, used only in the laminate's
            torsion stiffness (default E / (2 (1 + 0.31))).
        rho: density, kg/m^3.
        d31: piezoelectric strain coefficient, m/V.
    """

    E: jax.Array
    G: jax.Array
    rho: jax.Array
    d31: jax.Array


@_dc
class Geometry:
    """Layout of the four folded beams (m, rad).

    Attributes:
        radius: (4,) horizontal distance of each folded beam's top node from the platform axis.
        rwa_height: () height of the RWA centroid (node 1) above the tops of the folded beams.
        fold_angle: (4,) direction of the first horizontal segment in the horizontal plane,
            measured from the radial outward direction (0 = radial outward, pi/2 = tangential).
        vertical_lengths: (4, 3) top, middle and bottom vertical segment lengths.
        horizontal_lengths: (4, 2) first and second horizontal (piezo) segment lengths.
    """

    radius: jax.Array
    rwa_height: jax.Array
    fold_angle: jax.Array
    vertical_lengths: jax.Array
    horizontal_lengths: jax.Array


@_dc
class Sections:
    """Rectangular aluminium cross-sections of the 20 beams (m).

    ``width[e-1]`` and ``thickness[e-1]`` belong to element e.  The thickness of a
    piezo beam is that of its aluminium base (h_b, Table 2); the strip's width
    is along the horizontal direction normal to the segment, its thickness is
    vertical for horizontal segments and along the fold direction for vertical ones.

    ``shear_coef`` (20,) is the Timoshenko shear coefficient k of each section (shear
    rigidity ``k G A``, both bending planes; 5/6 for the rectangle); only the
    ``"timoshenko"`` beam theory uses it.
    """

    width: jax.Array
    thickness: jax.Array
    shear_coef: jax.Array


@_dc
class PiezoLayout:
    """The 8 collocated PZT pairs (Table 1), one layer on each face of beams 5-8, 13-16.

    The upper layer actuates, the lower layer senses.  Coverage is continuous so
    that placement is differentiable: the layers cover ``[start, start + extent]``
    as fractions of the beam length (paper: full coverage, 0 and 1).

    Attributes:
        thickness: (8,) layer thickness h_p, m.
        start: (8,) start of the patch, fraction of beam length from node i.
        extent: (8,) patch length, fraction of beam length.
        gc: () signal-conditioning gain G_c of the sensors (Eq. 28), V per (C/s) = V/A.
            Not given by the paper; default 1e4 V/A (a 10 kOhm transimpedance stage),
            which puts the open-loop sensor RMS at tens of mV.  It scales y and
            1/K only: attenuation and voltages do not depend on it.
        split: () electrode split fraction s in (0, 1): the share of the strip width
            given to the sensing electrode in the split layouts (the actuating
            electrode gets 1 - s).  Unused by ``"opposite_face"`` (default 0.5).
        beams: static tuple of the beams carrying pair i (Table 1).
        layout: static transducer layout (:mod:`jaxplat.structure.piezo`, docs/realistic_loop.md):
            ``"opposite_face"`` (the paper's: upper layer actuates, lower senses; default),
            ``"same_face_split"`` (sensor and actuator side by side on the upper face) or
            ``"bimorph_differential"`` (both faces split; actuators driven +-V, sensor
            strips read as their difference).
    """

    thickness: jax.Array
    start: jax.Array
    extent: jax.Array
    gc: jax.Array
    split: jax.Array = 0.5
    beams: tuple = static_field(PIEZO_BEAMS)
    layout: str = static_field("opposite_face")


@_dc
class RWA:
    """Reaction-wheel assembly lumped at node 1: mass (kg), inertia (3,) = Ixx, Iyy, Izz (kg m^2)."""

    mass: jax.Array
    inertia: jax.Array


@_dc
class Damping:
    """Rayleigh damping ``L = stiffness_coef * K + mass_coef * M`` (Eq. 21).

    The paper's text says alpha = 0.0005 (on K) and beta = 0.0002 (on M), but
    its A4 entries equal 0.0002 * omega^2, i.e. a stiffness coefficient of
    0.0002 and (numerically) no mass term; ``paper_design`` reproduces the
    matrices, see docs/model.md.

    Attributes:
        stiffness_coef: () Rayleigh coefficient on K, s.
        mass_coef: () Rayleigh coefficient on M, 1/s.
        modal_zeta: () damping ratio of every mode, or (k,) one per mode (k >= the number
            of retained modes), used when ``model == "modal"`` (default 0.005, the
            evaluation plant's 0.5 %; docs/realistic_loop.md).
        model: static damping model, ``"rayleigh"`` (the paper's, default) or ``"modal"``
            (:func:`jaxplat.plant.statespace.damping_zeta`).
    """

    stiffness_coef: jax.Array
    mass_coef: jax.Array
    modal_zeta: jax.Array = 0.005
    model: str = static_field("rayleigh")


@_dc
class Design:
    """The whole platform.  Array leaves are design variables; the rest is static.

    Attributes:
        aluminium, pzt: materials (Table 2).
        geometry: folded-beam layout.
        sections: beam cross-sections.
        piezo: PZT pairs.
        rwa: lumped RWA.
        damping: Rayleigh coefficients.
        n_sub: static number of finite elements per beam (mesh subdivision).
        beam_theory: static, ``"timoshenko"`` (default: shear deformation and rotary
            inertia; partially covered elements are exact, see :mod:`jaxplat.structure.frame`) or
            ``"euler_bernoulli"`` (the legacy 12-DOF element, cubic fields over partially
            covered elements).
    """

    aluminium: Aluminium
    pzt: PZT
    geometry: Geometry
    sections: Sections
    piezo: PiezoLayout
    rwa: RWA
    damping: Damping
    n_sub: int = static_field(1)
    beam_theory: str = static_field("timoshenko")

    def replace(self, **kw) -> Design:
        return replace(self, **kw)


# Calibrated to Table 3 by experiments/calibrate_table3.py (see docs/model.md).
# Middle vertical segment: the paper's 5 mm; the other values are fitted.
# Euler-Bernoulli element: an effective geometry (the short stubs are too stiff in EB).
_CALIBRATED = dict(
    radius=0.05114687273,
    rwa_height=0.01975454253,
    fold_angle=1.802711527,
    vertical_lengths=(0.01380950202, 0.005, 0.01380950202),
)


# Timoshenko element: the same unknowns fitted with shear deformation and rotary inertia
# (experiments/calibrate_table3.py --theory timoshenko).
_CALIBRATED_TIMOSHENKO = dict(
    radius=0.05033247099,
    rwa_height=0.01812575219,
    fold_angle=1.841266915,
    vertical_lengths=(0.01313979020, 0.005, 0.01313979020),
)

#: Timoshenko shear coefficient of a rectangle: the classical 5/6 (Cowper's Poisson-dependent
#: form, 10 (1 + nu) / (12 + 11 nu), gives 0.85 for aluminium).
RECTANGLE_SHEAR_COEF = 5.0 / 6.0


def paper_design(n_sub: int = 1, dtype=None, beam_theory: str = "timoshenko", **overrides) -> Design:
    """The paper's platform (Tables 1-3) with the calibrated geometry as defaults.

    Args:
        n_sub: finite elements per beam (1 reproduces the paper's 20-element mesh).
        dtype: floating dtype of the leaves (default: JAX's default float, so
            float64 only if the caller enabled ``jax_enable_x64``).
        beam_theory: ``"timoshenko"`` (default) or ``"euler_bernoulli"`` (the legacy
            model); each comes with the geometry calibrated to Table 3 for that element
            (docs/model.md).
        **overrides: values for the calibrated geometry entries ``radius``,
            ``rwa_height``, ``fold_angle`` (scalars, all four folded beams) and
            ``vertical_lengths`` (3-tuple: top, middle, bottom).
    """
    if beam_theory not in BEAM_THEORIES:
        raise DesignError(f"paper_design: beam_theory must be one of {BEAM_THEORIES}, got {beam_theory!r}")
    calibrated = _CALIBRATED_TIMOSHENKO if beam_theory == "timoshenko" else _CALIBRATED
    unknown = set(overrides) - set(calibrated)
    if unknown:
        raise DesignError(f"paper_design: unknown override(s) {sorted(unknown)}; valid: {sorted(calibrated)}")
    g = {**calibrated, **overrides}
    dt = dtype or jnp.zeros(()).dtype

    def a(x):
        return jnp.asarray(np.asarray(x, dtype=np.float64), dtype=dt)

    width = np.full(N_ELEMENTS, 0.020)
    thickness = np.full(N_ELEMENTS, 0.005)
    e_p = 109.9e9
    return Design(
        aluminium=Aluminium(E=a(73.1e9), G=a(30e9), rho=a(2790.0)),
        pzt=PZT(E=a(e_p), G=a(e_p / (2 * 1.31)), rho=a(7800.0), d31=a(320e-12)),
        geometry=Geometry(
            radius=a(np.full(N_FOLDED, g["radius"])),
            rwa_height=a(g["rwa_height"]),
            fold_angle=a(np.full(N_FOLDED, g["fold_angle"])),
            vertical_lengths=a(np.tile(np.asarray(g["vertical_lengths"], float), (N_FOLDED, 1))),
            horizontal_lengths=a(np.full((N_FOLDED, 2), 0.055)),
        ),
        sections=Sections(width=a(width), thickness=a(thickness),
                          shear_coef=a(np.full(N_ELEMENTS, RECTANGLE_SHEAR_COEF))),
        piezo=PiezoLayout(
            thickness=a(np.full(8, 0.001)),
            start=a(np.zeros(8)),
            extent=a(np.ones(8)),
            gc=a(1e4),
            split=a(0.5),
        ),
        rwa=RWA(mass=a(10.0), inertia=a([0.04, 0.04, 0.08])),
        damping=Damping(stiffness_coef=a(2e-4), mass_coef=a(0.0), modal_zeta=a(0.005)),
        n_sub=int(n_sub),
        beam_theory=beam_theory,
    )


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def validate_design(design: Design) -> Design:
    """Check a design; raise :class:`~jaxplat.errors.DesignError` naming the parameter and the bad value.

    Static checks (topology) always run.  Value checks (positive sizes, finite
    numbers, fractions in range) run whenever the leaves are concrete, i.e.
    outside ``jit``/``grad`` tracing; call this once on the concrete design
    before tracing (the pipeline's entry points do).

    Returns:
        The design, unchanged.
    """
    if not isinstance(design.n_sub, int) or isinstance(design.n_sub, bool) or not 1 <= design.n_sub <= N_SUB_MAX:
        raise DesignError(f"design.n_sub must be an integer in 1..{N_SUB_MAX}, got {design.n_sub!r}")
    if design.beam_theory not in BEAM_THEORIES:
        raise DesignError(f"design.beam_theory must be one of {BEAM_THEORIES}, got {design.beam_theory!r}")
    beams = tuple(design.piezo.beams)
    for b in beams:
        if b not in HORIZONTAL_BEAMS:
            raise DesignError(
                f"design.piezo.beams: beam {b!r} does not exist or is not a horizontal (piezo) beam; "
                f"valid beams are {HORIZONTAL_BEAMS}"
            )
    if len(set(beams)) != len(beams):
        raise DesignError(f"design.piezo.beams: repeated beam in {beams}")
    if design.piezo.layout not in PIEZO_LAYOUTS:
        raise DesignError(f"design.piezo.layout must be one of {PIEZO_LAYOUTS}, got {design.piezo.layout!r}")
    if design.damping.model not in DAMPING_MODELS:
        raise DesignError(f"design.damping.model must be one of {DAMPING_MODELS}, got {design.damping.model!r}")
    shapes = {
        "geometry.radius": (N_FOLDED,),
        "geometry.rwa_height": (),
        "geometry.fold_angle": (N_FOLDED,),
        "geometry.vertical_lengths": (N_FOLDED, 3),
        "geometry.horizontal_lengths": (N_FOLDED, 2),
        "sections.width": (N_ELEMENTS,),
        "sections.thickness": (N_ELEMENTS,),
        "sections.shear_coef": (N_ELEMENTS,),
        "piezo.thickness": (len(beams),),
        "piezo.start": (len(beams),),
        "piezo.extent": (len(beams),),
        "rwa.inertia": (3,),
    }
    for name, shape in shapes.items():
        obj = design
        for part in name.split("."):
            obj = getattr(obj, part)
        if tuple(jnp.shape(obj)) != shape:
            raise DesignError(f"design.{name} must have shape {shape}, got {tuple(jnp.shape(obj))}")

    positive = [
        "aluminium.E", "aluminium.G", "aluminium.rho", "pzt.E", "pzt.G", "pzt.rho",
        "geometry.radius", "geometry.vertical_lengths", "geometry.horizontal_lengths",
        "sections.width", "sections.thickness", "sections.shear_coef", "piezo.thickness", "rwa.mass",
        "rwa.inertia", "piezo.gc",
    ]
    nonneg = ["geometry.rwa_height", "piezo.start", "piezo.extent", "damping.stiffness_coef",
              "damping.mass_coef"]
    finite = ["geometry.fold_angle", "pzt.d31"]
    for name in positive + nonneg + finite:
        obj = design
        for part in name.split("."):
            obj = getattr(obj, part)
        if not _is_concrete(obj):
            continue
        v = np.asarray(obj)
        if not np.all(np.isfinite(v)):
            raise DesignError(f"design.{name} must be finite, got {v.tolist()}")
        if name in positive and np.any(v <= 0):
            raise DesignError(f"design.{name} must be > 0, got {v.tolist()}")
        if name in nonneg and np.any(v < 0):
            raise DesignError(f"design.{name} must be >= 0, got {v.tolist()}")
    hp, hb = design.piezo.thickness, design.sections.thickness
    if _is_concrete(hp) and _is_concrete(hb):
        base = np.asarray(hb)[np.asarray(beams) - 1]
        thick = np.asarray(hp) > base
        if np.any(thick):
            i = int(np.argmax(thick))
            raise DesignError(f"design.piezo.thickness = {float(np.asarray(hp)[i]):.6g} m (pair {i + 1}): a PZT layer "
                              f"must not be thicker than its beam's aluminium base ({float(base[i]):.6g} m)")
    for name, leaf, max_ndim in (("piezo.split", design.piezo.split, 0),
                                 ("damping.modal_zeta", design.damping.modal_zeta, 1)):
        if jnp.ndim(leaf) > max_ndim:
            raise DesignError(f"design.{name} must have at most {max_ndim} dimension(s), got shape {jnp.shape(leaf)}")
        if _is_concrete(leaf):
            v = np.asarray(leaf)
            if not np.all(np.isfinite(v)) or np.any(v <= 0.0) or np.any(v >= 1.0):
                raise DesignError(f"design.{name} must lie in (0, 1), got {v.tolist()}")
    s, e = design.piezo.start, design.piezo.extent
    if _is_concrete(s) and _is_concrete(e):
        end = np.asarray(s) + np.asarray(e)
        if np.any(end > 1 + 1e-12):
            raise DesignError(f"design.piezo: start + extent must be <= 1 (fraction of beam length), got {end.tolist()}")
    return design
