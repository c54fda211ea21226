"""Small numerical building blocks shared by the solvers.

* :func:`ks_max` / :func:`soft_min`: smooth (log-sum-exp) maximum and minimum;
* :func:`decay_rates`: decay rates of a discrete-time matrix with a NaN-free JVP;
* :func:`tree_select`: accept or reject a step of a PyTree (the non-finite-step
  rejection of every gradient loop of the package goes through it).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

__all__ = ["ks_max", "soft_min", "decay_rates", "tree_select", "tree_all_finite", "accept_or_backtrack"]


def ks_max(x, rho):
    """Kreisselmeier-Steinhauser smooth maximum ``max(x) + log(sum exp(rho (x - max))) / rho``.

    Over-estimates the maximum by at most ``ln(n) / rho``.  The shift uses
    ``stop_gradient`` of the maximum: the value does not depend on the shift, only
    its round-off does, so its derivative is (exactly) zero and need not be traced.
    """
    x = jnp.ravel(x)
    m = jax.lax.stop_gradient(jnp.max(x))
    return m + jnp.log(jnp.sum(jnp.exp(rho * (x - m)))) / rho


def soft_min(x, t):
    """Smooth minimum ``-t log(sum exp(-x / t))`` (under-estimates by at most ``t ln(n)``).

    Same ``stop_gradient`` shift as :func:`ks_max` (value independent of it).
    """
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
    # an eigenvalue at 0 (e.g. a delay register's) decays infinitely fast: no derivative
    # (0 / 0 otherwise); double where so that the unused branch stays finite
    pos = mod2 > jnp.finfo(mod2.dtype).tiny
    dsigma = -jnp.real(jnp.conj(w) * dw) / jnp.where(pos, mod2, 1.0) / tau
    return sigma, jnp.where(ok & pos, dsigma, 0.0)


def tree_select(ok, new, old):
    """``new`` where the scalar boolean ``ok`` holds, else ``old``, leaf by leaf (jit/vmap-safe)."""
    return jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new, old)


def tree_all_finite(tree):
    """Scalar boolean: every entry of every leaf is finite."""
    return jax.tree_util.tree_reduce(lambda acc, x: acc & jnp.all(jnp.isfinite(x)), tree, jnp.asarray(True))


def accept_or_backtrack(ok, new, old, scale, grow: float):
    """The step-rejection rule of every gradient loop of the package.

    Where ``ok`` (a scalar boolean: the candidate point is finite / inside the stable
    region) the PyTree ``new`` is taken and the step scale grows towards 1 by ``grow``;
    otherwise ``old`` is kept and the step scale is halved.

    Returns:
        ``(tree, scale)``.
    """
    return tree_select(ok, new, old), jnp.where(ok, jnp.minimum(scale * grow, 1.0), scale * 0.5)
