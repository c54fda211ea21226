"""The plant side of the structured synthesis (:mod:`jaxplat.control.structured`): design loops.

A :class:`DesignLoop` is a sampled plant (a :class:`~jaxplat.control.sampling.FastSystem` with the
shaped disturbance) in its balanced modal coordinates, with the open-loop RMS of ``z``; a leading
axis stacks several platforms (nominal first, then e.g. scattered samples; the same state count).
:func:`truncate_loop` keeps the most significant modes by a per-mode Hankel measure
(:func:`mode_significance`).  Pure JAX but for the concrete mode selection.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import DesignError
from .synthesis import balanced

__all__ = ["DesignLoop", "design_loop", "mode_significance", "truncate_loop", "stack_loops"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DesignLoop:
    """A sampled plant in balanced coordinates (optionally a stack of platforms, leading axis).

    Attributes:
        phi: (n, n); gam: (n, m); qd: (n, n) per-step noise covariance; c: (p, n) sensor
        rows; cz: (r, n) and dzu: (r, m) performance rows (sensors p, RWA 3, base 3);
        z_open: (r,) open-loop RMS of ``z``; delta: () fast step, s.
    """

    phi: jax.Array
    gam: jax.Array
    qd: jax.Array
    c: jax.Array
    cz: jax.Array
    dzu: jax.Array
    z_open: jax.Array
    delta: jax.Array


def design_loop(fs, z_open) -> DesignLoop:
    """:class:`DesignLoop` of a :class:`~jaxplat.control.sampling.FastSystem` (shaped disturbance,
    ``noise="continuous"``) and its open-loop ``z`` RMS ((r,), e.g. ``loop_response`` of a zero
    compensator)."""
    phi, gam, qd, c, cz = balanced(fs)
    return DesignLoop(phi=phi, gam=gam, qd=0.5 * (qd + qd.T), c=c, cz=cz, dzu=jnp.asarray(fs.Dzu),
                      z_open=jnp.asarray(z_open), delta=jnp.asarray(fs.delta))


def mode_significance(loop: DesignLoop, n_modes: int, u_ref: float = 1.0):
    """Per-mode Hankel measure of a :class:`DesignLoop` whose first ``2 n_modes`` states are
    ``[q; qdot]`` of ``n_modes`` modes (the evaluation plant's order; concrete).

    Mode ``i`` is the 2-state block ``(i, n_modes + i)``: ``sqrt(lambda_max(P_i Q_i))`` of its
    discrete gramians, inputs ``[u_ref Gamma_i, Qd_i^(1/2)]`` (the actuators at ``u_ref`` V per
    step and the disturbance), outputs the ``z`` rows over their open-loop RMS and the sensor
    rows over their largest ``Cz`` counterpart's RMS.

    Returns:
        (n_modes,) measures (dimensionless).
    """
    import scipy.linalg as sla

    phi, gam, qd = (np.asarray(x) for x in (loop.phi, loop.gam, loop.qd))
    cz, c, z0 = np.asarray(loop.cz), np.asarray(loop.c), np.asarray(loop.z_open)
    p = c.shape[0]
    r = int(n_modes)
    out = np.zeros(r)
    for i in range(r):
        ix = [i, r + i]
        a = phi[np.ix_(ix, ix)]
        qb = float(u_ref) ** 2 * gam[ix] @ gam[ix].T + qd[np.ix_(ix, ix)]
        rows = np.concatenate([cz[:, ix] / z0[:, None], c[:, ix] / z0[:p, None]], axis=0)
        P = sla.solve_discrete_lyapunov(a, qb)
        Q = sla.solve_discrete_lyapunov(a.T, rows.T @ rows)
        out[i] = float(np.sqrt(np.max(np.abs(np.linalg.eigvals(P @ Q)))))
    return out


def truncate_loop(loop: DesignLoop, n_modes: int, keep: int, u_ref: float = 1.0):
    """The design model: ``loop`` with only its ``keep`` most significant modes
    (:func:`mode_significance`); the states after the modes (AA filter, shaping filter) are all
    kept.  The principal sub-matrices of ``Phi``, ``Qd`` and the matching rows / columns are
    taken (the dropped modes' one-step coupling of the kept filter states is neglected: the
    result must be checked on the full loop).

    Returns:
        ``(DesignLoop, kept mode indices)``.
    """
    r = int(n_modes)
    keep = int(keep)
    if keep >= r:
        return loop, np.arange(r)
    if keep < 1:
        raise DesignError(f"truncate_loop: keep must be >= 1, got {keep}")
    hs = mode_significance(loop, r, u_ref)
    modes = np.sort(np.argsort(-hs)[:keep])
    n = loop.phi.shape[0]
    idx = np.concatenate([modes, r + modes, np.arange(2 * r, n)])
    return DesignLoop(phi=loop.phi[np.ix_(idx, idx)], gam=loop.gam[idx], qd=loop.qd[np.ix_(idx, idx)],
                      c=loop.c[:, idx], cz=loop.cz[:, idx], dzu=loop.dzu, z_open=loop.z_open,
                      delta=loop.delta), modes


def stack_loops(loops) -> DesignLoop:
    """One :class:`DesignLoop` with a leading platform axis (same state count each).

    Raises:
        DesignError: the loops' shapes differ.
    """
    shapes = {tuple(x.shape for x in jax.tree_util.tree_leaves(lp)) for lp in loops}
    if len(shapes) != 1:
        raise DesignError(f"stack_loops: the platforms' state counts differ ({sorted(shapes)})")
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *loops)
