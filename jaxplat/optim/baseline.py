"""SciPy baseline of the optimiser: L-BFGS-B with finite differences (and with the exact gradient).

Kept in the package (not in ``benchmarks/``) because ``optimize.baseline = true`` is a
configuration key of ``jaxplat run optimize``; ``benchmarks/optimize_bench.py`` calls it too.
"""

from __future__ import annotations

import math
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
import scipy.optimize as so

from .params import Params
from .problem import CONSTRAINT_NAMES, Limits, Problem
from .solver import adam_chain, make_step, merit

__all__ = ["scipy_baseline"]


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
    dt = prob.base.geometry.radius.dtype
    lam = jnp.zeros(len(CONSTRAINT_NAMES), dtype=dt)
    mu_j = jnp.asarray(mu, dtype=dt)
    vec0, unflat = _flatten_params(params0)
    f_jit = jax.jit(lambda p: merit(p, lam, mu_j, prob, limits)[0])
    vg_jit = jax.jit(jax.value_and_grad(lambda p: merit(p, lam, mu_j, prob, limits)[0]))
    jax.block_until_ready(f_jit(params0))
    jax.block_until_ready(vg_jit(params0))
    sched = optax.cosine_decay_schedule(learning_rate, max(adam_steps, 1), alpha=0.05)
    step = jax.jit(make_step(prob, sched, gain_lr))
    carry = (params0, params0, adam_chain().init(params0), jnp.asarray(0),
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
