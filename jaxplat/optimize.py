"""Joint gradient-based design optimisation of the platform (shape, piezo layout, POF gains).

Issue 4 / DESIGN.md section 4 / docs/optimize.md.  Everything numerical here is a
pure JAX function of two PyTrees, the unconstrained :class:`Params` and the
constraint levels :class:`Limits`, so the whole optimisation is jit-compiled and
can be batched over constraint levels (Pareto study).

Pipeline of one evaluation::

    Params --to_design--> Design --assemble/constrain--> K, M (102 DOF)
       |                     +--> modes (degenerate-safe eigh) --Rayleigh-Ritz--> plant (2r states)
       +--> POF gains K        +--> static solve K q = m n g (launch load) --> deflection, stress
                               +--> mass, first natural frequency
    plant, K --steady_state_covariance--> sensor / RWA / base-force RMS, 3-sigma voltages
    closed-loop eigenvalues --> decay rate (spectral radius per second)

Design model.  The plant is reduced on the lowest ``n_modes`` modes (default 14:
every mode below 2 kHz of the paper design, i.e. the "full-order" spillover plant
of the paper run), so the controller is designed *with* the piezo-beam modes near
1.0 and 1.6 kHz in the loop and cannot destabilise them unseen.  The reduction is a
Rayleigh-Ritz projection ``K_r = V^T K V, M_r = V^T M V`` on the mass-normalised
modal basis ``V`` rather than the diagonal modal plant of
:func:`jaxplat.statespace.reduced_plant`.  At the current design both are the same
model (``K_r = diag(omega^2)``, ``M_r = I`` to round-off), but only the projected one
has the exact derivative when a design change splits a repeated pair (rock,
horizontal, the piezo-beam quadruplets): the degenerate-safe eigh keeps the
subspace derivative exact, and the projection carries the within-pair coupling
``V_c^T dK V_c`` that a diagonal ``d(omega^2)`` drops.  Measured when this module was
written, on the paper design in free mode: the diagonal modal plant's sensor-RMS
gradient w.r.t. one beam's radius was off by ~3e-4 relative, the projected one agreed
with central differences to ~1e-8.  tests/test_optimize.py checks the whole merit's
gradient in free mode at the symmetric start against central differences (1e-5).

The library never enables float64; call ``jax.config.update("jax_enable_x64", True)``
(the CLI and the tests do).  The optimisation is only validated in float64.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import config as cfgmod
from .config import Field
from .constraints import constrain, constraint_map
from .design import (
    HORIZONTAL_BEAMS,
    N_ELEMENTS,
    N_FOLDED,
    PIEZO_BEAMS,
    VERTICAL_BEAMS,
    Design,
    paper_design,
    validate_design,
)
from .discrete import sample
from .disturbance import ShapingFilter, band_limit_filter, shaped_plant
from .frame import assemble_elements, element_data, element_matrices, mesh, scatter, transform
from .linalg import generalized_eigh_lowest
from .piezo import actuator_matrix, sensor_matrix
from .pof import closed_loop, dvf_gains
from .response import steady_state_covariance
from .statespace import Plant

__all__ = [
    "Params",
    "Limits",
    "Bounds",
    "Problem",
    "OptResult",
    "CONSTRAINT_NAMES",
    "default_bounds",
    "init_params",
    "to_design",
    "design_model",
    "static_response",
    "platform_mass",
    "evaluate",
    "evaluate_jit",
    "design_part",
    "control_part",
    "constraint_report",
    "make_problem",
    "optimize",
    "run_al",
    "gradient_check",
    "pareto",
    "scipy_baseline",
    "run_optimize",
    "STANDARD_GRAVITY",
]

log = logging.getLogger("jaxplat")

STANDARD_GRAVITY = 9.80665  # m/s^2


def shaped_covariance(plant: Plant, K, tau, W, Cz, filt: ShapingFilter | None):
    """:func:`~jaxplat.response.steady_state_covariance` under the band-limited disturbance.

    ``filt`` (:func:`~jaxplat.disturbance.band_limit_filter`) is appended to the plant's
    disturbance input (:func:`~jaxplat.disturbance.shaped_plant`) and ``Cz`` (r, n) is
    padded with zeros for the filter states, exactly as ``jaxplat run paper`` evaluates
    a controller (``pipeline.evaluate_controller``); ``W`` is then the intensity of the
    filter's white input.  ``filt = None``: white force of intensity ``W`` held at the
    fast step (flat far beyond the band).
    """
    if filt is not None:
        plant = shaped_plant(plant, filt)
        Cz = jnp.concatenate([Cz, jnp.zeros((Cz.shape[0], filt.Af.shape[0]), dtype=Cz.dtype)], axis=1)
    return steady_state_covariance(plant, K, tau, W, Cz)

#: Constraint order in every vector ``g`` (``g <= 0`` is feasible; each normalised by its limit).
CONSTRAINT_NAMES = (
    "actuator_voltage_3sigma",
    "pzt_field",
    "static_deflection",
    "beam_stress",
    "platform_mass",
    "first_frequency",
    "decay_rate",
)

# ----------------------------------------------------------------------------- config keys
_OPT_FIELDS = {
    "optimize.mode": Field("choice", "symmetric", choices=("symmetric", "free"),
                           doc="symmetric: one value per beam class shared by the 4 folded beams; "
                               "free: every design entry independent"),
    "optimize.objective": Field("choice", "base", choices=("sensors", "rwa", "base"),
                                doc="closed-loop RMS to minimise: the 8 sensors, the RWA centroid "
                                    "translation, or the force transmitted to the base"),
    "optimize.n_modes": Field("int", 14, lo=1, hi=60,
                              doc="modes of the design model (14 = every mode below 2 kHz of the paper design)"),
    "optimize.stability_modes": Field("int", 18, lo=6, hi=60,
                                      doc="decay-rate constraint on the truncations 6, 10, 14, ... up to this "
                                          "many modes (robustness to spillover)"),
    "optimize.steps": Field("int", 900, lo=0, doc="Adam steps in total (split over the outer iterations)"),
    "optimize.outer": Field("int", 6, lo=1, doc="augmented-Lagrangian outer iterations"),
    "optimize.learning_rate": Field("float", 0.05, lo=0.0, lo_open=True,
                                    doc="peak Adam learning rate (unconstrained parameters, cosine decay)"),
    "optimize.lbfgs_steps": Field("int", 0, lo=0, doc="L-BFGS polishing steps on the final merit (0: off)"),
    "optimize.mu0": Field("float", 10.0, lo=0.0, lo_open=True, doc="initial penalty of the augmented Lagrangian"),
    "optimize.mu_max": Field("float", 1e4, lo=0.0, lo_open=True, doc="largest penalty"),
    "optimize.voltage_limit": Field("float", 50.0, lo=0.0, lo_open=True, unit="V",
                                    doc="3-sigma actuator voltage limit (paper: 50 V)"),
    "optimize.field_limit": Field("float", 0.3e6, lo=0.0, lo_open=True, unit="V/m",
                                  doc="PZT field limit V/h_p (0.3 kV/mm reverse-field depoling, unverified)"),
    "optimize.load_factor": Field("float", 20.0, lo=0.0, lo_open=True, unit="g",
                                  doc="quasi-static launch load factor on the RWA mass"),
    "optimize.allowable_stress": Field("float", 276e6, lo=0.0, lo_open=True, unit="Pa",
                                       doc="allowable von Mises stress (2024-T3 yield 345 MPa / 1.25)"),
    "optimize.deflection_limit": Field("float", 1.0e-3, lo=0.0, lo_open=True, unit="m",
                                       doc="RWA centroid deflection limit under the launch load"),
    "optimize.mass_ratio": Field("float", 1.10, lo=0.0, lo_open=True,
                                 doc="platform mass limit as a multiple of the paper design's"),
    "optimize.f1_min": Field("float", 40.0, lo=0.0, unit="Hz", doc="minimum first natural frequency"),
    "optimize.decay_rate_min": Field("float", 5.0, lo=0.0, unit="1/s",
                                     doc="minimum closed-loop decay rate, rho <= exp(-sigma_min tau)"),
    "optimize.pzt_stress_limit": Field("float", 50e6, lo=0.0, lo_open=True, unit="Pa",
                                       doc="PZT layer stress reported (not enforced) against this limit"),
    "optimize.gradient_check": Field("bool", True, doc="central-difference check of the final gradient"),
    "optimize.progress": Field("bool", True, doc="progress bar on stderr"),
    "optimize.pareto": Field("bool", False, doc="run the Pareto study (attenuation vs voltage and vs mass)"),
    "optimize.pareto_steps": Field("int", 60, lo=1, doc="Adam steps per Pareto point (warm start)"),
    "optimize.pareto_voltages": Field("array", [12.5, 25.0, 50.0, 100.0, 200.0], shape=(5,), lo=0.0,
                                      lo_open=True, unit="V", doc="voltage limits of the Pareto study"),
    "optimize.pareto_mass_ratios": Field("array", [0.7, 0.85, 1.0, 1.1, 1.3], shape=(5,), lo=0.0,
                                         lo_open=True, doc="mass limits (x paper) of the Pareto study"),
    "optimize.pareto_scale_field": Field("bool", True,
                                         doc="voltage Pareto: scale the PZT field limit with the voltage limit"),
    "optimize.pareto_batch": Field("choice", "loop", choices=("loop", "lax_map", "vmap"),
                                   doc="how Pareto points are batched (see docs/optimize.md for timings)"),
    "optimize.initial_gain": Field("float", 30.0, lo=0.0, lo_open=True, unit="V/V",
                                   doc="start gains: direct velocity feedback K_l = -g I"),
    "optimize.gain_lr": Field("float", 3.0, lo=0.0, lo_open=True,
                              doc="step of the (normalised) gains relative to the design variables"),
    "optimize.frozen": Field("bool", False, doc="gains-only optimisation (the design is not changed)"),
    "optimize.paper_reference": Field("bool", True,
                                      doc="also evaluate the paper design with its 50 V POF (pipeline)"),
    "optimize.baseline": Field("bool", False, doc="also run the SciPy finite-difference baseline"),
    "optimize.baseline_seconds": Field("float", 240.0, lo=0.0, lo_open=True, unit="s",
                                       doc="time budget of the SciPy baseline"),
}


def _register_schema():
    new = {k: v for k, v in _OPT_FIELDS.items() if k not in cfgmod.SCHEMA}
    if new:
        cfgmod.extend_schema(new)


_register_schema()


# ----------------------------------------------------------------------------- parameters
def _static(default=None):
    return dataclasses.field(default=default, metadata=dict(static=True))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Bounds:
    """Lower and upper bounds (SI) of every design-variable group: each a ``(lo, hi)`` pair.

    ``piezo_extent`` is the fraction of the beam *after* the patch start that the
    patch covers (so ``start + extent <= 1`` holds by construction).
    """

    width: tuple = _static((0.012, 0.040))
    thickness: tuple = _static((0.002, 0.010))
    vertical_length: tuple = _static((0.003, 0.030))
    horizontal_length: tuple = _static((0.025, 0.070))
    radius: tuple = _static((0.030, 0.080))
    fold_angle: tuple = _static((1.0, 2.6))
    piezo_thickness: tuple = _static((0.1e-3, 2.0e-3))
    piezo_start: tuple = _static((0.0, 0.5))
    piezo_extent: tuple = _static((0.2, 1.0))


def default_bounds() -> Bounds:
    """The default box (docs/optimize.md gives the reasoning)."""
    return Bounds()


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Params:
    """Unconstrained design variables (every leaf is real-valued, any value is valid).

    A bounded physical value ``x`` in ``[lo, hi]`` is ``lo + (hi - lo) sigmoid(theta)``;
    the POF gains are ``K = gain_scale * gains``.  Shapes in ``symmetric`` mode (one
    value per class, shared by the four folded beams) / ``free`` mode:

    ============================  ==============  ==========================
    leaf                          symmetric       free
    ============================  ==============  ==========================
    width_v, thickness_v          (1,)            (12,) beams 1-4, 9-12, 17-20
    width_h, thickness_h          (1,)            (8,) beams 5-8, 13-16
    vertical_lengths              (3,) top/mid/bot (4, 3)
    horizontal_lengths            (2,) first/2nd   (4, 2)
    radius, fold_angle            (1,)            (4,)
    piezo_thickness/start/extent  (2,) 1st/2nd     (8,) pairs 1-8
    gains                         (N, m, p)       (N, m, p)
    ============================  ==============  ==========================

    Attributes ``mode``, ``bounds``, ``gain_scale`` and ``frozen`` (True: the design
    leaves get no gradient, i.e. a gains-only optimisation) are static metadata.
    """

    width_v: jax.Array
    width_h: jax.Array
    thickness_v: jax.Array
    thickness_h: jax.Array
    vertical_lengths: jax.Array
    horizontal_lengths: jax.Array
    radius: jax.Array
    fold_angle: jax.Array
    piezo_thickness: jax.Array
    piezo_start: jax.Array
    piezo_extent: jax.Array
    gains: jax.Array
    mode: str = _static("symmetric")
    bounds: Bounds = _static(Bounds())
    gain_scale: float = _static(1.0)
    frozen: bool = _static(False)

    def replace(self, **kw) -> Params:
        return dataclasses.replace(self, **kw)


_V_IDX = np.array([e - 1 for e in VERTICAL_BEAMS])
_H_IDX = np.array([e - 1 for e in HORIZONTAL_BEAMS])
# position class of each vertical beam (0 top, 1 middle, 2 bottom) and horizontal beam (0, 1)
_V_CLASS = np.array([(e - 1) // 8 for e in VERTICAL_BEAMS])
_H_CLASS = np.array([0 if e <= 8 else 1 for e in HORIZONTAL_BEAMS])
_P_CLASS = np.array([0 if b <= 8 else 1 for b in PIEZO_BEAMS])


def _box(theta, lohi):
    lo, hi = lohi
    return lo + (hi - lo) * jax.nn.sigmoid(theta)


def _unbox(x, lohi, margin=1e-3):
    lo, hi = lohi
    u = (np.asarray(x, dtype=np.float64) - lo) / (hi - lo)
    u = np.clip(u, margin, 1.0 - margin)
    return np.log(u) - np.log1p(-u)


def to_design(params: Params, base_design: Design) -> Design:
    """The :class:`~jaxplat.design.Design` described by ``params``.

    Leaves that are not design variables (materials, RWA, damping, ``rwa_height``,
    ``gc``) come from ``base_design``.  Differentiable; no Python branching on values.
    """
    b = params.bounds
    sym = params.mode == "symmetric"
    dt = base_design.geometry.radius.dtype

    def expand(x, shape_free, cls=None):
        x = jnp.asarray(x, dtype=dt)
        if not sym:
            return x.reshape(shape_free)
        if cls is None:
            return jnp.broadcast_to(x, shape_free)
        return x[cls]

    wv = expand(_box(params.width_v, b.width), (12,))
    wh = expand(_box(params.width_h, b.width), (8,))
    tv = expand(_box(params.thickness_v, b.thickness), (12,))
    th = expand(_box(params.thickness_h, b.thickness), (8,))
    width = jnp.zeros(N_ELEMENTS, dtype=dt).at[_V_IDX].set(wv).at[_H_IDX].set(wh)
    thick = jnp.zeros(N_ELEMENTS, dtype=dt).at[_V_IDX].set(tv).at[_H_IDX].set(th)
    lv = _box(params.vertical_lengths, b.vertical_length)
    lh = _box(params.horizontal_lengths, b.horizontal_length)
    if sym:
        lv = jnp.broadcast_to(lv, (N_FOLDED, 3))
        lh = jnp.broadcast_to(lh, (N_FOLDED, 2))
    radius = expand(_box(params.radius, b.radius), (N_FOLDED,))
    fold = expand(_box(params.fold_angle, b.fold_angle), (N_FOLDED,))
    hp = expand(_box(params.piezo_thickness, b.piezo_thickness), (8,), _P_CLASS)
    start = expand(_box(params.piezo_start, b.piezo_start), (8,), _P_CLASS)
    efrac = expand(_box(params.piezo_extent, b.piezo_extent), (8,), _P_CLASS)
    extent = efrac * (1.0 - start)
    g = base_design.geometry
    geo = dataclasses.replace(g, radius=radius, fold_angle=fold, vertical_lengths=lv.astype(dt),
                              horizontal_lengths=lh.astype(dt))
    sec = dataclasses.replace(base_design.sections, width=width, thickness=thick)
    pz = dataclasses.replace(base_design.piezo, thickness=hp, start=start, extent=extent)
    return dataclasses.replace(base_design, geometry=geo, sections=sec, piezo=pz)


def gains_of(params: Params):
    """The POF gains ``K`` (N, m, p), V/V."""
    return params.gains * params.gain_scale


def init_params(design: Design, K, mode: str = "symmetric", bounds: Bounds | None = None,
                gain_scale: float | None = None) -> Params:
    """Unconstrained parameters that reproduce ``design`` (and gains ``K``) as closely as the box allows.

    Values on or outside a bound are moved 0.1 % of the box width inside (e.g. the
    paper's full piezo coverage, start = 0 and extent = 1, becomes 0.0005 .. 0.9995),
    because a sigmoid never reaches its asymptotes.  In ``symmetric`` mode each class
    takes the mean of its members.
    """
    if mode not in ("symmetric", "free"):
        raise ValueError(f"mode must be 'symmetric' or 'free', got {mode!r}")
    b = bounds or Bounds()
    validate_design(design)
    dt = design.geometry.radius.dtype
    w = np.asarray(design.sections.width, dtype=np.float64)
    t = np.asarray(design.sections.thickness, dtype=np.float64)
    g = design.geometry
    lv = np.asarray(g.vertical_lengths, dtype=np.float64)
    lh = np.asarray(g.horizontal_lengths, dtype=np.float64)
    start = np.asarray(design.piezo.start, dtype=np.float64)
    extent = np.asarray(design.piezo.extent, dtype=np.float64)
    efrac = extent / np.maximum(1.0 - start, 1e-12)
    hp = np.asarray(design.piezo.thickness, dtype=np.float64)
    rad = np.asarray(g.radius, dtype=np.float64)
    fold = np.asarray(g.fold_angle, dtype=np.float64)
    # keep start + extent <= 1 after moving start inside its box
    if mode == "symmetric":
        def cls(x, c, n):
            return np.array([np.mean(x[c == k]) for k in range(n)])

        vals = dict(width_v=[w[_V_IDX].mean()], width_h=[w[_H_IDX].mean()],
                    thickness_v=[t[_V_IDX].mean()], thickness_h=[t[_H_IDX].mean()],
                    vertical_lengths=lv.mean(axis=0), horizontal_lengths=lh.mean(axis=0),
                    radius=[rad.mean()], fold_angle=[fold.mean()],
                    piezo_thickness=cls(hp, _P_CLASS, 2), piezo_start=cls(start, _P_CLASS, 2),
                    piezo_extent=cls(efrac, _P_CLASS, 2))
    else:
        vals = dict(width_v=w[_V_IDX], width_h=w[_H_IDX], thickness_v=t[_V_IDX], thickness_h=t[_H_IDX],
                    vertical_lengths=lv, horizontal_lengths=lh, radius=rad, fold_angle=fold,
                    piezo_thickness=hp, piezo_start=start, piezo_extent=efrac)
    box = dict(width_v=b.width, width_h=b.width, thickness_v=b.thickness, thickness_h=b.thickness,
               vertical_lengths=b.vertical_length, horizontal_lengths=b.horizontal_length,
               radius=b.radius, fold_angle=b.fold_angle, piezo_thickness=b.piezo_thickness,
               piezo_start=b.piezo_start, piezo_extent=b.piezo_extent)
    K = jnp.asarray(K)
    if gain_scale is None:
        gain_scale = float(max(np.max(np.abs(np.asarray(K))), 1e-12))
    leaves = {k: jnp.asarray(_unbox(v, box[k]), dtype=dt) for k, v in vals.items()}
    return Params(**leaves, gains=(K / gain_scale).astype(dt), mode=mode, bounds=b,
                  gain_scale=float(gain_scale))


# ----------------------------------------------------------------------------- the model
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DesignModel:
    """Everything one design evaluation needs from the FE model.

    Attributes:
        plant: Rayleigh-Ritz reduced :class:`~jaxplat.statespace.Plant` (2r states).
        Cz_rwa: (3, 2r) RWA centroid translation (m) from the state.
        Cz_base: (3, 2r) total force transmitted to the base nodes 22-25 (N).
        omega2: (n_red,) every eigenvalue of the constrained model, (rad/s)^2, ascending.
        K: (n_red, n_red) constrained stiffness.  T: (n_full, n_red) constraint map.
        data: element data (:func:`jaxplat.frame.element_data`, without the static mesh).
    """

    plant: Plant
    Cz_rwa: jax.Array
    Cz_base: jax.Array
    omega2: jax.Array
    K: jax.Array
    T: jax.Array
    data: dict


def design_model(design: Design, n_modes: int = 14) -> DesignModel:
    """FE assembly, modes and the Rayleigh-Ritz reduced plant (module docstring).

    Same plant as :func:`jaxplat.statespace.reduced_plant` at the design (checked in the
    tests) with derivatives that stay exact when repeated pairs split.
    """
    msh = mesh(design.n_sub)
    cmap = constraint_map(msh)
    data = element_data(design, msh)
    ke, me = assemble_elements(data)
    K_full, M_full = scatter(msh, ke), scatter(msh, me)
    Kc, Mc, T = constrain(design, K_full, M_full, cmap)
    lam, phi = generalized_eigh_lowest(Kc, Mc)
    V = phi[:, :n_modes]
    Kr = V.T @ Kc @ V
    Mr = V.T @ Mc @ V
    Kr, Mr = 0.5 * (Kr + Kr.T), 0.5 * (Mr + Mr.T)
    Dr = design.damping.stiffness_coef * Kr + design.damping.mass_coef * Mr
    h = actuator_matrix(design, T)
    P = sensor_matrix(design, T)
    node1 = cmap.master_dofs
    n_red = cmap.n_dof
    Bf = jnp.zeros((n_red, 3), dtype=V.dtype).at[node1[:3], np.arange(3)].set(1.0)
    r = n_modes
    mk = jnp.linalg.solve(Mr, jnp.concatenate([Kr, Dr, V.T @ h, V.T @ Bf], axis=1))
    z = jnp.zeros((r, r), dtype=V.dtype)
    A = jnp.block([[z, jnp.eye(r, dtype=V.dtype)], [-mk[:, :r], -mk[:, r:2 * r]]])
    m = h.shape[1]
    B = jnp.concatenate([jnp.zeros((r, m), dtype=V.dtype), mk[:, 2 * r:2 * r + m]], axis=0)
    E = jnp.concatenate([jnp.zeros((r, 3), dtype=V.dtype), mk[:, 2 * r + m:]], axis=0)
    C = jnp.concatenate([jnp.zeros((P.shape[1], r), dtype=V.dtype), P.T @ V], axis=1)
    zr = jnp.zeros((3, r), dtype=V.dtype)
    Cz_rwa = jnp.concatenate([V[node1[:3], :], zr], axis=1)
    cdofs = np.array([6 * c + d for c in cmap.clamped_nodes for d in range(3)])
    reac = (K_full[cdofs, :] @ T @ V).reshape(len(cmap.clamped_nodes), 3, r)
    Cz_base = jnp.concatenate([-jnp.sum(reac, axis=0), zr], axis=1)
    data = {k: v for k, v in data.items() if k != "mesh"}
    return DesignModel(plant=Plant(A=A, B=B, C=C, E=E), Cz_rwa=Cz_rwa, Cz_base=Cz_base, omega2=lam,
                       K=Kc, T=T, data=data)



#: :func:`design_model` jit-compiled once per mode count (reporting and plots outside the loop).
design_model_jit = jax.jit(design_model, static_argnums=1)


def truncate(model: DesignModel, r: int):
    """The first ``r`` modal coordinates of a design model: ``(plant, Cz_rwa, Cz_base)``.

    Exact at the current design (the projected matrices are diagonal there); keep
    ``r`` at a cluster boundary (6 + 4 k for this platform: the local piezo-beam modes
    come in groups of four, one per folded beam).  The state is balanced to
    ``[omega eta, eta_dot]`` (a similarity transform: transfer functions, covariances
    of the outputs and closed-loop eigenvalues are unchanged), so that ``A`` has entries
    of order ``omega`` instead of ``omega^2``: the ZOH exponential of a stiff design's
    high modes (tens of kHz) stays accurate.
    """
    n = model.plant.A.shape[0] // 2
    if r > n:
        raise ValueError(f"truncate: the model has {n} modes, asked for {r}")
    idx = np.r_[0:r, n:n + r]
    p = model.plant
    w = jnp.sqrt(jnp.maximum(model.omega2[:r], 1e-30))
    s = jnp.concatenate([w, jnp.ones_like(w)])
    A = p.A[np.ix_(idx, idx)] * s[:, None] / s[None, :]
    plant = Plant(A=A, B=p.B[idx] * s[:, None], C=p.C[:, idx] / s[None, :], E=p.E[idx] * s[:, None])
    return plant, model.Cz_rwa[:, idx] / s[None, :], model.Cz_base[:, idx] / s[None, :]


def platform_mass(design: Design, data: dict | None = None):
    """Mass of the folded beams and their PZT layers, kg (the RWA and the load board excluded)."""
    data = data if data is not None else element_data(design)
    frac = (data["b"] - data["a"]) / data["L"]
    return jnp.sum(data["L"] * (data["base"].rhoA + frac * data["patch"].rhoA))


def _smabs(x, eps):
    """Smooth ``|x|``: ``sqrt(x^2 + eps^2)`` (>= |x|, differentiable at 0)."""
    return jnp.sqrt(x * x + eps * eps)


def static_response(design: Design, load, model: DesignModel | None = None, stress_eps: float = 1e5):
    """Quasi-static response to a force ``load`` (N) at the RWA centroid along x, y and z.

    Solves ``K q = f`` on the constrained model (the rigid links carry the load from
    node 1 to the beam tops), recovers each element's local end forces
    ``k_local @ q_local`` and the stresses of its aluminium section at both ends:

    * normal stress at the worst corner ``|N|/A + |M_y|/Z_y + |M_z|/Z_z`` with the
      section moduli ``Z_y = b h^2 / 6`` and ``Z_z = h b^2 / 6`` of the bare b x h
      rectangle (b = width >= h = thickness; conservative for laminated ends, where
      the PZT carries part of the moment);
    * torsion shear ``tau = T (3 b + 1.8 h) / (b^2 h^2)`` (Roark, rectangle);
    * von Mises ``sqrt(sigma^2 + 3 tau^2)`` (both maxima combined: conservative).

    ``|x|`` is smoothed as ``sqrt(x^2 + eps^2)`` (stresses in Pa, ``eps = stress_eps``
    is 0.1 MPa), so components that vanish by symmetry keep a derivative.  Also the
    stress at the outer face of each PZT layer at the patch ends (laminate strain,
    ``E_p (N/EA + M z/EI)`` with the moment interpolated linearly along the element).

    Returns:
        dict with ``displacement`` (3, 3): node-1 translation (m) per load case (rows x, y, z);
        ``deflection`` (3,): its magnitude per load case; ``stress`` (3, n_el, 2) von Mises (Pa);
        ``pzt_stress`` (3, n_pzt_el, 2) (Pa); ``end_forces`` (3, n_el, 12) local end forces.
    """
    model = model if model is not None else design_model(design, 1)
    data = model.data
    msh = mesh(design.n_sub)
    cmap = constraint_map(msh)
    node1 = cmap.master_dofs[:3]
    n_red = model.K.shape[0]
    f = jnp.zeros((n_red, 3), dtype=model.K.dtype).at[node1, np.arange(3)].set(load)
    q = jnp.linalg.solve(model.K, f)  # (n_red, 3)
    disp = q[node1, :].T  # (load case, xyz)
    qf = model.T @ q  # (n_full, 3)
    dofs = (6 * msh.conn[:, :, None] + np.arange(6)[None, None, :]).reshape(msh.n_elements, 12)

    def local_forces(L, base, patch, a, b, R, qe):
        k, _ = element_matrices(L, base, patch, a, b)
        return k @ (transform(R) @ qe)

    qe = jnp.transpose(qf[dofs], (2, 0, 1))  # (3, n_el, 12)
    fl = jax.vmap(lambda q_: jax.vmap(local_forces)(data["L"], data["base"], data["patch"], data["a"],
                                                    data["b"], data["R"], q_))(qe)
    beam0 = msh.beam - 1
    bw = design.sections.width[beam0]
    hh = design.sections.thickness[beam0]
    area = bw * hh
    zy = bw * hh**2 / 6.0
    zz = hh * bw**2 / 6.0
    zt = bw**2 * hh**2 / (3.0 * bw + 1.8 * hh)
    ends = jnp.stack([fl[..., 0:6], fl[..., 6:12]], axis=2)  # (3, n_el, 2, 6)
    e = stress_eps
    sig = (_smabs(ends[..., 0] / area[None, :, None], e) + _smabs(ends[..., 4] / zy[None, :, None], e)
           + _smabs(ends[..., 5] / zz[None, :, None], e))
    tau = _smabs(ends[..., 3] / zt[None, :, None], e)
    vm = jnp.sqrt(sig**2 + 3.0 * tau**2)
    # PZT layers: laminate strain at the outer face at the patch ends
    pidx = np.array([i for i in range(msh.n_elements) if int(msh.beam[i]) in PIEZO_BEAMS])
    pair = np.array([PIEZO_BEAMS.index(int(msh.beam[i])) for i in pidx])
    L = data["L"][pidx]
    ea = data["base"].EA[pidx] + data["patch"].EA[pidx]
    eiy = data["base"].EIy[pidx] + data["patch"].EIy[pidx]
    eiz = data["base"].EIz[pidx] + data["patch"].EIz[pidx]
    zf = hh[pidx] / 2 + design.piezo.thickness[pair]
    yf = bw[pidx] / 2
    ep = design.pzt.E
    fp = fl[:, pidx, :]
    # internal forces at x: linear between -f_i (end i) and +f_j (end j)
    out = []
    for x in (data["a"][pidx], data["b"][pidx]):
        t = x / L
        n_int = (1 - t) * (-fp[..., 0]) + t * fp[..., 6]
        my = (1 - t) * (-fp[..., 4]) + t * fp[..., 10]
        mz = (1 - t) * (-fp[..., 5]) + t * fp[..., 11]
        strain = _smabs(n_int / ea, e / ep) + _smabs(my * zf / eiy, e / ep) + _smabs(mz * yf / eiz, e / ep)
        out.append(ep * strain)
    pzt = jnp.stack(out, axis=-1)
    defl = jnp.sqrt(jnp.sum(disp**2, axis=1))
    return dict(displacement=disp, deflection=defl, stress=vm, pzt_stress=pzt, end_forces=fl)


# ----------------------------------------------------------------------------- problem
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Limits:
    """Constraint levels (traced leaves, so the optimisation can be batched over them).

    Attributes:
        voltage: 3-sigma actuator voltage limit, V.
        field: PZT field limit ``V / h_p``, V/m.
        deflection: RWA centroid deflection under the launch load, m.
        stress: allowable von Mises stress of the aluminium beams, Pa.
        mass: platform mass limit, kg.
        f1_min: minimum first natural frequency, Hz.
        decay_min: minimum closed-loop decay rate sigma (1/s): ``rho(A_cl) <= exp(-sigma tau)``.
    """

    voltage: jax.Array
    field: jax.Array
    deflection: jax.Array
    stress: jax.Array
    mass: jax.Array
    f1_min: jax.Array
    decay_min: jax.Array

    def replace(self, **kw) -> Limits:
        return dataclasses.replace(self, **kw)


@dataclasses.dataclass(frozen=True, eq=False)
class Problem:
    """The fixed part of an optimisation problem (Python constants, closed over by ``jit``).

    Attributes:
        base: design supplying the fixed leaves (materials, RWA, damping, rwa_height).
        paper: the paper design (reference of every normalisation).
        tau, N: POF sampling (fixed during the optimisation: the paper run's 0.127 ms, 4).
        W: (3, 3) disturbance intensity, N^2 s (1 N RMS over 0-1 kHz per axis).
        filt: the band-limiting shaping filter of the paper run (None: held white noise).
        n_modes: modes of the design model (objective and voltages).
        stab_orders: truncations (numbers of modes) of the design model on which the
            closed loop must meet the decay-rate constraint (robustness to the modes
            left out of the objective's model: spillover).
        objective: "sensors" | "rwa" | "base".
        ref: open-loop RMS of the paper design on the design model: ``sensors`` (8,) V,
            ``rwa`` (3,) m, ``base`` (3,) N.
        mass_paper: platform mass of the paper design, kg.
        load: quasi-static launch force on the RWA, N (mass * load factor * g).
        ks: sharpness of the KS aggregate of normalised constraint values (max over
            actuators, load cases, elements): over-estimates the max by <= ln(n)/ks.
        f_soft: softness (Hz) of the soft minimum over the lowest 6 frequencies.
        decay_soft: softness (1/s) of the soft minimum over closed-loop decay rates.
    """

    base: Design
    paper: Design
    tau: float
    N: int
    W: jax.Array
    filt: ShapingFilter | None = None
    n_modes: int = 14
    stab_orders: tuple = (6, 10, 14, 18)
    objective: str = "rwa"
    ref: dict = dataclasses.field(default_factory=dict)
    mass_paper: float = 0.0
    load: float = 0.0
    ks: float = 100.0
    f_soft: float = 0.5
    decay_soft: float = 0.5


def _ks_max(x, rho):
    x = jnp.ravel(x)
    m = jax.lax.stop_gradient(jnp.max(x))
    return m + jnp.log(jnp.sum(jnp.exp(rho * (x - m)))) / rho


def _soft_min(x, t):
    x = jnp.ravel(x)
    m = jax.lax.stop_gradient(jnp.min(x))
    return m - t * jnp.log(jnp.sum(jnp.exp(-(x - m) / t)))


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def decay_rates(a, tau):
    """Decay rates ``sigma_i = -ln|lambda_i(a)| / tau`` (1/s) of a discrete-time matrix.

    The derivative is the first-order eigenvalue perturbation
    ``d lambda_i = (V^-1 da V)_ii``, with the terms of eigenvalues whose eigenvector
    matrix is numerically singular (a defective, e.g. symmetry-repeated, eigenvalue of
    a non-normal closed loop) set to zero instead of NaN.  JAX's own ``eigvals``
    derivative turns such a point into NaN gradients everywhere, even where the
    eigenvalue's weight in the objective is zero (0 * inf).
    """
    lam = jnp.linalg.eigvals(a)
    return -0.5 * jnp.log(jnp.real(lam) ** 2 + jnp.imag(lam) ** 2) / tau


@decay_rates.defjvp
def _decay_rates_jvp(tau, primals, tangents):
    (a,), (da,) = primals, tangents
    w, v = jnp.linalg.eig(a)
    vinv = jnp.linalg.inv(v)
    ok = jnp.all(jnp.isfinite(vinv), axis=1) & jnp.all(jnp.isfinite(v), axis=0)
    vinv = jnp.where(ok[:, None], vinv, 0.0)
    vv = jnp.where(ok[None, :], v, 0.0)
    dw = jnp.einsum("ij,jk,ki->i", vinv, da.astype(v.dtype), vv)
    mod2 = jnp.real(w) ** 2 + jnp.imag(w) ** 2
    sigma = -0.5 * jnp.log(mod2) / tau
    dsigma = -jnp.real(jnp.conj(w) * dw) / mod2 / tau
    return sigma, jnp.where(ok, dsigma, 0.0)


def design_part(design: Design, prob: Problem, limits: Limits):
    """The design-only part of :func:`evaluate`: model, static response, mass, first frequency.

    Returns:
        ``(model, g_design, aux)`` with ``g_design`` the normalised
        ``static_deflection, beam_stress, platform_mass, first_frequency`` constraints.
    """
    model = design_model(design, max(prob.n_modes, *prob.stab_orders))
    ks = prob.ks
    st = static_response(design, prob.load, model)
    g_d = _ks_max(st["deflection"] / limits.deflection, ks) - 1.0
    g_s = _ks_max(st["stress"] / limits.stress, ks) - 1.0
    mass = platform_mass(design, model.data)
    g_m = mass / limits.mass - 1.0
    w2 = model.omega2[:6]
    f_hz = jnp.sqrt(jnp.maximum(w2, 0.0)) / (2 * jnp.pi)
    f1 = _soft_min(f_hz, prob.f_soft)
    g_f = 1.0 - f1 / limits.f1_min
    aux = dict(deflection=st["deflection"], displacement=st["displacement"], stress=st["stress"],
               pzt_stress=st["pzt_stress"], mass=mass, f_hz=f_hz, f1_soft=f1)
    return model, jnp.stack([g_d, g_s, g_m, g_f]), aux


def control_part(model: DesignModel, design: Design, K, prob: Problem, limits: Limits):
    """The closed-loop part of :func:`evaluate` on a given model.

    Returns:
        ``(J, g_control, aux)`` with ``g_control`` the normalised
        ``actuator_voltage_3sigma, pzt_field, decay_rate`` constraints.
    """
    plant, cz_rwa, cz_base = truncate(model, prob.n_modes)
    cz = cz_rwa if prob.objective == "rwa" else cz_base if prob.objective == "base" else \
        jnp.concatenate([cz_rwa, cz_base], axis=0)
    cov = shaped_covariance(plant, K, prob.tau, prob.W, cz, prob.filt)
    if prob.objective == "sensors":
        ratio = cov.sensor_rms / prob.ref["sensors"]
    elif prob.objective == "rwa":
        ratio = cov.output_rms / prob.ref["rwa"]
    else:
        ratio = cov.output_rms / prob.ref["base"]
    J = jnp.mean(ratio**2)
    hp = design.piezo.thickness
    v3 = cov.actuator_peak
    # 3 sigma on every sub-interval (N, m): the KS over both keeps the derivative when
    # sub-intervals tie (equal gains, e.g. the direct-velocity-feedback start), where the
    # max over sub-intervals inside actuator_peak has a kink
    v3_l = 3.0 * cov.actuator_rms_per_sub
    ks = prob.ks
    g_v = _ks_max(v3_l / limits.voltage, ks) - 1.0
    g_e = _ks_max(v3_l / hp[None, :] / limits.field, ks) - 1.0
    sig_list = []
    for r in prob.stab_orders:
        p_r = truncate(model, r)[0]
        sys = sample(p_r, prob.tau, prob.N)
        sig_list.append(decay_rates(closed_loop(sys, K, p_r.C), prob.tau))
    sigma = jnp.concatenate(sig_list)
    sig_soft = _soft_min(sigma, prob.decay_soft)
    g_r = 1.0 - sig_soft / limits.decay_min
    aux = dict(sensor_rms=cov.sensor_rms, output_rms=cov.output_rms, actuator_peak=v3,
               actuator_rms=cov.actuator_rms, field=v3 / hp, decay=sigma, decay_soft=sig_soft,
               decay_by_order=jnp.stack([jnp.min(x) for x in sig_list]),
               stable=cov.stable, spectral_radius=cov.spectral_radius)
    return J, jnp.stack([g_v, g_e, g_r]), aux


def evaluate(design: Design, K, prob: Problem, limits: Limits):
    """Objective, normalised constraints and the physical quantities behind them.

    Returns:
        ``(J, g, aux)``: ``J`` the objective, the mean over the chosen outputs of
        ``(closed-loop RMS / paper design's open-loop RMS)^2`` (``inf`` if the loop is
        unstable); ``g`` (7,) normalised smooth constraints in :data:`CONSTRAINT_NAMES`
        order, feasible when ``<= 0``; ``aux`` a dict of raw values (RMS, voltages,
        stresses, ... in SI units) for reporting.
    """
    model, gd, aux_d = design_part(design, prob, limits)
    J, gc, aux_c = control_part(model, design, K, prob, limits)
    g = jnp.stack([gc[0], gc[1], gd[0], gd[1], gd[2], gd[3], gc[2]])
    return J, g, {**aux_d, **aux_c}


#: :func:`evaluate` jit-compiled once per :class:`Problem` (hashed by identity); limits are traced.
evaluate_jit = jax.jit(evaluate, static_argnums=(2,))


def _exact_values(aux) -> dict:
    """Exact (non-smoothed) values of the constraint quantities, NumPy."""
    a = {k: np.asarray(v) for k, v in aux.items()}
    return dict(
        actuator_voltage_3sigma=float(np.max(a["actuator_peak"])),
        pzt_field=float(np.max(a["field"])),
        static_deflection=float(np.max(a["deflection"])),
        beam_stress=float(np.max(a["stress"])),
        platform_mass=float(a["mass"]),
        first_frequency=float(np.min(a["f_hz"])),
        decay_rate=float(np.min(a["decay"])),
    )


def constraint_report(aux, limits: Limits, tau: float, pzt_stress_limit: float | None = None,
                      orders=None) -> dict:
    """``name -> {value, limit, unit, satisfied, kind}`` from the exact (not smoothed) values.

    ``decay_rate`` is also given as the equivalent spectral radius per tau (and, with
    ``orders`` = ``Problem.stab_orders``, per truncation of the design model).
    """
    ex = _exact_values(aux)
    fields = ("voltage", "field", "deflection", "stress", "mass", "f1_min", "decay_min")
    lim = {k: float(np.asarray(getattr(limits, f))) for k, f in zip(CONSTRAINT_NAMES, fields, strict=True)}
    units = dict(actuator_voltage_3sigma="V", pzt_field="V/m", static_deflection="m", beam_stress="Pa",
                 platform_mass="kg", first_frequency="Hz", decay_rate="1/s")
    lower = {"first_frequency", "decay_rate"}
    out = {}
    for k in CONSTRAINT_NAMES:
        v, L_ = ex[k], lim[k]
        sat = bool(v >= L_) if k in lower else bool(v <= L_)
        out[k] = dict(value=v, limit=L_, unit=units[k], kind="min" if k in lower else "max",
                      satisfied=sat, enforced=True)
    rho = float(np.max(np.exp(-np.asarray(aux["decay"]) * tau)))
    out["decay_rate"]["spectral_radius"] = rho
    if "decay_by_order" in aux and orders is not None:
        out["decay_rate"]["by_truncation"] = {str(r): float(v) for r, v in
                                              zip(orders, np.asarray(aux["decay_by_order"]), strict=True)}
    out["decay_rate"]["spectral_radius_limit"] = float(np.exp(-lim["decay_rate"] * tau))
    out["closed_loop_stable"] = dict(value=float(np.asarray(aux["spectral_radius"])), limit=1.0, unit="",
                                     kind="max", satisfied=bool(np.asarray(aux["stable"])), enforced=True)
    if pzt_stress_limit is not None:
        v = float(np.max(np.asarray(aux["pzt_stress"])))
        out["pzt_layer_stress"] = dict(value=v, limit=float(pzt_stress_limit), unit="Pa", kind="max",
                                       satisfied=bool(v <= pzt_stress_limit), enforced=False)
    return out


# ----------------------------------------------------------------------------- set-up
@functools.partial(jax.jit, static_argnums=(1, 2, 3))
def _open_loop_reference(paper: Design, n_modes: int, tau: float, N: int, W, filt):
    model = design_model(paper, n_modes)
    K0 = jnp.zeros((N, model.plant.n_inputs, model.plant.n_outputs), dtype=model.plant.A.dtype)
    cz = jnp.concatenate([model.Cz_rwa, model.Cz_base], axis=0)
    cov = shaped_covariance(model.plant, K0, tau, W, cz, filt)
    return cov.sensor_rms, cov.output_rms[:3], cov.output_rms[3:], platform_mass(paper, model.data)


def sampling(design: Design, cfg: dict | None = None):
    """``(tau, N, W)`` of the paper run for ``design``: the sampling rule of
    :func:`jaxplat.pipeline.paper_problem` on the 6-mode reduced plant, and the
    disturbance intensity (3, 3)."""
    from .discrete import check_sampling, choose_tau_N
    from .disturbance import white_noise_intensity
    from .statespace import reduced_plant

    cfg = cfg if cfg is not None else {}
    get = lambda k: cfgmod.get(cfg, k)  # noqa: E731
    tau, N = get("controller.tau"), get("controller.N")
    red = reduced_plant(design, n_modes=get("controller.n_modes"))
    if tau == "auto" or N == "auto":
        t_auto, n_auto = choose_tau_N(red.plant, samples_per_period=get("controller.samples_per_period"))
        tau = t_auto if tau == "auto" else float(tau)
        N = n_auto if N == "auto" else int(N)
    check_sampling(red.plant, tau, N)
    dt = design.geometry.radius.dtype
    W = np.eye(3) * float(white_noise_intensity(get("disturbance.rms"), get("disturbance.f_max")))
    return float(tau), int(N), jnp.asarray(W, dtype=dt)


def make_problem(cfg: dict | None = None, base: Design | None = None) -> tuple[Problem, Limits]:
    """Build the :class:`Problem` and the :class:`Limits` from a configuration.

    The sampling is fixed to the paper run's (``tau`` "auto" -> 0.127 ms, ``N`` 4, the
    rule of :func:`jaxplat.pipeline.paper_problem` on the paper design), the
    disturbance to ``disturbance.rms`` N RMS over ``disturbance.f_max`` Hz per axis.
    """
    cfg = cfg if cfg is not None else {}
    get = lambda k: cfgmod.get(cfg, k)  # noqa: E731
    base = base if base is not None else cfgmod.design_from_config(cfg)
    paper = paper_design(base.n_sub, dtype=base.geometry.radius.dtype)
    tau, N, W = sampling(paper, cfg)
    n_modes = int(get("optimize.n_modes"))
    filt = band_limit_filter(get("disturbance.f_max"), q=W.shape[0])  # as pipeline.PaperProblem
    s_rms, r_rms, b_rms, mass = _open_loop_reference(paper, n_modes, tau, N, W, filt)
    load = float(np.asarray(base.rwa.mass)) * float(get("optimize.load_factor")) * STANDARD_GRAVITY
    n_stab = int(get("optimize.stability_modes"))
    orders = tuple(sorted({r for r in range(6, n_stab + 1, 4)} | {n_stab}))
    prob = Problem(base=base, paper=paper, tau=tau, N=N, W=W, filt=filt, n_modes=n_modes, stab_orders=orders,
                   objective=get("optimize.objective"),
                   ref=dict(sensors=np.asarray(s_rms), rwa=np.asarray(r_rms), base=np.asarray(b_rms)),
                   mass_paper=float(mass), load=load)
    dt = base.geometry.radius.dtype
    a = lambda x: jnp.asarray(x, dtype=dt)  # noqa: E731
    limits = Limits(voltage=a(get("optimize.voltage_limit")), field=a(get("optimize.field_limit")),
                    deflection=a(get("optimize.deflection_limit")),
                    stress=a(get("optimize.allowable_stress")),
                    mass=a(get("optimize.mass_ratio") * float(mass)), f1_min=a(get("optimize.f1_min")),
                    decay_min=a(get("optimize.decay_rate_min")))
    return prob, limits


# ----------------------------------------------------------------------------- augmented Lagrangian
def _merit(params: Params, lam, mu, prob: Problem, limits: Limits):
    """``log J + sum_i psi(g_i)`` with the PHR term ``psi = (mu/2) [max(0, g + lam/mu)^2 - (lam/mu)^2]``."""
    design = to_design(params, prob.base)
    if params.frozen:
        design = jax.lax.stop_gradient(design)
    J, g, aux = evaluate(design, gains_of(params), prob, limits)
    ok = jnp.isfinite(J) & (J > 0)
    logj = jnp.log(jnp.where(ok, J, 1.0))
    pen = 0.5 * mu * (jnp.maximum(0.0, g + lam / mu) ** 2 - (lam / mu) ** 2)
    val = jnp.where(ok, logj + jnp.sum(pen), jnp.inf)
    return val, (J, g, aux)


@dataclasses.dataclass
class OptResult:
    """Result of :func:`optimize`.

    Attributes:
        params, params0: final and initial :class:`Params`.
        design, design0: the corresponding designs.  K, K0: gains (N, m, p).
        lam: final multipliers (7,).  mu: final penalty.
        history: dict of per-step lists (``objective``, ``objective_db``, ``merit``,
            ``worst_constraint``, one list per constraint, ``step_scale``, ``phase``).
        wall_time_s: time of the optimisation loop (compilation included).
    """

    params: Params
    params0: Params
    design: Design
    design0: Design
    K: jax.Array
    K0: jax.Array
    lam: np.ndarray
    mu: float
    history: dict
    wall_time_s: float


class _Progress:
    """A minimal progress bar on stderr (no dependency); silent when ``quiet``."""

    def __init__(self, total: int, quiet: bool = False, width: int = 24, label: str = "optimize"):
        self.total, self.quiet, self.width, self.label = max(int(total), 1), quiet, width, label
        self.t0 = time.perf_counter()
        self._last = 0.0

    def update(self, i: int, text: str, force: bool = False):
        if self.quiet:
            return
        now = time.perf_counter()
        if not force and now - self._last < 0.2 and i < self.total:
            return
        self._last = now
        frac = min(i / self.total, 1.0)
        n = int(round(frac * self.width))
        bar = "#" * n + "-" * (self.width - n)
        el = now - self.t0
        sys.stderr.write(f"\r{self.label} [{bar}] {i}/{self.total} {el:6.1f}s {text}\033[K")
        sys.stderr.flush()

    def close(self):
        if not self.quiet:
            sys.stderr.write("\n")
            sys.stderr.flush()


_ADAM_B2 = 0.99
_CLIP_NORM = 10.0


def _make_step(prob: Problem, sched, gain_lr: float = 1.0, b1=0.9, b2=_ADAM_B2, clip=_CLIP_NORM):
    """One Adam step on the merit with rejection of non-finite (unstable) points.

    ``gain_lr`` multiplies the step of the gains relative to the design variables.
    The gradient is clipped to a global norm ``clip`` first: close to the stability
    boundary it is orders of magnitude larger than elsewhere and would otherwise
    freeze Adam's second-moment estimate (``b2 = 0.99``: a memory of ~100 steps).
    """
    adam = optax.scale_by_adam(b1=b1, b2=b2)

    def step(carry, lam, mu, limits):
        params, safe, opt_state, count, scale = carry
        (val, (J, g, aux)), grad = jax.value_and_grad(_merit, has_aux=True)(params, lam, mu, prob, limits)
        finite = jnp.isfinite(val) & jax.tree_util.tree_reduce(
            lambda a, x: a & jnp.all(jnp.isfinite(x)), grad, jnp.asarray(True))
        gnorm = jnp.sqrt(jax.tree_util.tree_reduce(lambda a, x: a + jnp.sum(jnp.where(jnp.isfinite(x), x, 0.0) ** 2),
                                                   grad, jnp.asarray(0.0, dtype=val.dtype)))
        grad = jax.tree_util.tree_map(lambda x: x * jnp.minimum(1.0, clip / jnp.maximum(gnorm, 1e-300)), grad)
        upd, new_state = adam.update(grad, opt_state, params)
        upd = upd.replace(gains=upd.gains * gain_lr)
        lr = sched(count)
        cand = jax.tree_util.tree_map(lambda p, u: p - lr * scale * u, params, upd)
        # a non-finite point (unstable loop) is rejected: go back to the last good point
        # and halve the step; a good point grows the step back towards 1.
        params_n = jax.tree_util.tree_map(lambda c, s: jnp.where(finite, c, s), cand, safe)
        safe_n = jax.tree_util.tree_map(lambda p, s: jnp.where(finite, p, s), params, safe)
        state_n = jax.tree_util.tree_map(lambda a, b: jnp.where(finite, a, b), new_state, opt_state)
        scale_n = jnp.where(finite, jnp.minimum(scale * 1.1, 1.0), scale * 0.5)
        count_n = count + jnp.where(finite, 1, 0)
        return (params_n, safe_n, state_n, count_n, scale_n), (val, J, g, finite, scale)

    return step


def _al_update(lam, mu, g, prev_viol, mu_max, gamma=4.0):
    viol = float(np.max(np.maximum(g, 0.0)))
    lam = np.maximum(0.0, lam + mu * g)
    if viol > 1e-3 or (viol > 0.5 * prev_viol and viol > 1e-4):
        mu = min(mu * gamma, mu_max)
    return lam, mu, viol


def optimize(prob: Problem, limits: Limits, params0: Params, *, steps: int = 240, outer: int = 6,
             learning_rate: float = 0.05, gain_lr: float = 1.0, lbfgs_steps: int = 0, mu0: float = 10.0,
             mu_max: float = 1e4, quiet: bool = False) -> OptResult:
    """Augmented-Lagrangian optimisation of the merit with Adam (and an L-BFGS polish).

    * ``outer`` outer iterations of ``steps // outer`` Adam steps each on
      ``log J + PHR(g; lam, mu)``; learning rate ``learning_rate`` with a cosine decay to
      5 % over all the Adam steps; multipliers ``lam <- max(0, lam + mu g)`` after each
      outer iteration, and ``mu <- 4 mu`` (up to ``mu_max``) when the worst violation
      exceeds 1e-3 or did not halve.  Adam's moments restart with each outer iteration.
    * A step that reaches a non-finite merit (closed loop unstable, or a mechanism) is
      rejected and the step scale halved.
    * ``lbfgs_steps`` steps of ``optax.lbfgs`` (backtracking line search) on the final
      merit with the multipliers frozen; kept only if they lower the merit.

    Returns:
        :class:`OptResult`.  The final point is the best iterate of the last outer
        iteration (feasible first, then lowest merit); if that one violates a
        constraint, the iterate with the lowest objective among all feasible ones
        (every smooth, conservative ``g <= 0``) of the whole run, when there is one.
    """
    t0 = time.perf_counter()
    n_inner = max(steps // outer, 1) if steps > 0 else 0
    total = n_inner * outer
    sched = optax.cosine_decay_schedule(learning_rate, max(total, 1), alpha=0.05)
    step = jax.jit(_make_step(prob, sched, gain_lr))
    dt = prob.base.geometry.radius.dtype
    lam = np.zeros(len(CONSTRAINT_NAMES))
    mu = float(mu0)
    opt_state = optax.scale_by_adam(b2=_ADAM_B2).init(params0)
    carry = (params0, params0, opt_state, jnp.asarray(0), jnp.asarray(1.0, dtype=dt))
    hist = {k: [] for k in ("objective", "objective_db", "merit", "worst_constraint", "step_scale",
                            "mu", *CONSTRAINT_NAMES)}
    bar = _Progress(total + lbfgs_steps, quiet)
    prev_viol = np.inf
    it = 0
    best = None
    best_feasible = None  # (J, params): lowest objective among iterates with every smooth g <= 0

    def record(val, J, g, scale):
        J = float(J)
        g = np.asarray(g)
        hist["objective"].append(J)
        hist["objective_db"].append(10 * math.log10(J) if J > 0 and math.isfinite(J) else float("nan"))
        hist["merit"].append(float(val))
        hist["worst_constraint"].append(float(np.max(g)))
        hist["step_scale"].append(float(scale))
        hist["mu"].append(mu)
        for k, v in zip(CONSTRAINT_NAMES, g, strict=True):
            hist[k].append(float(v))

    for o in range(outer):
        best = None
        # a new subproblem: restart Adam's moments from the current point
        carry = (carry[0], carry[1], optax.scale_by_adam(b2=_ADAM_B2).init(carry[0]), carry[3], carry[4])
        for _ in range(n_inner):
            carry, (val, J, g, finite, scale) = step(carry, jnp.asarray(lam, dtype=dt), jnp.asarray(mu, dtype=dt),
                                                     limits)
            it += 1
            g_np = np.asarray(g)
            record(val, J, g_np, scale)
            if bool(finite):
                # the evaluated point is carry[1] (the last good point) after a finite step
                key = (max(float(np.max(g_np)), 0.0) > 1e-3, float(val))
                if best is None or key < best[0]:
                    best = (key, carry[1], g_np)
                if float(np.max(g_np)) <= 0.0 and (best_feasible is None or float(J) < best_feasible[0]):
                    best_feasible = (float(J), carry[1])
            worst = int(np.argmax(g_np))
            bar.update(it, f"obj {hist['objective_db'][-1]:7.2f} dB  worst {CONSTRAINT_NAMES[worst]} "
                           f"{g_np[worst]:+.3f}  mu {mu:.0f}")
        if o < outer - 1 and np.all(np.isfinite(g_np)):
            # multiplier update at the end of the subproblem (its last iterate)
            lam, mu, prev_viol = _al_update(lam, mu, g_np, prev_viol, mu_max)
    params = best[1] if best is not None else carry[0]
    if best_feasible is not None and (best is None or float(np.max(best[2])) > 0.0):
        params = best_feasible[1]

    if lbfgs_steps > 0:
        params = _lbfgs_polish(prob, limits, params, lam, mu, lbfgs_steps, bar, record, it)
    bar.close()
    design = to_design(params, prob.base)
    return OptResult(params=params, params0=params0, design=design, design0=to_design(params0, prob.base),
                     K=gains_of(params), K0=gains_of(params0), lam=np.asarray(lam), mu=mu, history=hist,
                     wall_time_s=time.perf_counter() - t0)


def _lbfgs_polish(prob, limits, params, lam, mu, n, bar, record, it0):
    dt = prob.base.geometry.radius.dtype
    lam_j, mu_j = jnp.asarray(lam, dtype=dt), jnp.asarray(mu, dtype=dt)

    def fn(p):
        return _merit(p, lam_j, mu_j, prob, limits)[0]

    opt = optax.lbfgs(linesearch=optax.scale_by_backtracking_linesearch(max_backtracking_steps=12,
                                                                        store_grad=True))

    @jax.jit
    def lb_step(p, st):
        val, g = optax.value_and_grad_from_state(fn)(p, state=st)
        upd, st = opt.update(g, st, p, value=val, grad=g, value_fn=fn)
        return optax.apply_updates(p, upd), st, val

    def full(p):
        J, g, _ = evaluate_jit(to_design(p, prob.base), gains_of(p), prob, limits)
        J, g = float(J), np.asarray(g)
        pen = 0.5 * mu * (np.maximum(0.0, g + lam / mu) ** 2 - (lam / mu) ** 2)
        v = math.log(J) + float(np.sum(pen)) if (math.isfinite(J) and J > 0) else math.inf
        return v, (J, g, None)

    v0, (J0, g0, _) = full(params)
    best, best_v = params, float(v0)
    best_g = np.asarray(g0)
    st = opt.init(params)
    p = params
    for k in range(n):
        p_new, st, val = lb_step(p, st)
        if not jax.tree_util.tree_reduce(lambda a, x: a and bool(jnp.all(jnp.isfinite(x))), p_new, True):
            break
        p = p_new
        v, (J, g, _) = full(p)
        record(v, J, g, 1.0)
        g_np = np.asarray(g)
        feas_ok = max(float(np.max(g_np)), 0.0) <= max(float(np.max(best_g)), 0.0) + 1e-4
        if math.isfinite(float(v)) and float(v) < best_v and feas_ok:
            best, best_v, best_g = p, float(v), g_np
        bar.update(it0 + k + 1, f"L-BFGS merit {float(v):.4f}", force=True)
    return best


# ----------------------------------------------------------------------------- pure-JAX loop (batched)
def run_al(prob: Problem, params0: Params, limits: Limits, *, steps: int = 60, outer: int = 3,
           learning_rate: float = 0.03, gain_lr: float = 3.0, mu0: float = 10.0, mu_max: float = 1e4,
           lam0=None):
    """The augmented-Lagrangian Adam loop as one pure JAX function (``lax.scan``).

    No progress bar, no L-BFGS; usable under ``jit``, ``vmap`` and ``lax.map`` over
    ``limits`` (the Pareto study).  Returns ``(params, J, g)`` of the best iterate of
    the last outer iteration (feasible first, then lowest merit).
    """
    n_inner = max(steps // outer, 1)
    sched = optax.cosine_decay_schedule(learning_rate, n_inner * outer, alpha=0.05)
    step = _make_step(prob, sched, gain_lr)
    dt = prob.base.geometry.radius.dtype
    nc = len(CONSTRAINT_NAMES)
    lam = jnp.zeros(nc, dtype=dt) if lam0 is None else jnp.asarray(lam0, dtype=dt)
    inf = jnp.asarray(jnp.inf, dtype=dt)

    def inner(c, _):
        carry, lam, mu, best, g_last = c
        carry, (val, J, g, finite, _) = step(carry, lam, mu, limits)
        viol = jnp.maximum(jnp.max(g), 0.0)
        key_new = jnp.where(finite, jnp.where(viol > 1e-3, 1e6 + viol, val), inf)
        better = key_new < best[0]
        best = jax.tree_util.tree_map(lambda n_, o_: jnp.where(better, n_, o_),
                                      (key_new, carry[1], J, g), best)
        g_last = jnp.where(finite, g, g_last)
        return (carry, lam, mu, best, g_last), None

    def outer_body(c, _):
        carry, lam, mu, prev = c
        best0 = (inf, carry[0], inf, jnp.full(nc, jnp.inf, dtype=dt))
        carry = (carry[0], carry[1], optax.scale_by_adam(b2=_ADAM_B2).init(carry[0]), carry[3], carry[4])
        (carry, lam, mu, best, g), _ = jax.lax.scan(inner, (carry, lam, mu, best0, jnp.zeros(nc, dtype=dt)),
                                                    None, length=n_inner)
        viol = jnp.max(jnp.maximum(g, 0.0))
        gf = jnp.where(jnp.isfinite(g), g, 0.0)
        lam_n = jnp.maximum(0.0, lam + mu * gf)
        mu_n = jnp.where((viol > 1e-3) | ((viol > 0.5 * prev) & (viol > 1e-4)), jnp.minimum(mu * 4.0, mu_max), mu)
        return (carry, lam_n, mu_n, viol), best

    carry = (params0, params0, optax.scale_by_adam(b2=_ADAM_B2).init(params0), jnp.asarray(0),
             jnp.asarray(1.0, dtype=dt))
    init = (carry, lam, jnp.asarray(mu0, dtype=dt), inf)
    _, bests = jax.lax.scan(outer_body, init, None, length=outer)
    last = jax.tree_util.tree_map(lambda x: x[-1], bests)
    return last[1], last[2], last[3]


def _stack_limits(limits: Limits, field: str, values, scale_field: bool = False) -> Limits:
    """``limits`` stacked ``len(values)`` times with ``field`` set to ``values``.

    ``scale_field`` (only with ``field == "voltage"``): the PZT field limit is scaled by
    the same factor as the voltage limit, so that a higher voltage level is not simply
    capped by ``field * h_p`` (0.3 kV/mm x 2 mm = 60 V at the thickest layer allowed).
    """
    n = len(values)
    d = {f.name: jnp.broadcast_to(getattr(limits, f.name), (n,)) for f in dataclasses.fields(Limits)}
    v = jnp.asarray(np.asarray(values, dtype=np.float64), dtype=limits.voltage.dtype)
    d[field] = v
    if scale_field:
        if field != "voltage":
            raise ValueError(f"scale_field applies to the voltage level only, got field={field!r}")
        d["field"] = limits.field * v / limits.voltage
    return Limits(**d)


def pareto(prob: Problem, params0: Params, limits: Limits, field: str, values, *, steps: int = 60,
           outer: int = 3, learning_rate: float = 0.03, gain_lr: float = 3.0, lam0=None, mu0: float = 10.0,
           batch: str = "loop", quiet: bool = True, scale_field: bool = False):
    """Optimise at each level ``values`` of one constraint (``Limits`` field ``field``).

    Every point starts from ``params0`` (warm start, e.g. the main optimum) and runs
    :func:`run_al`.  ``batch``: ``"loop"`` (one jitted run per level), ``"lax_map"``
    (``jax.lax.map`` over the levels, one program) or ``"vmap"`` (``jax.vmap``;
    see docs/optimize.md: on this 2-core CPU vmap of the whole loop is slower).

    Returns:
        list of ``(value, params, J, g)``.
    """
    def one(lim):
        return run_al(prob, params0, lim, steps=steps, outer=outer, learning_rate=learning_rate,
                      gain_lr=gain_lr, lam0=lam0, mu0=mu0)

    run = jax.jit(one)
    stacked = _stack_limits(limits, field, values, scale_field)
    if batch in ("vmap", "lax_map"):
        if batch == "vmap":
            res = jax.jit(jax.vmap(one))(stacked)
        else:
            res = jax.jit(lambda s: jax.lax.map(one, s))(stacked)
        return [(float(v), jax.tree_util.tree_map(lambda x, i=i: x[i], res[0]), res[1][i], res[2][i])
                for i, v in enumerate(values)]
    if batch != "loop":
        raise ValueError(f"batch must be 'loop', 'lax_map' or 'vmap', got {batch!r}")
    out = []
    bar = _Progress(len(values), quiet, label=f"pareto {field}")
    for i, v in enumerate(values):
        lim = jax.tree_util.tree_map(lambda x, i=i: x[i], stacked)
        p, J, g = run(lim)
        out.append((float(v), p, J, g))
        bar.update(i + 1, f"{field} = {v:g}: J = {float(J):.4g}", force=True)
    bar.close()
    return out


# ----------------------------------------------------------------------------- gradient check
def _leaf_names(tree, prefix):
    paths = jax.tree_util.tree_flatten_with_path(tree)[0]
    return [prefix + jax.tree_util.keystr(p) for p, _ in paths]


_CHECK_OUTPUTS = ("log_objective", *CONSTRAINT_NAMES)


def _check_vector(J, g):
    return jnp.concatenate([jnp.log(J)[None], g])


def _central(value, li, x, xa, j, hh):
    xp = xa.reshape(-1).copy()
    xm = xp.copy()
    xp[j] += hh
    xm[j] -= hh
    fp = value(li, jnp.asarray(xp.reshape(xa.shape), dtype=x.dtype))
    fm = value(li, jnp.asarray(xm.reshape(xa.shape), dtype=x.dtype))
    return (fp - fm) / (2 * hh)


def gradient_check(prob: Problem, limits: Limits, design: Design, K, *, rel_step: float = 1e-3,
                   floor: float = 1e-4, quiet: bool = True) -> dict:
    """Central-difference check of the Jacobian of ``[log J, g]`` w.r.t. every design leaf and every gain.

    ``F(design, K) = [log J, g_1 .. g_7]`` (8 outputs; ``log J`` is what the optimiser
    differentiates).  The reverse-mode Jacobian (``jax.jacrev`` through the whole
    pipeline) is compared with central differences for every scalar entry ``x_j`` of
    every leaf of the :class:`~jaxplat.design.Design` (materials, RWA and damping
    included) and every entry of ``K``.  Entry scale ``s_j = max(|x_j|, 1e-3 max|leaf|)``,
    step ``h = rel_step * s_j`` (piezo start/extent: at most a quarter of the distance to
    the edge of ``0 <= start``, ``start + extent <= 1``, where the patch is clipped to its
    beam, a kink); the central differences at ``h`` and ``h/2`` are
    Richardson-extrapolated, ``fd = (4 D(h/2) - D(h)) / 3``.  The finite differences of
    the gains reuse the design's model (it does not depend on ``K``).

    Errors are measured on scaled sensitivities ``a = s_j dF_o/dx_j``:
    ``rel = |a_ad - a_fd| / max(|a_ad|, |a_fd|, floor * S_o)`` with ``S_o`` the largest
    ``|a_ad|`` of output o (sensitivities below ``floor`` of the largest are judged
    against ``floor * S_o``).

    Finite differences have their own error: round-off ``noise_o / h`` (``noise_o``,
    the change of output o under a 1e-13 relative perturbation of every input, is
    ~1e-11 for ``log J`` and ~1e-9 for the decay rate, whose eigenvalues are divided
    by tau) plus truncation (estimated by ``|D(h/2) - D(h)| / 3``).  An entry is
    *resolved* when that estimate is below 1e-6 of the compared magnitude.

    Headline ``max_rel_error``: the largest over the 8 outputs of the norm-wise
    relative error of that output's whole gradient, ``||a_ad - a_fd||_2 / ||a_ad||_2``
    over all entries (scaled sensitivities).  Also ``max_rel_error_entrywise_resolved``
    (largest entry-wise error among resolved entries; ``per_output``/``per_leaf`` give
    where), ``max_rel_error_entrywise_all`` (over every entry, dominated by
    finite-difference noise on negligible sensitivities) and ``n_unresolved``.

    Returns:
        dict with the errors above, ``normwise_rel_error`` per output, ``n_entries``,
        ``worst`` (leaf, index, output, ad, fd), ``noise``, ``seconds``.
    """
    t0 = time.perf_counter()

    def F(d, k):
        J, g, _ = evaluate(d, k, prob, limits)
        return _check_vector(J, g)

    def Fj(d, k):
        J, g, _ = evaluate_jit(d, k, prob, limits)
        return _check_vector(J, g)

    jd, jk = jax.jit(jax.jacrev(F, argnums=(0, 1)))(design, K)

    @jax.jit
    def FK(model, gd, k):
        J, gc, _ = control_part(model, design, k, prob, limits)
        return _check_vector(J, jnp.stack([gc[0], gc[1], gd[0], gd[1], gd[2], gd[3], gc[2]]))

    model, gd, _ = jax.jit(lambda d: design_part(d, prob, limits))(design)
    names = _leaf_names(design, "design") + ["K"]
    leaves_d, treedef = jax.tree_util.tree_flatten(design)
    jac_leaves = jax.tree_util.tree_leaves(jd) + [jk]
    x_leaves = list(leaves_d) + [K]
    n_out = len(_CHECK_OUTPUTS)
    # round-off level of every output
    f0 = np.asarray(Fj(design, K))
    rng = np.random.default_rng(0)
    noise = np.zeros(n_out)
    for _ in range(3):
        pert = [jnp.asarray(np.asarray(x) * (1 + 1e-13 * rng.standard_normal(np.shape(x))), dtype=x.dtype)
                for x in x_leaves]
        d_p = jax.tree_util.tree_unflatten(treedef, pert[:-1])
        noise = np.maximum(noise, np.abs(np.asarray(Fj(d_p, pert[-1])) - f0))
    noise = np.maximum(noise, 1e-15 * np.maximum(np.abs(f0), 1.0))

    def scales(xa):
        lmax = float(np.max(np.abs(xa))) if xa.size else 0.0
        return np.maximum(np.maximum(np.abs(xa.reshape(-1)), 1e-3 * lmax), 1e-300)

    S = np.zeros(n_out)
    for x, jl in zip(x_leaves, jac_leaves, strict=True):
        xa = np.asarray(x, dtype=np.float64)
        if xa.size:
            a = np.abs(np.asarray(jl).reshape(n_out, -1)) * scales(xa)[None, :]
            S = np.maximum(S, a.max(axis=1))

    def value(li, x_new):
        if li < len(leaves_d):
            ls = list(leaves_d)
            ls[li] = x_new
            return np.asarray(Fj(jax.tree_util.tree_unflatten(treedef, ls), K))
        return np.asarray(FK(model, gd, x_new))

    worst: dict = dict(rel_error=0.0)
    worst_all = 0.0
    n_unres = 0
    sq_diff = np.zeros(n_out)
    sq_ad = np.zeros(n_out)
    per_leaf = {}
    per_out = np.zeros(n_out)
    per_out_at = [None] * n_out
    n_entries = sum(int(np.size(x)) for x in x_leaves)
    bar = _Progress(n_entries, quiet, label="gradient check")
    done = 0
    for li, (x, jl, name) in enumerate(zip(x_leaves, jac_leaves, names, strict=True)):
        xa = np.asarray(x, dtype=np.float64)
        ja = np.asarray(jl).reshape(n_out, -1)
        sc = scales(xa)
        err_leaf = 0.0
        if name.endswith(".piezo.start") or name.endswith(".piezo.extent"):
            # stay inside 0 <= start, start + extent <= 1 (the patch is clipped to its beam there)
            free_end = 1.0 - np.asarray(design.piezo.start) - np.asarray(design.piezo.extent)
            margin = np.minimum(np.abs(xa.reshape(-1)), free_end)
        else:
            margin = np.full(xa.size, np.inf)
        for j in range(xa.size):
            h = min(rel_step * sc[j], 0.25 * margin[j])
            d1 = _central(value, li, x, xa, j, h)
            d2 = _central(value, li, x, xa, j, 0.5 * h)
            fd = (4.0 * d2 - d1) / 3.0
            fd_err = (noise / (0.5 * h) + np.abs(d2 - d1) / 3.0) * sc[j]
            a_ad, a_fd = ja[:, j] * sc[j], fd * sc[j]
            den = np.maximum(np.maximum(np.abs(a_ad), np.abs(a_fd)), floor * S)
            den = np.where(den > 0, den, 1.0)
            rel = np.abs(a_ad - a_fd) / den
            rel = np.where(np.isfinite(rel), rel, np.inf)
            worst_all = max(worst_all, float(np.max(rel)))
            sq_diff += (a_ad - a_fd) ** 2
            sq_ad += a_ad**2
            resolved = fd_err <= 1e-6 * den
            n_unres += int(np.sum(~resolved))
            rel_r = np.where(resolved, rel, 0.0)
            for o_ in np.nonzero(rel_r > per_out)[0]:
                per_out_at[int(o_)] = (name, int(j))
            per_out = np.maximum(per_out, rel_r)
            o = int(np.argmax(rel_r))
            err_leaf = max(err_leaf, float(rel_r[o]))
            if rel_r[o] > worst["rel_error"]:
                worst = dict(rel_error=float(rel_r[o]), leaf=name, index=int(j), output=_CHECK_OUTPUTS[o],
                             ad=float(ja[o, j]), fd=float(fd[o]), scaled_ad=float(a_ad[o]),
                             scaled_fd=float(a_fd[o]), output_scale=float(S[o]))
            done += 1
            bar.update(done, f"max rel err {worst['rel_error']:.2e}")
        per_leaf[name] = err_leaf
    bar.close()
    normwise = np.sqrt(sq_diff) / np.maximum(np.sqrt(sq_ad), 1e-300)
    return dict(max_rel_error=float(np.max(normwise)),
                normwise_rel_error={k: float(v) for k, v in zip(_CHECK_OUTPUTS, normwise, strict=True)},
                max_rel_error_entrywise_resolved=worst["rel_error"],
                max_rel_error_entrywise_all=worst_all, n_entries=n_entries,
                n_outputs=n_out, n_unresolved=n_unres, worst=worst, per_leaf=per_leaf,
                per_output={k: dict(max_rel_error=float(v), at=a) for k, v, a in
                            zip(_CHECK_OUTPUTS, per_out, per_out_at, strict=True)},
                noise={k: float(v) for k, v in zip(_CHECK_OUTPUTS, noise, strict=True)},
                rel_step=rel_step, floor=floor, outputs=list(_CHECK_OUTPUTS), output_scales=S.tolist(),
                seconds=time.perf_counter() - t0)


# ----------------------------------------------------------------------------- SciPy baseline
def _flatten_params(p: Params):
    leaves, treedef = jax.tree_util.tree_flatten(p)
    sizes = [int(np.size(x)) for x in leaves]
    shapes = [np.shape(x) for x in leaves]
    vec = np.concatenate([np.asarray(x, dtype=np.float64).ravel() for x in leaves])

    def unflat(v):
        out, k = [], 0
        for n, shp, x in zip(sizes, shapes, leaves, strict=True):
            out.append(jnp.asarray(v[k:k + n].reshape(shp), dtype=x.dtype))
            k += n
        return jax.tree_util.tree_unflatten(treedef, out)

    return vec, unflat


def scipy_baseline(prob: Problem, limits: Limits, params0: Params, *, adam_steps: int = 150,
                   learning_rate: float = 0.05, gain_lr: float = 3.0, mu: float = 10.0,
                   max_seconds: float = 240.0) -> dict:
    """Time-to-target comparison: JAX gradients vs SciPy with finite differences.

    The problem is the merit at fixed multipliers ``lam = 0`` and penalty ``mu`` (a
    quadratic penalty), in the same unconstrained variables from the same start.

    1. JAX: ``adam_steps`` jitted Adam steps (the :func:`optimize` step) -> target value
       ``f*`` = the best merit reached; time to reach it.
    2. SciPy ``minimize(method="L-BFGS-B")`` with ``jac="2-point"`` finite differences of
       the jitted merit, stopped when the merit reaches ``f*`` or after ``max_seconds``.
    3. SciPy L-BFGS-B with the exact JAX gradient (same stopping rule), to separate the
       effect of the gradient from that of the optimiser.

    Returns:
        dict with each method's ``seconds``, ``evaluations``, ``best`` and ``reached``.
    """
    import scipy.optimize as so

    dt = prob.base.geometry.radius.dtype
    lam = jnp.zeros(len(CONSTRAINT_NAMES), dtype=dt)
    mu_j = jnp.asarray(mu, dtype=dt)
    vec0, unflat = _flatten_params(params0)
    f_jit = jax.jit(lambda p: _merit(p, lam, mu_j, prob, limits)[0])
    vg_jit = jax.jit(jax.value_and_grad(lambda p: _merit(p, lam, mu_j, prob, limits)[0]))
    jax.block_until_ready(f_jit(params0))
    jax.block_until_ready(vg_jit(params0))
    sched = optax.cosine_decay_schedule(learning_rate, max(adam_steps, 1), alpha=0.05)
    step = jax.jit(_make_step(prob, sched, gain_lr))
    carry = (params0, params0, optax.scale_by_adam(b2=_ADAM_B2).init(params0), jnp.asarray(0),
             jnp.asarray(1.0, dtype=dt))
    jax.block_until_ready(step(carry, lam, mu_j, limits)[0][0].gains)  # compile
    f0 = float(f_jit(params0))
    t0 = time.perf_counter()
    trace = []
    for _ in range(adam_steps):
        carry, (val, *_r) = step(carry, lam, mu_j, limits)
        trace.append((time.perf_counter() - t0, float(val)))
    t_adam = time.perf_counter() - t0
    finite = [v for _, v in trace if math.isfinite(v)]
    target = min(finite)
    t_target = next(t for t, v in trace if v <= target)
    res = dict(merit_start=f0, target=target, jax_adam=dict(seconds=t_target, seconds_total=t_adam,
                                                            evaluations=adam_steps, best=target, reached=True),
               n_variables=int(vec0.size), max_seconds=max_seconds)

    class _Stop(Exception):
        pass

    def run(jac_mode):
        state = dict(n=0, best=np.inf, t_hit=None)
        t_start = time.perf_counter()

        def fun(v):
            state["n"] += 1
            if time.perf_counter() - t_start > max_seconds:
                raise _Stop
            if jac_mode == "jax":
                val, g = vg_jit(unflat(v))
                val = float(val)
                gv = np.concatenate([np.asarray(x, dtype=np.float64).ravel()
                                     for x in jax.tree_util.tree_leaves(g)])
            else:
                val = float(f_jit(unflat(v)))
            if not math.isfinite(val):
                val = 1e6  # unstable loop: a large finite value keeps L-BFGS-B's line search going
            if val < state["best"]:
                state["best"] = val
            if val <= target and state["t_hit"] is None:
                state["t_hit"] = time.perf_counter() - t_start
                raise _Stop
            return (val, np.where(np.isfinite(gv), gv, 0.0)) if jac_mode == "jax" else val

        try:
            if jac_mode == "jax":
                so.minimize(fun, vec0, jac=True, method="L-BFGS-B", options=dict(maxiter=100000))
            else:
                so.minimize(fun, vec0, jac="2-point", method="L-BFGS-B", options=dict(maxiter=100000))
        except _Stop:
            pass
        el = time.perf_counter() - t_start
        return dict(seconds=state["t_hit"] if state["t_hit"] is not None else el, evaluations=state["n"],
                    best=state["best"], reached=state["t_hit"] is not None)

    res["scipy_lbfgsb_finite_differences"] = run("fd")
    res["scipy_lbfgsb_jax_gradient"] = run("jax")
    return res


# ----------------------------------------------------------------------------- the experiment
def _tolist(x):
    return np.asarray(x, dtype=np.float64).tolist()


def _closed_loop_metrics(design: Design, K, prob: Problem, refs: dict, n_modes_reduced: int) -> dict:
    """Paper-metric statistics of ``K`` on ``design``'s 6-mode and full-order (< 2 kHz) plants.

    ``attenuation_db`` is ``20 log10(paper design's open-loop RMS / this closed-loop RMS)``
    per sensor (so a design whose own open loop is worse cannot inflate it);
    ``attenuation_db_own`` is this design's own open/closed ratio (the paper's
    definition for a fixed structure).  Same for the RWA centroid translation and the
    force transmitted to the base.
    """
    from .response import attenuation_db
    from .statespace import reduced_plant

    out = {}
    for tag, red in (("reduced", reduced_plant(design, n_modes=n_modes_reduced)),
                     ("full_order", reduced_plant(design, f_max_hz=2000.0))):
        cz = jnp.concatenate([red.Cz_rwa[:3], red.Cz_base], axis=0)
        op = shaped_covariance(red.plant, jnp.zeros_like(K), prob.tau, prob.W, cz, prob.filt)
        cl = shaped_covariance(red.plant, K, prob.tau, prob.W, cz, prob.filt)
        ref = refs[tag]
        out[tag] = dict(
            n_states=int(red.plant.n_states),
            attenuation_db=_tolist(attenuation_db(ref["sensors"], cl.sensor_rms)),
            attenuation_db_own=_tolist(attenuation_db(op.sensor_rms, cl.sensor_rms)),
            rwa_attenuation_db=_tolist(attenuation_db(ref["outputs"][:3], cl.output_rms[:3])),
            rwa_attenuation_db_own=_tolist(attenuation_db(op.output_rms[:3], cl.output_rms[:3])),
            base_force_attenuation_db=_tolist(attenuation_db(ref["outputs"][3:], cl.output_rms[3:])),
            base_force_attenuation_db_own=_tolist(attenuation_db(op.output_rms[3:], cl.output_rms[3:])),
            sensor_rms_open_v=_tolist(op.sensor_rms), sensor_rms_closed_v=_tolist(cl.sensor_rms),
            rwa_rms_closed_m=_tolist(cl.output_rms[:3]), base_force_rms_closed_n=_tolist(cl.output_rms[3:]),
            actuator_peak_3sigma_v=_tolist(cl.actuator_peak),
            spectral_radius=float(cl.spectral_radius), stable=bool(cl.stable))
    return out


def _open_refs(paper: Design, prob: Problem, n_modes_reduced: int) -> dict:
    from .statespace import reduced_plant

    refs = {}
    for tag, red in (("reduced", reduced_plant(paper, n_modes=n_modes_reduced)),
                     ("full_order", reduced_plant(paper, f_max_hz=2000.0))):
        cz = jnp.concatenate([red.Cz_rwa[:3], red.Cz_base], axis=0)
        K0 = jnp.zeros((prob.N, red.plant.n_inputs, red.plant.n_outputs), dtype=red.plant.A.dtype)
        op = shaped_covariance(red.plant, K0, prob.tau, prob.W, cz, prob.filt)
        refs[tag] = dict(sensors=np.asarray(op.sensor_rms), outputs=np.asarray(op.output_rms))
    return refs


def _design_summary(design: Design) -> dict:
    g, s, p = design.geometry, design.sections, design.piezo
    return dict(radius_m=_tolist(g.radius), fold_angle_rad=_tolist(g.fold_angle),
                vertical_lengths_m=_tolist(g.vertical_lengths), horizontal_lengths_m=_tolist(g.horizontal_lengths),
                width_m=_tolist(s.width), thickness_m=_tolist(s.thickness), piezo_thickness_m=_tolist(p.thickness),
                piezo_start=_tolist(p.start), piezo_extent=_tolist(p.extent))


def _figures(out: Path, prob: Problem, res: OptResult, history: dict, dpi: int, pareto_res=None):
    from . import plot

    h = {"objective (dB re paper open loop)": history["objective_db"],
         "worst normalised constraint": history["worst_constraint"],
         **{f"g: {k}": history[k] for k in CONSTRAINT_NAMES}}
    fig = plot.plot_history(h, title=f"Optimisation history (objective: {prob.objective})")
    plot.save(fig, out / "history.png", dpi)
    f = np.logspace(1.0, np.log10(3000.0), 300)
    p0, r0, _ = truncate(design_model_jit(res.design0, prob.n_modes), prob.n_modes)
    p1, r1, _ = truncate(design_model_jit(res.design, prob.n_modes), prob.n_modes)
    for name, cz0, cz1, labels, unit in (
            ("rwa", r0, r1, ["x", "y", "z"], "dB re 1 m/N"),
            ("sensors", None, None, [f"sensor {i + 1}" for i in range(8)], "dB re 1 V/N")):
        H0 = np.asarray(pof_frf_(p0, res.K0, prob.tau, f, cz0))
        H1 = np.asarray(pof_frf_(p1, res.K, prob.tau, f, cz1))
        fig = plot.plot_frf(f, H0, H1, labels=labels, input_labels=["Fx", "Fy", "Fz"],
                            title=f"Disturbance to {'RWA centroid translation' if name == 'rwa' else 'sensors'}"
                                  ", closed loop: initial vs optimised", ylabel=f"|H| ({unit})",
                            legend=("initial", "optimised"))
        plot.save(fig, out / f"frf_{name}_before_after.png", dpi)
    with plot._style():
        fig = plot._figure((11.0, 5.0))
        for i, (d, t) in enumerate(((res.design0, "initial design"), (res.design, "optimised design"))):
            ax = fig.add_subplot(1, 2, i + 1, projection="3d")
            plot.plot_geometry(d, ax=ax, labels=False, title=t)
    plot.save(fig, out / "geometry_before_after.png", dpi)
    if pareto_res:
        _pareto_figure(out, pareto_res, dpi)


def pof_frf_(plant, K, tau, f, Cz=None):
    from .response import pof_frf

    return pof_frf(plant, K, tau, f, Cz)


def _pareto_figure(out: Path, pres: dict, dpi: int):
    from . import plot

    with plot._style():
        fig = plot._figure((9.0, 3.6))
        for i, (key, xlabel) in enumerate((("voltage", "3-sigma voltage limit (V)"),
                                           ("mass", "mass limit (x paper design)"))):
            if key not in pres:
                continue
            ax = fig.add_subplot(1, 2, i + 1)
            pts = pres[key]
            x = [p["level"] for p in pts]
            for lab, k in (("objective (-dB)", "objective_attenuation_db"),
                           ("RWA x (dB)", "rwa_attenuation_db_x"), ("sensor 1 (dB)", "sensor1_attenuation_db"),
                           ("sensor 5 (dB)", "sensor5_attenuation_db")):
                ax.plot(x, [p[k] for p in pts], marker="o", label=lab)
            feas = [p for p in pts if not p["feasible"]]
            if feas:
                ax.plot([p["level"] for p in feas], [p["objective_attenuation_db"] for p in feas], "kx",
                        ms=9, label="infeasible")
            if key == "voltage":
                ax.set_xscale("log")
            ax.set_xlabel(xlabel)
            ax.set_ylabel("attenuation re paper open loop (dB)")
            ax.legend(frameon=False, fontsize=7)
        fig.suptitle("Pareto study: attenuation vs constraint level")
    plot.save(fig, out / "pareto.png", dpi)


def _pareto_points(prob, limits, res, field, levels, cfg_get, scale=1.0):
    sf = field == "voltage" and bool(cfg_get("optimize.pareto_scale_field"))
    pts_raw = pareto(prob, res.params, limits, field, [v * scale for v in levels],
                     steps=cfg_get("optimize.pareto_steps"), outer=2, learning_rate=0.3 * cfg_get("optimize.learning_rate"),
                     gain_lr=cfg_get("optimize.gain_lr"), lam0=res.lam, mu0=res.mu,
                     batch=cfg_get("optimize.pareto_batch"), quiet=True, scale_field=sf)
    ev = functools.partial(evaluate_jit, prob=prob)
    pts = []
    for lvl, (v, p, _J, _g) in zip(levels, pts_raw, strict=True):
        lim = _stack_limits(limits, field, [v], sf)
        lim = jax.tree_util.tree_map(lambda x: x[0], lim)
        d = to_design(p, prob.base)
        Jv, gv, aux = ev(d, gains_of(p), limits=lim)
        rep = constraint_report(aux, lim, prob.tau, orders=prob.stab_orders)
        feas = all(r["satisfied"] for k, r in rep.items() if r.get("enforced"))
        cz_ref = np.concatenate([prob.ref["rwa"], prob.ref["base"]])
        m = design_model_jit(d, prob.n_modes)
        cov = shaped_covariance(m.plant, gains_of(p), prob.tau, prob.W,
                                jnp.concatenate([m.Cz_rwa, m.Cz_base], axis=0), prob.filt)
        att_s = 20 * np.log10(prob.ref["sensors"] / np.asarray(cov.sensor_rms))
        att_o = 20 * np.log10(cz_ref / np.asarray(cov.output_rms))
        pts.append(dict(level=float(lvl), limit_si=float(v), objective=float(Jv),
                        objective_attenuation_db=float(-10 * np.log10(float(Jv))), feasible=feas,
                        worst_constraint=float(np.max(np.asarray(gv))),
                        rwa_attenuation_db_x=float(att_o[0]), rwa_attenuation_db=att_o[:3].tolist(),
                        base_force_attenuation_db=att_o[3:].tolist(), sensor_attenuation_db=att_s.tolist(),
                        sensor1_attenuation_db=float(att_s[0]), sensor5_attenuation_db=float(att_s[4]),
                        voltage_3sigma_v=float(np.max(np.asarray(aux["actuator_peak"]))),
                        field_limit_v_per_m=float(lim.field),
                        active_constraints=[k for k, gi in zip(CONSTRAINT_NAMES, np.asarray(gv), strict=True)
                                            if gi > -0.01],
                        mass_kg=float(aux["mass"])))
    return pts


def run_optimize(cfg: dict, out_dir, quiet: bool = False) -> dict:
    """The joint design optimisation experiment (``jaxplat run optimize --out DIR``).

    Writes ``summary.json``, ``history.json``, ``design.json`` (the optimised design,
    :func:`jaxplat.io.save_design`), ``model.json``, ``plant.npz`` (6-mode reduced plant of
    the optimised design), ``plant_full.npz`` (every mode below 2 kHz), ``controller.npz``
    (``K``, ``K_initial``, ``tau``, ``N``) and the figures ``history.png``,
    ``frf_rwa_before_after.png``, ``frf_sensors_before_after.png``,
    ``geometry_before_after.png`` (and ``pareto.png``, ``pareto.json`` with
    ``optimize.pareto = true``).  docs/optimize.md describes every entry.
    """
    from . import io

    t_start = time.perf_counter()
    timings = {}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    get = lambda k: cfgmod.get(cfg, k)  # noqa: E731
    bar_quiet = bool(quiet or not get("optimize.progress"))
    base = cfgmod.design_from_config(cfg)
    prob, limits = make_problem(cfg, base)
    n_red = int(get("controller.n_modes"))
    m_, p_ = 8, 8
    K0 = dvf_gains(prob.N, m_, p_, float(get("optimize.initial_gain"))).astype(base.geometry.radius.dtype)
    params0 = init_params(base, K0, mode=get("optimize.mode"))
    if get("optimize.frozen"):
        params0 = params0.replace(frozen=True)
    timings["setup_s"] = time.perf_counter() - t_start
    log.info("optimize: objective %s, mode %s, %d design-model modes, tau = %.4g s, N = %d",
             prob.objective, params0.mode, prob.n_modes, prob.tau, prob.N)

    # no NaN at the (symmetric) start: value and gradient finite
    dt = base.geometry.radius.dtype
    v0, g0 = jax.jit(jax.value_and_grad(lambda p: _merit(p, jnp.zeros(7, dtype=dt), jnp.asarray(1.0, dtype=dt),
                                                         prob, limits)[0]))(params0)
    start_finite = bool(np.isfinite(float(v0)) and all(bool(jnp.all(jnp.isfinite(x)))
                                                       for x in jax.tree_util.tree_leaves(g0)))

    t0 = time.perf_counter()
    res = optimize(prob, limits, params0, steps=get("optimize.steps"), outer=get("optimize.outer"),
                   learning_rate=get("optimize.learning_rate"), gain_lr=get("optimize.gain_lr"),
                   lbfgs_steps=get("optimize.lbfgs_steps"), mu0=get("optimize.mu0"),
                   mu_max=get("optimize.mu_max"), quiet=bar_quiet)
    timings["optimisation_s"] = time.perf_counter() - t0

    J0, gv0, aux0 = evaluate_jit(res.design0, res.K0, prob, limits)
    J1, gv1, aux1 = evaluate_jit(res.design, res.K, prob, limits)
    pzt_lim = float(get("optimize.pzt_stress_limit"))
    cons0 = constraint_report(aux0, limits, prob.tau, pzt_lim, prob.stab_orders)
    cons1 = constraint_report(aux1, limits, prob.tau, pzt_lim, prob.stab_orders)

    stab_check = {}
    for tag, d_, k_ in (("initial", res.design0, res.K0), ("final", res.design, res.K)):
        m30 = design_model_jit(d_, 30)
        rho = {}
        for r in range(6, 31, 4):
            p_r = truncate(m30, r)[0]
            rho[str(r)] = float(np.max(np.abs(np.linalg.eigvals(np.asarray(
                closed_loop(sample(p_r, prob.tau, prob.N), k_, p_r.C))))))
        stab_check[tag] = dict(spectral_radius_by_truncation=rho,
                               frequencies_hz=_tolist(np.sqrt(np.asarray(m30.omega2[:30])) / (2 * np.pi)))

    t0 = time.perf_counter()
    refs = _open_refs(prob.paper, prob, n_red)
    met0 = _closed_loop_metrics(res.design0, res.K0, prob, refs, n_red)
    met1 = _closed_loop_metrics(res.design, res.K, prob, refs, n_red)
    timings["evaluation_s"] = time.perf_counter() - t0

    paper_ref = None
    if get("optimize.paper_reference"):
        from .pipeline import paper_problem, voltage_limited_design

        t0 = time.perf_counter()
        pp = paper_problem(prob.paper, n_modes=n_red, tau=prob.tau, N=prob.N, Q=get("controller.Q"),
                           R=get("controller.R"), rms=get("disturbance.rms"), f_max=get("disturbance.f_max"))
        res_v, r_scale = voltage_limited_design(pp, float(get("optimize.voltage_limit")),
                                                get("controller.steps"), get("controller.learning_rate"))
        paper_ref = dict(description="paper design, POF with the paper's weights and R scaled so that the "
                                     "worst 3-sigma voltage meets the voltage limit (pipeline.voltage_limited_design)",
                         R_scale=float(r_scale), **_closed_loop_metrics(prob.paper, res_v.K, prob, refs, n_red))
        timings["paper_reference_s"] = time.perf_counter() - t0

    grad = None
    if get("optimize.gradient_check"):
        t0 = time.perf_counter()
        grad = gradient_check(prob, limits, res.design, res.K, quiet=bar_quiet)
        timings["gradient_check_s"] = time.perf_counter() - t0
        log.info("gradient check: max relative error %.2e over %d entries", grad["max_rel_error"],
                 grad["n_entries"])

    pareto_res = None
    if get("optimize.pareto"):
        t0 = time.perf_counter()
        pareto_res = dict(
            batch=get("optimize.pareto_batch"), steps=get("optimize.pareto_steps"),
            voltage=_pareto_points(prob, limits, res, "voltage", _tolist(get("optimize.pareto_voltages")), get),
            mass=_pareto_points(prob, limits, res, "mass", _tolist(get("optimize.pareto_mass_ratios")), get,
                                scale=prob.mass_paper))
        timings["pareto_s"] = time.perf_counter() - t0
        (out / "pareto.json").write_text(json.dumps(pareto_res, indent=2))

    baseline = None
    if get("optimize.baseline"):
        t0 = time.perf_counter()
        baseline = scipy_baseline(prob, limits, params0, gain_lr=get("optimize.gain_lr"),
                                  learning_rate=get("optimize.learning_rate"),
                                  max_seconds=float(get("optimize.baseline_seconds")))
        timings["baseline_s"] = time.perf_counter() - t0

    # files
    from .statespace import reduced_plant

    red = reduced_plant(res.design, n_modes=n_red)
    full = reduced_plant(res.design, f_max_hz=2000.0)
    io.save_design(res.design, out / "design.json")
    io.export_json(res.design, out / "model.json")
    io.save_statespace(out / "plant.npz", red.plant, noise_psd=np.asarray(prob.W))
    io.save_statespace(out / "plant_full.npz", full.plant, noise_psd=np.asarray(prob.W))
    io.save_npz(out / "controller.npz", K=np.asarray(res.K), K_initial=np.asarray(res.K0),
                tau=np.asarray(prob.tau), N=np.asarray(prob.N))
    (out / "history.json").write_text(json.dumps(res.history))
    if get("output.plots"):
        t0 = time.perf_counter()
        _figures(out, prob, res, res.history, get("output.dpi"), pareto_res)
        timings["plots_s"] = time.perf_counter() - t0

    enforced_ok = all(v["satisfied"] for v in cons1.values() if v.get("enforced"))
    att1 = np.asarray(met1["reduced"]["attenuation_db"])
    targets = dict(constraints_satisfied=enforced_ok, no_nan_at_start=start_finite,
                   full_order_stable=met1["full_order"]["stable"])
    if paper_ref is not None:
        att_p = np.asarray(paper_ref["reduced"]["attenuation_db"])
        targets["attenuation_10db_more_every_sensor"] = bool(np.all(att1 >= att_p + 10.0))
        targets["attenuation_gain_db_vs_paper_50v"] = (att1 - att_p).tolist()
    if grad is not None:
        targets["gradient_within_1e-5"] = bool(grad["max_rel_error"] <= 1e-5)
    summary = dict(
        objective_name=prob.objective,
        objective_definition=("mean over the outputs of (closed-loop RMS / paper design's open-loop RMS)^2 "
                              f"on the {prob.n_modes}-mode design model"),
        mode=params0.mode, frozen=bool(params0.frozen),
        objective_initial=float(J0), objective_final=float(J1),
        objective_db_initial=float(10 * np.log10(float(J0))), objective_db_final=float(10 * np.log10(float(J1))),
        attenuation_db_initial=met0["reduced"]["attenuation_db"],
        attenuation_db_final=met1["reduced"]["attenuation_db"],
        attenuation_definition=("20 log10(paper design's open-loop sensor RMS / closed-loop sensor RMS), "
                                "6-mode reduced plant, 1 N RMS (0-1 kHz) white force at node 1 per axis, "
                                "as in the paper run; *_own: the design's own open/closed ratio"),
        attenuation_db_own_initial=met0["reduced"]["attenuation_db_own"],
        attenuation_db_own_final=met1["reduced"]["attenuation_db_own"],
        initial=met0, final=met1, paper_reference=paper_ref, stability_by_truncation=stab_check,
        constraints=cons1, constraints_initial=cons0,
        multipliers={k: float(v) for k, v in zip(CONSTRAINT_NAMES, res.lam, strict=True)}, penalty=res.mu,
        gradient_check=grad, pareto=pareto_res, baseline=baseline, targets=targets,
        design_initial=_design_summary(res.design0), design_final=_design_summary(res.design),
        frequencies_hz_initial=_tolist(aux0["f_hz"]), frequencies_hz_final=_tolist(aux1["f_hz"]),
        tau=prob.tau, N=prob.N, n_modes_design_model=prob.n_modes,
        load_case=dict(load_factor_g=float(get("optimize.load_factor")), force_n=prob.load,
                       directions=["x", "y", "z"], applied_at="node 1 (RWA centroid)"),
        mass_paper_kg=prob.mass_paper,
        steps=dict(adam=len(res.history["objective"]) - 0, outer=get("optimize.outer"),
                   lbfgs=get("optimize.lbfgs_steps")),
        timings=timings)
    summary["wall_time_s"] = time.perf_counter() - t_start
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
