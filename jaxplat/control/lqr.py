"""Discrete-time LQR (structured doubling) and the full-state LQR baseline.

Used by :mod:`jaxplat.control.pof` (the Werner-Furuta deviation term's state feedback) and by
the paper run's full-state bound.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..plant.statespace import Plant
from .riccati import dare, dare_gain
from .sampling import zoh

__all__ = ["dlqr", "state_feedback_lqr"]


def dlqr(Phi, Gamma, Q, R, S=None, *, iters: int = 64):
    """Discrete-time LQR: ``u = -F x`` minimising ``sum x^T Q x + 2 x^T S u + u^T R u``.

    Same convention and result as ``control.dlqr(Phi, Gamma, Q, R, S)`` (python-control
    returns ``K`` with ``u = -K x``).  Pure JAX: the DARE is :func:`jaxplat.control.riccati.dare`
    (structured doubling to convergence, one Newton step, implicit derivatives).

    Args:
        Phi: (n, n) discrete state matrix.
        Gamma: (n, m) discrete input matrix.
        Q: (n, n) state weight (symmetric PSD).
        R: (m, m) input weight (symmetric PD).
        S: optional (n, m) cross weight.
        iters: ignored (kept for callers of the former fixed-count doubling).

    Returns:
        ``(F, P)``: gain (m, n) with closed loop ``Phi - Gamma F`` and the DARE
        solution (n, n); the optimal cost from ``x0`` is ``x0^T P x0``.
    """
    Phi = jnp.asarray(Phi)
    Gamma = jnp.asarray(Gamma)
    Q = jnp.asarray(Q)
    R = jnp.asarray(R)
    n, m = Gamma.shape
    if S is None:
        S = jnp.zeros((n, m), dtype=jnp.result_type(Phi, Gamma, Q, R))
    return _dlqr(Phi, Gamma, Q, R, jnp.asarray(S))


@jax.jit
def _dlqr(Phi, Gamma, Q, R, S):
    p = dare(Phi, Gamma, Q, R, S)
    return dare_gain(Phi, Gamma, R, S, p), p


@jax.jit


@jax.jit
def state_feedback_lqr(plant: Plant, dt, Q, R):
    """Full-state discrete LQR at rate ``dt`` (baseline / lower bound), ``u = -F x``.

    ZOH-samples the plant at ``dt`` and solves :func:`dlqr` with the per-sample weights
    ``Q, R`` (the same sampled cost as :func:`pof_cost`).  With ``dt = Delta`` its
    optimal cost ``trace(P X0)`` is a lower bound of every POF cost with the same
    ``Q, R`` (no deviation term): POF is one particular policy of the Delta system.

    Args:
        plant: continuous plant.
        dt: sampling interval, s.
        Q: (n, n) state weight; R: (m, m) input weight.

    Returns:
        ``(F, P)``: (m, n) gain and (n, n) DARE solution.
    """
    phi, gam = zoh(plant.A, plant.B, dt)
    return dlqr(phi, gam, Q, R)
