"""Discrete-time LQR (structured doubling) and the full-state LQR baseline.

Used by :mod:`jaxplat.control.pof` (the Werner-Furuta deviation term's state feedback) and by
the paper run's full-state bound.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from ..plant.statespace import Plant
from .sampling import zoh

__all__ = ["dlqr", "state_feedback_lqr"]


def _dare_sda(A, B, Q, R, iters):
    """Stabilising solution of the DARE by the structured doubling algorithm.

    ``P = A^T P A - A^T P B (R + B^T P B)^{-1} B^T P A + Q`` (no cross term).
    Chu, Fan, Lin, Wang (2004): ``A_0 = A, G_0 = B R^{-1} B^T, H_0 = Q``;
    ``A_{k+1} = A_k (I + G_k H_k)^{-1} A_k``,
    ``G_{k+1} = G_k + A_k (I + G_k H_k)^{-1} G_k A_k^T``,
    ``H_{k+1} = H_k + A_k^T H_k (I + G_k H_k)^{-1} A_k``;  ``H_k -> P`` quadratically
    (error ~ rho(A - B F)^{2^{k+1}}).
    """
    n = A.shape[0]
    eye = jnp.eye(n, dtype=A.dtype)
    G = B @ jnp.linalg.solve(R, B.T)
    G = 0.5 * (G + G.T)

    def body(_, carry):
        a, g, h = carry
        w = eye + g @ h
        wa = jnp.linalg.solve(w, a)  # W^{-1} A
        wg = jnp.linalg.solve(w, g)  # W^{-1} G
        a_new = a @ wa
        g_new = g + a @ wg @ a.T
        h_new = h + a.T @ h @ wa
        return a_new, 0.5 * (g_new + g_new.T), 0.5 * (h_new + h_new.T)

    _, _, h = jax.lax.fori_loop(0, iters, body, (A, G, Q))
    return h


def dlqr(Phi, Gamma, Q, R, S=None, *, iters: int = 64):
    """Discrete-time LQR: ``u = -F x`` minimising ``sum x^T Q x + 2 x^T S u + u^T R u``.

    Same convention and result as ``control.dlqr(Phi, Gamma, Q, R, S)`` (python-control
    returns ``K`` with ``u = -K x``).  Pure JAX (jit/vmap/grad through the unrolled
    iterations): the DARE is solved by the structured doubling algorithm with a fixed
    number of doublings ``iters`` (64 covers closed-loop spectral radii up to
    ``1 - 1e-15``), after normalising ``Q, S, R`` by ``||Q|| + ||R||`` (the gain is
    invariant to a common scale; this keeps ``Q = 1e12 I`` harmless).

    Args:
        Phi: (n, n) discrete state matrix.
        Gamma: (n, m) discrete input matrix.
        Q: (n, n) state weight (symmetric PSD).
        R: (m, m) input weight (symmetric PD).
        S: optional (n, m) cross weight.
        iters: number of doubling steps (static).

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
    return _dlqr(Phi, Gamma, Q, R, jnp.asarray(S), iters=int(iters))


@functools.partial(jax.jit, static_argnames=("iters",))
def _dlqr(Phi, Gamma, Q, R, S, *, iters):
    scale = jnp.linalg.norm(Q) + jnp.linalg.norm(R)
    qs, rs, ss = Q / scale, R / scale, S / scale
    rinv_st = jnp.linalg.solve(rs, ss.T)  # R^{-1} S^T
    a_ = Phi - Gamma @ rinv_st
    q_ = qs - ss @ rinv_st
    q_ = 0.5 * (q_ + q_.T)
    p = _dare_sda(a_, Gamma, q_, rs, iters)
    f = jnp.linalg.solve(rs + Gamma.T @ p @ Gamma, Gamma.T @ p @ Phi + ss.T)
    return f, p * scale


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
