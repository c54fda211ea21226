"""Design variables of the optimisation: the box, the unconstrained parameters, the map to a Design.

A bounded physical value ``x`` in ``[lo, hi]`` is ``lo + (hi - lo) sigmoid(theta)``;
:func:`to_design` maps :class:`Params` to a :class:`~jaxplat.design.Design`,
:func:`init_params` the other way (docs/optimize.md).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..design import (
    HORIZONTAL_BEAMS,
    N_ELEMENTS,
    N_FOLDED,
    PIEZO_BEAMS,
    VERTICAL_BEAMS,
    Design,
    static_field,
    validate_design,
)
from ..errors import ConfigError, DesignError

__all__ = ["Bounds", "Params", "default_bounds", "to_design", "design_of", "gains_of", "init_params"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Bounds:
    """Lower and upper bounds (SI) of every design-variable group: each a ``(lo, hi)`` pair.

    ``piezo_extent`` is the fraction of the beam *after* the patch start that the
    patch covers (so ``start + extent <= 1`` holds by construction).
    """

    width: tuple = static_field((0.012, 0.040))
    thickness: tuple = static_field((0.002, 0.010))
    vertical_length: tuple = static_field((0.003, 0.030))
    horizontal_length: tuple = static_field((0.025, 0.070))
    radius: tuple = static_field((0.030, 0.080))
    fold_angle: tuple = static_field((1.0, 2.6))
    piezo_thickness: tuple = static_field((0.1e-3, 2.0e-3))
    piezo_start: tuple = static_field((0.0, 0.5))
    piezo_extent: tuple = static_field((0.2, 1.0))
    split: tuple = static_field((0.1, 0.9))


def default_bounds() -> Bounds:
    """The default box (docs/optimize.md gives the reasoning)."""
    return Bounds()


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Params:
    """Unconstrained design variables (every leaf is real-valued, any value is valid).

    A bounded physical value ``x`` in ``[lo, hi]`` is ``lo + (hi - lo) sigmoid(theta)``;
    the POF gains are ``K = gain_scale * gains`` (for the robust problem,
    :mod:`jaxplat.optim.robust`, ``gains`` holds its controller's unconstrained
    parameters instead).  ``split`` (``()`` or None) is the electrode split fraction of
    the split layouts (``design.piezo.split``, box ``Bounds.split``); None: not a
    design variable (the base design's value is kept).  Shapes in ``symmetric`` mode (one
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

    ``gain_scale`` (scalar) is a leaf, not static metadata: it is computed from the
    start gains, so a static float would recompile every new start; it is held fixed
    (:func:`gains_of` stops its gradient).  ``mode``, ``bounds`` and ``frozen`` (True:
    the design leaves get no gradient, i.e. a gains-only optimisation) are static.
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
    gain_scale: jax.Array = 1.0
    split: jax.Array | None = None
    mode: str = static_field("symmetric")
    bounds: Bounds = static_field(Bounds())
    frozen: bool = static_field(False)

    def replace(self, **kw) -> Params:
        return dataclasses.replace(self, **kw)


_V_IDX = np.array([e - 1 for e in VERTICAL_BEAMS])
_H_IDX = np.array([e - 1 for e in HORIZONTAL_BEAMS])
# position class of each vertical beam (0 top, 1 middle, 2 bottom) and horizontal beam (0, 1)
_V_CLASS = np.array([(e - 1) // 8 for e in VERTICAL_BEAMS])
_H_CLASS = np.array([0 if e <= 8 else 1 for e in HORIZONTAL_BEAMS])
_P_CLASS = np.array([0 if b <= 8 else 1 for b in PIEZO_BEAMS])


_LEAF_NAMES = dict(width_v="design.sections.width (vertical beams)", width_h="design.sections.width (piezo beams)",
                   thickness_v="design.sections.thickness (vertical beams)",
                   thickness_h="design.sections.thickness (piezo beams)",
                   vertical_lengths="design.geometry.vertical_lengths",
                   horizontal_lengths="design.geometry.horizontal_lengths", radius="design.geometry.radius",
                   fold_angle="design.geometry.fold_angle", piezo_thickness="design.piezo.thickness",
                   piezo_start="design.piezo.start",
                   piezo_extent="design.piezo.extent / (1 - design.piezo.start)")
_BOX_NAMES = dict(width_v="width", width_h="width", thickness_v="thickness", thickness_h="thickness",
                  vertical_lengths="vertical_length", horizontal_lengths="horizontal_length", radius="radius",
                  fold_angle="fold_angle", piezo_thickness="piezo_thickness", piezo_start="piezo_start",
                  piezo_extent="piezo_extent")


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
    if params.split is not None:  # structural (None or a leaf), not a traced value
        pz = dataclasses.replace(pz, split=_box(params.split, b.split).astype(dt))
    return dataclasses.replace(base_design, geometry=geo, sections=sec, piezo=pz)



def design_of(params: Params, base_design: Design) -> Design:
    """:func:`to_design`, with the design leaves' gradient stopped when ``params.frozen``
    (a gains-only optimisation): what every problem's ``evaluate_params`` evaluates."""
    design = to_design(params, base_design)
    if params.frozen:
        # stop_gradient: gains-only optimisation, the design leaves must get no update
        design = jax.lax.stop_gradient(design)
    return design


def gains_of(params: Params):
    """The POF gains ``K`` (N, m, p), V/V."""
    # stop_gradient: gain_scale is a fixed normalisation, not a design variable; with a
    # zero gradient Adam leaves it exactly where it is.
    return params.gains * jax.lax.stop_gradient(params.gain_scale)


def init_params(design: Design, K, mode: str = "symmetric", bounds: Bounds | None = None,
                gain_scale: float | None = None, split: bool = False) -> Params:
    """Unconstrained parameters that reproduce ``design`` (and gains ``K``).

    ``split=True`` makes the electrode split fraction a design variable.

    Values on a bound are moved 0.1 % of the box width inside (e.g. the paper's full
    piezo coverage, start = 0 and extent = 1, becomes 0.0005 .. 0.9995), because a
    sigmoid never reaches its asymptotes.

    Raises:
        DesignError: a design value outside its box (``Bounds``; it would otherwise be
            silently clipped into it), or, in ``symmetric`` mode, a class whose members
            differ (it would otherwise be averaged: use ``mode="free"``).
    """
    if mode not in ("symmetric", "free"):
        raise ConfigError(f"mode must be 'symmetric' or 'free', got {mode!r}")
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
    for k, v in vals.items():
        lo, hi = box[k]
        v = np.asarray(v, dtype=np.float64)
        tol = 1e-9 * (hi - lo)
        if np.any(v < lo - tol) or np.any(v > hi + tol):
            raise DesignError(f"optimisation start: {_LEAF_NAMES[k]} = {np.round(v, 9).tolist()} lies outside its "
                              f"box [{lo:g}, {hi:g}] (optim.Bounds.{_BOX_NAMES[k]}); change the design or the bounds")
    if mode == "symmetric":
        members = dict(width_v=(w[_V_IDX], None), width_h=(w[_H_IDX], None), thickness_v=(t[_V_IDX], None),
                       thickness_h=(t[_H_IDX], None), vertical_lengths=(lv, "rows"),
                       horizontal_lengths=(lh, "rows"), radius=(rad, None), fold_angle=(fold, None),
                       piezo_thickness=(hp, _P_CLASS), piezo_start=(start, _P_CLASS),
                       piezo_extent=(efrac, _P_CLASS))
        for k, (x, c) in members.items():
            ref = vals[k]
            if c is None:
                spread = np.ptp(x)
            elif isinstance(c, str):
                spread = np.max(np.ptp(x, axis=0))
            else:
                spread = max(np.ptp(x[c == j]) for j in range(2))
            if spread > 1e-9 * max(np.max(np.abs(ref)), 1e-12):
                raise DesignError(f"optimisation start: {_LEAF_NAMES[k]} differs between the members of a class "
                                  f"(spread {spread:.3g}); symmetric mode shares one value per class: "
                                  "use optimize.mode = \"free\" or a symmetric design")
    K = jnp.asarray(K)
    if gain_scale is None:
        gain_scale = float(max(np.max(np.abs(np.asarray(K))), 1e-12))
    leaves = {k: jnp.asarray(_unbox(v, box[k]), dtype=dt) for k, v in vals.items()}
    if split:
        sp = float(np.asarray(design.piezo.split))
        if not b.split[0] <= sp <= b.split[1]:
            raise DesignError(f"optimisation start: design.piezo.split = {sp:g} lies outside its box "
                              f"[{b.split[0]:g}, {b.split[1]:g}] (optim.Bounds.split)")
        leaves["split"] = jnp.asarray(_unbox(sp, b.split), dtype=dt)
    return Params(**leaves, gains=(K / gain_scale).astype(dt), mode=mode, bounds=b,
                  gain_scale=jnp.asarray(float(gain_scale), dtype=dt))
