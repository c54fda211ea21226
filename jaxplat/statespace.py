"""Reduced modal state-space model of the platform (paper Sec. 4.2, Eq. 39-47).

The plant is ``x' = A x + B u + E w``, ``y = C x`` with modal state
``x = [eta, eta_dot]`` (mass-normalised modal coordinates, m*sqrt(kg) and their
rates), actuator voltages ``u`` (V), disturbance forces ``w`` at node 1 (N) and
sensor voltages ``y`` (V).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

__all__ = ["Plant"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Plant:
    """Continuous-time LTI plant ``x' = A x + B u + E w, y = C x``.

    Attributes:
        A: (n, n) state matrix, 1/s.
        B: (n, m) actuator input matrix (per volt).
        C: (p, n) sensor output matrix (volts per state unit).
        E: (n, q) disturbance input matrix (per newton).
    """

    A: jax.Array
    B: jax.Array
    C: jax.Array
    E: jax.Array

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        return self.B.shape[1]

    @property
    def n_outputs(self) -> int:
        return self.C.shape[0]

    @property
    def n_disturbances(self) -> int:
        return self.E.shape[1]


def modal_plant(omega, zeta, b_modal, c_modal, e_modal) -> Plant:
    """Assemble a modal plant from per-mode data.

    Args:
        omega: (r,) natural frequencies, rad/s.
        zeta: (r,) modal damping ratios.
        b_modal: (r, m) modal actuator participation ``Phi^T h``.
        c_modal: (p, r) modal sensor rows ``P^T Phi`` (acting on modal velocities, Eq. 47).
        e_modal: (r, q) modal disturbance participation ``Phi^T B_f``.

    Returns:
        A :class:`Plant` with state ``[eta, eta_dot]`` (2r states).
    """
    r = omega.shape[0]
    z = jnp.zeros((r, r), dtype=omega.dtype)
    a = jnp.block([[z, jnp.eye(r, dtype=omega.dtype)], [-jnp.diag(omega**2), -jnp.diag(2 * zeta * omega)]])
    b = jnp.concatenate([jnp.zeros_like(b_modal), b_modal], axis=0)
    e = jnp.concatenate([jnp.zeros_like(e_modal), e_modal], axis=0)
    c = jnp.concatenate([jnp.zeros_like(c_modal), c_modal], axis=1)
    return Plant(A=a, B=b, C=c, E=e)
