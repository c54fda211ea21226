"""The one periodic compensator form at the fast rate (docs/realistic_loop.md).

``u_j = Cc[l] xc_j + Dc[l] y(j Delta)``, ``xc_{j+1} = Ac[l] xc_j + Bc[l] y(j Delta)``,
``l = j mod N``.  The closed loop with a plant is :func:`jaxplat.control.loop.closed_loop_periodic`;
the controller structures are in :mod:`jaxplat.control.controllers`.  Re-exported by
:mod:`jaxplat.control.loop`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import ConfigError

__all__ = ["Compensator", "delay_compensator", "scale_compensator"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Compensator:
    """N-periodic discrete compensator at the fast rate ``Delta = tau / N``.

    ``u_j = Cc[l] xc_j + Dc[l] y_j``, ``xc_{j+1} = Ac[l] xc_j + Bc[l] y_j``, ``l = j mod N``.

    Attributes:
        Ac: (N, nc, nc);  Bc: (N, nc, p);  Cc: (N, m, nc);  Dc: (N, m, p) (V per sensor V).
        tau: () output period, s.
    """

    Ac: jax.Array
    Bc: jax.Array
    Cc: jax.Array
    Dc: jax.Array
    tau: jax.Array

    @property
    def N(self) -> int:
        return self.Ac.shape[0]

    @property
    def n_states(self) -> int:
        return self.Ac.shape[1]


def delay_compensator(comp: Compensator, steps: int = 1) -> Compensator:
    """The compensator with its output delayed by ``steps`` fast steps (computation time).

    A shift register ``d^1 .. d^steps`` (m states each) holds the outputs already
    computed: ``d^1_{j+1} = Cc[l] xc_j + Dc[l] y_j``, ``d^{i+1}_{j+1} = d^i_j``,
    ``u_j = d^steps_j``.  The result has ``Dc = 0``.  ``steps = N`` is a delay of one tau.
    """
    steps = int(steps)
    if steps < 0:
        raise ConfigError(f"steps must be >= 0, got {steps}")
    if steps == 0:
        return comp
    N, nc, p = comp.Bc.shape
    m = comp.Cc.shape[1]
    nd = m * steps
    dt = comp.Ac.dtype
    shift = jnp.asarray(np.eye(nd, k=-m), dtype=dt)  # d^{i+1} <- d^i
    Ac = jnp.zeros((N, nc + nd, nc + nd), dtype=dt)
    Ac = Ac.at[:, :nc, :nc].set(comp.Ac).at[:, nc:nc + m, :nc].set(comp.Cc)
    Ac = Ac.at[:, nc:, nc:].set(jnp.broadcast_to(shift, (N, nd, nd)))
    Bc = jnp.zeros((N, nc + nd, p), dtype=dt).at[:, :nc].set(comp.Bc).at[:, nc:nc + m].set(comp.Dc)
    Cc = jnp.zeros((N, m, nc + nd), dtype=dt).at[:, :, nc + nd - m:].set(jnp.eye(m, dtype=dt))
    Dc = jnp.zeros((N, m, p), dtype=dt)
    return Compensator(Ac=Ac, Bc=Bc, Cc=Cc, Dc=Dc, tau=comp.tau)


def scale_compensator(comp: Compensator, factor) -> Compensator:
    """The compensator with every gain multiplied by ``factor`` (its output scaled)."""
    return dataclasses.replace(comp, Cc=comp.Cc * factor, Dc=comp.Dc * factor)
