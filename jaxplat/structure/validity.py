"""Whether a design describes a platform that can be built: the one validity rule.

:func:`jaxplat.design.validate_design` checks each leaf on its own (shapes, signs,
fractions); :func:`check_platform` adds what only the assembled geometry shows: no two
nodes closer than :data:`MIN_NODE_DISTANCE`, no element shorter than
:data:`MIN_ELEMENT_LENGTH`, and no two neighbouring folded beams overlapping
(:func:`jaxplat.structure.clearance.hard_clearance` > 0).  Every path that turns outside
data into a design (a configuration, ``--set``, a ``design.json`` read back from disk)
calls :func:`check_platform`, so they accept and refuse the same designs.
"""

from __future__ import annotations

import numpy as np

from ..design import Design, validate_design
from ..errors import DesignError

__all__ = ["check_platform", "MIN_NODE_DISTANCE", "MIN_ELEMENT_LENGTH"]

#: Smallest distance between two nodes of the frame, m.
MIN_NODE_DISTANCE = 1e-5
#: Shortest finite element, m.
MIN_ELEMENT_LENGTH = 1e-5


def check_platform(design: Design) -> Design:
    """Check a concrete design (:func:`~jaxplat.design.validate_design` and the geometry).

    Returns:
        The design, unchanged.

    Raises:
        DesignError: naming the check and the values that fail it.
    """
    from .clearance import hard_clearance
    from .frame import element_data

    validate_design(design)
    data = element_data(design)
    xyz = np.asarray(data["xyz"], dtype=np.float64)
    dist = np.linalg.norm(xyz[:, None, :] - xyz[None, :, :], axis=-1) + np.eye(len(xyz))
    if not np.all(np.isfinite(dist)) or np.min(dist) < MIN_NODE_DISTANCE:
        i, j = np.unravel_index(int(np.argmin(np.where(np.isfinite(dist), dist, -1.0))), dist.shape)
        raise DesignError(f"design.geometry: nodes {i + 1} and {j + 1} are {dist[i, j]:.3g} m apart (at least "
                          f"{MIN_NODE_DISTANCE:g} m needed): the geometry collapses (check radius, fold_angle, "
                          "rwa_height and the segment lengths)")
    L = np.asarray(data["L"], dtype=np.float64)
    if not np.all(np.isfinite(L)) or np.min(L) < MIN_ELEMENT_LENGTH:
        i = int(np.argmin(np.where(np.isfinite(L), L, -1.0)))
        raise DesignError(f"design.geometry: element {i + 1} has length {L[i]:.3g} m (at least "
                          f"{MIN_ELEMENT_LENGTH:g} m needed): the geometry collapses (check radius, fold_angle "
                          "and the segment lengths)")
    clr = hard_clearance(design, xyz)
    if not clr > 0:
        raise DesignError(f"design.geometry / design.sections: neighbouring folded beams overlap (beam clearance "
                          f"{clr * 1e3:.3g} mm; jaxplat.structure.clearance): check radius, fold_angle, the "
                          "horizontal lengths and the section sizes")
    return design
