"""Beam-to-beam clearance of the four folded beams (a geometric design constraint).

Each folded beam is five straight segments (vertical, horizontal, vertical, horizontal,
vertical; :func:`jaxplat.structure.frame.node_coordinates`).  A shape optimiser that turns the
fold angle, lengthens the horizontal segments or shrinks the radius can make
neighbouring beams interpenetrate; the FE model would not notice.  The clearance is

    c = min over points p of beam k, q of beam l != k of  |p - q| - r_p - r_q,

with the points spaced evenly along every segment's centre line and ``r`` the
half-diagonal of the segment's aluminium section, ``sqrt(w^2 + t^2) / 2`` (a
conservative radius: the section fits in that circle, PZT layers excluded).  The
sampling spacing is ``L / (n - 1)``; between two sample points the true distance can be
smaller by at most ``spacing / 2`` per side, so ``n`` is chosen so that the spacing is
well below the clearances of interest (default 17 points: 1.8 mm on the paper's 29 mm
segments).  A soft minimum (softness ``soft`` m) keeps it differentiable.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..design import N_FOLDED, Design
from ..kernels.numerics import soft_min
from .frame import mesh, node_coordinates

__all__ = ["beam_clearance", "clearance_points", "clearance_gaps", "hard_clearance"]

# paper node index (0-based) of the ends of segment s of folded beam k: top, 6, 10, 14, 18, 22
_CHAIN = np.array([[1 + k, 5 + k, 9 + k, 13 + k, 17 + k, 21 + k] for k in range(N_FOLDED)])
# element (0-based) of segment s of folded beam k (1+k, 5+k, 9+k, 13+k, 17+k)
_ELEM = np.array([[k, 4 + k, 8 + k, 12 + k, 16 + k] for k in range(N_FOLDED)])


def clearance_points(design: Design, n: int = 17, *, xyz=None, xp=jnp):
    """Centre-line points and section radii: ``(points (4, 5 n, 3) m, radius (4, 5 n) m)``.

    ``xyz``: the paper's 25 node coordinates when already known (else computed);
    ``xp``: the array namespace (``jax.numpy``, or ``numpy`` for a concrete check).
    """
    xyz = node_coordinates(design, mesh(1)) if xyz is None else xp.asarray(xyz)[:25]
    t = xp.linspace(0.0, 1.0, n, dtype=xyz.dtype)
    a = xyz[_CHAIN[:, :-1]]  # (4, 5, 3)
    b = xyz[_CHAIN[:, 1:]]
    pts = a[:, :, None, :] + (b - a)[:, :, None, :] * t[None, None, :, None]  # (4, 5, n, 3)
    w = xp.asarray(design.sections.width)[_ELEM]
    h = xp.asarray(design.sections.thickness)[_ELEM]
    r = 0.5 * xp.sqrt(w * w + h * h)  # (4, 5)
    return pts.reshape(N_FOLDED, 5 * n, 3), xp.repeat(r, n, axis=1)


def clearance_gaps(pts, r, xp=jnp):
    """Every surface-to-surface gap between points of different folded beams, m (flat)."""
    gaps = []
    for k in range(N_FOLDED):
        for l in range(k + 1, N_FOLDED):
            d = xp.sqrt(xp.sum((pts[k][:, None, :] - pts[l][None, :, :]) ** 2, axis=-1) + 1e-30)
            gaps.append(d - r[k][:, None] - r[l][None, :])
    return xp.concatenate([g.ravel() for g in gaps])


def beam_clearance(design: Design, n: int = 17, soft: float = 1e-5):
    """Smallest surface-to-surface clearance between different folded beams, m (module docstring).

    Negative when two beams' (conservative) envelopes overlap.  Pure JAX, differentiable.
    """
    pts, r = clearance_points(design, n)
    return soft_min(clearance_gaps(pts, r), soft)


def hard_clearance(design: Design, xyz=None, n: int = 17) -> float:
    """The exact (not smoothed) minimum of the gaps, in NumPy: a concrete check of a design
    (``jaxplat.structure.validity.check_platform`` refuses a design whose beams overlap).  ``xyz`` as in
    :func:`clearance_points`."""
    pts, r = clearance_points(design, n, xyz=None if xyz is None else np.asarray(xyz, dtype=np.float64), xp=np)
    return float(np.min(clearance_gaps(np.asarray(pts, dtype=np.float64), np.asarray(r, dtype=np.float64), np)))
