"""Central-difference (Richardson-extrapolated) check of the optimiser's whole gradient."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from ..design import Design
from ..runtime.process import Progress
from .problem import (
    CONSTRAINT_NAMES,
    Limits,
    Problem,
    control_part,
    design_part,
    evaluate,
    evaluate_jit,
)

__all__ = ["gradient_check"]


def _leaf_names(tree, prefix):
    paths = jax.tree_util.tree_flatten_with_path(tree)[0]
    return [prefix + jax.tree_util.keystr(p) for p, _ in paths]


_CHECK_OUTPUTS = ("log_objective", *CONSTRAINT_NAMES)


def _check_vector(J, g):
    return jnp.concatenate([jnp.log(J)[None], g])


def _central(value, li, x, xa, j, hh):
    xp = xa.reshape(-1).copy()
    xm = xp.copy()
    xp[j] += hh
    xm[j] -= hh
    fp = value(li, jnp.asarray(xp.reshape(xa.shape), dtype=x.dtype))
    fm = value(li, jnp.asarray(xm.reshape(xa.shape), dtype=x.dtype))
    return (fp - fm) / (2 * hh)


def gradient_check(prob: Problem, limits: Limits, design: Design, K, *, rel_step: float = 1e-3,
                   floor: float = 1e-4, quiet: bool = True) -> dict:
    """Central-difference check of the Jacobian of ``[log J, g]`` w.r.t. every design leaf and every gain.

    ``F(design, K) = [log J, g_1 .. g_7]`` (8 outputs; ``log J`` is what the optimiser
    differentiates).  The reverse-mode Jacobian (``jax.jacrev`` through the whole
    pipeline) is compared with central differences for every scalar entry ``x_j`` of
    every leaf of the :class:`~jaxplat.design.Design` (materials, RWA and damping
    included) and every entry of ``K``.  Entry scale ``s_j = max(|x_j|, 1e-3 max|leaf|)``,
    step ``h = rel_step * s_j`` (piezo start/extent: at most a quarter of the distance to
    the edge of ``0 <= start``, ``start + extent <= 1``, where the patch is clipped to its
    beam, a kink); the central differences at ``h`` and ``h/2`` are
    Richardson-extrapolated, ``fd = (4 D(h/2) - D(h)) / 3``.  The finite differences of
    the gains reuse the design's model (it does not depend on ``K``).

    Errors are measured on scaled sensitivities ``a = s_j dF_o/dx_j``:
    ``rel = |a_ad - a_fd| / max(|a_ad|, |a_fd|, floor * S_o)`` with ``S_o`` the largest
    ``|a_ad|`` of output o (sensitivities below ``floor`` of the largest are judged
    against ``floor * S_o``).

    Finite differences have their own error: round-off ``noise_o / h`` (``noise_o``,
    the change of output o under a 1e-13 relative perturbation of every input, is
    ~1e-11 for ``log J`` and ~1e-9 for the decay rate, whose eigenvalues are divided
    by tau) plus truncation (estimated by ``|D(h/2) - D(h)| / 3``).  An entry is
    *resolved* when that estimate is below 1e-6 of the compared magnitude.

    Headline ``max_rel_error``: the largest over the 8 outputs of the norm-wise
    relative error of that output's whole gradient, ``||a_ad - a_fd||_2 / ||a_ad||_2``
    over all entries (scaled sensitivities).  Also ``max_rel_error_entrywise_resolved``
    (largest entry-wise error among resolved entries; ``per_output``/``per_leaf`` give
    where), ``max_rel_error_entrywise_all`` (over every entry, dominated by
    finite-difference noise on negligible sensitivities) and ``n_unresolved``.

    Returns:
        dict with the errors above, ``normwise_rel_error`` per output, ``n_entries``,
        ``worst`` (leaf, index, output, ad, fd), ``noise``, ``seconds``.
    """
    t0 = time.perf_counter()

    def F(d, k):
        J, g, _ = evaluate(d, k, prob, limits)
        return _check_vector(J, g)

    def Fj(d, k):
        J, g, _ = evaluate_jit(d, k, prob, limits)
        return _check_vector(J, g)

    jd, jk = jax.jit(jax.jacrev(F, argnums=(0, 1)))(design, K)

    @jax.jit
    def FK(model, gd, k):
        J, gc, _ = control_part(model, design, k, prob, limits)
        return _check_vector(J, jnp.stack([gc[0], gc[1], gd[0], gd[1], gd[2], gd[3], gc[2]]))

    model, gd, _ = jax.jit(lambda d: design_part(d, prob, limits))(design)
    names = _leaf_names(design, "design") + ["K"]
    leaves_d, treedef = jax.tree_util.tree_flatten(design)
    jac_leaves = jax.tree_util.tree_leaves(jd) + [jk]
    x_leaves = list(leaves_d) + [K]
    n_out = len(_CHECK_OUTPUTS)
    # round-off level of every output
    f0 = np.asarray(Fj(design, K))
    rng = np.random.default_rng(0)
    noise = np.zeros(n_out)
    for _ in range(3):
        pert = [jnp.asarray(np.asarray(x) * (1 + 1e-13 * rng.standard_normal(np.shape(x))), dtype=x.dtype)
                for x in x_leaves]
        d_p = jax.tree_util.tree_unflatten(treedef, pert[:-1])
        noise = np.maximum(noise, np.abs(np.asarray(Fj(d_p, pert[-1])) - f0))
    noise = np.maximum(noise, 1e-15 * np.maximum(np.abs(f0), 1.0))

    def scales(xa):
        lmax = float(np.max(np.abs(xa))) if xa.size else 0.0
        return np.maximum(np.maximum(np.abs(xa.reshape(-1)), 1e-3 * lmax), 1e-300)

    S = np.zeros(n_out)
    for x, jl in zip(x_leaves, jac_leaves, strict=True):
        xa = np.asarray(x, dtype=np.float64)
        if xa.size:
            a = np.abs(np.asarray(jl).reshape(n_out, -1)) * scales(xa)[None, :]
            S = np.maximum(S, a.max(axis=1))

    def value(li, x_new):
        if li < len(leaves_d):
            ls = list(leaves_d)
            ls[li] = x_new
            return np.asarray(Fj(jax.tree_util.tree_unflatten(treedef, ls), K))
        return np.asarray(FK(model, gd, x_new))

    worst: dict = dict(rel_error=0.0)
    worst_all = 0.0
    n_unres = 0
    sq_diff = np.zeros(n_out)
    sq_ad = np.zeros(n_out)
    per_leaf = {}
    per_out = np.zeros(n_out)
    per_out_at = [None] * n_out
    n_entries = sum(int(np.size(x)) for x in x_leaves)
    bar = Progress(n_entries, "gradient check", enabled=not quiet)
    done = 0
    for li, (x, jl, name) in enumerate(zip(x_leaves, jac_leaves, names, strict=True)):
        xa = np.asarray(x, dtype=np.float64)
        ja = np.asarray(jl).reshape(n_out, -1)
        sc = scales(xa)
        err_leaf = 0.0
        if name.endswith(".piezo.start") or name.endswith(".piezo.extent"):
            # stay inside 0 <= start, start + extent <= 1 (the patch is clipped to its beam there)
            free_end = 1.0 - np.asarray(design.piezo.start) - np.asarray(design.piezo.extent)
            margin = np.minimum(np.abs(xa.reshape(-1)), free_end)
        else:
            margin = np.full(xa.size, np.inf)
        for j in range(xa.size):
            h = min(rel_step * sc[j], 0.25 * margin[j])
            d1 = _central(value, li, x, xa, j, h)
            d2 = _central(value, li, x, xa, j, 0.5 * h)
            fd = (4.0 * d2 - d1) / 3.0
            fd_err = (noise / (0.5 * h) + np.abs(d2 - d1) / 3.0) * sc[j]
            a_ad, a_fd = ja[:, j] * sc[j], fd * sc[j]
            den = np.maximum(np.maximum(np.abs(a_ad), np.abs(a_fd)), floor * S)
            den = np.where(den > 0, den, 1.0)
            rel = np.abs(a_ad - a_fd) / den
            rel = np.where(np.isfinite(rel), rel, np.inf)
            worst_all = max(worst_all, float(np.max(rel)))
            sq_diff += (a_ad - a_fd) ** 2
            sq_ad += a_ad**2
            resolved = fd_err <= 1e-6 * den
            n_unres += int(np.sum(~resolved))
            rel_r = np.where(resolved, rel, 0.0)
            for o_ in np.nonzero(rel_r > per_out)[0]:
                per_out_at[int(o_)] = (name, int(j))
            per_out = np.maximum(per_out, rel_r)
            o = int(np.argmax(rel_r))
            err_leaf = max(err_leaf, float(rel_r[o]))
            if rel_r[o] > worst["rel_error"]:
                worst = dict(rel_error=float(rel_r[o]), leaf=name, index=int(j), output=_CHECK_OUTPUTS[o],
                             ad=float(ja[o, j]), fd=float(fd[o]), scaled_ad=float(a_ad[o]),
                             scaled_fd=float(a_fd[o]), output_scale=float(S[o]))
            done += 1
            bar.update(done, f"max rel err {worst['rel_error']:.2e}")
        per_leaf[name] = err_leaf
    bar.close()
    normwise = np.sqrt(sq_diff) / np.maximum(np.sqrt(sq_ad), 1e-300)
    return dict(max_rel_error=float(np.max(normwise)),
                normwise_rel_error={k: float(v) for k, v in zip(_CHECK_OUTPUTS, normwise, strict=True)},
                max_rel_error_entrywise_resolved=worst["rel_error"],
                max_rel_error_entrywise_all=worst_all, n_entries=n_entries,
                n_outputs=n_out, n_unresolved=n_unres, worst=worst, per_leaf=per_leaf,
                per_output={k: dict(max_rel_error=float(v), at=a) for k, v, a in
                            zip(_CHECK_OUTPUTS, per_out, per_out_at, strict=True)},
                noise={k: float(v) for k, v in zip(_CHECK_OUTPUTS, noise, strict=True)},
                rel_step=rel_step, floor=floor, outputs=list(_CHECK_OUTPUTS), output_scales=S.tolist(),
                seconds=time.perf_counter() - t0)
