"""Independent judgement of a robust design: fresh Monte Carlo, exact constraints, gradient check.

* :func:`validate` -- ``n`` fresh platforms (a seed the optimiser never saw), batched
  with :func:`jaxplat.runtime.batching.run_batched` (``vmap`` by default), on the objective's
  plant or on the plant with every mode (``full=True``); per sample the exact
  (not smoothed) constraint values, the closed- and open-loop RMS and the stability at
  1x, 0.5x and 2x gains and with one extra step of delay.  The compensator is the
  one of the nominal design (:func:`jaxplat.optim.robust.compensator_of`, on the
  objective's plant), for every sample and on either plant.
* :func:`statistics` -- fractions (stable, stable at 2x, every constraint met) and
  quantiles of the attenuations.
* :func:`constraint_table` -- ``{name: {value, limit, satisfied}}`` of the worst sample.
* :func:`gradient_check` -- reverse-mode gradient of ``[log J, g]`` w.r.t. every
  unconstrained parameter against Richardson-extrapolated central differences, on one
  fixed draw of the samples.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..control.sampling import squarings_for
from ..plant.evalplant import charge_ratio, evaluation_plant_from_model, z_slices
from ..plant.scatter import sample_design, sample_key
from ..plant.statespace import projected_plant
from ..runtime.batching import run_batched
from .params import Params, to_design
from .problem import Limits
from .robust import (
    ROBUST_CONSTRAINTS,
    RobustProblem,
    compensator_of,
    robust_evaluate,
    sample_evaluate,
)

__all__ = ["full_plant_problem", "validate", "statistics", "constraint_table", "gradient_check", "LIMIT_FIELDS"]

#: The :class:`Limits` field of each constraint, and whether it is a lower bound.
LIMIT_FIELDS = dict(actuator_voltage_3sigma=("voltage", False), pzt_field=("field", False),
                    static_deflection=("deflection", False), beam_stress=("stress", False),
                    pzt_layer_stress=("pzt_stress", False), platform_mass=("mass", False),
                    first_frequency=("f1_min", True), beam_clearance=("clearance", True),
                    decay_rate=("decay_min", True), decay_rate_2x=("decay_2x_min", True),
                    decay_rate_half=("decay_2x_min", True), decay_rate_extra_delay=("decay_2x_min", True))


def full_plant_problem(prob: RobustProblem, design) -> RobustProblem:
    """``prob`` on the plant with every mode (no static correction), squarings for ``design``."""
    lp = prob.loop
    full = projected_plant(design, lp.n_all, form="projected")
    ratio = charge_ratio(design, lp.charge_gain) if lp.sensor == "charge" else None
    ev = evaluation_plant_from_model(full, lp.n_all, lp.aa_order, lp.aa_cut_hz, sensor=lp.sensor, ratio=ratio)
    k = squarings_for(ev.plant.A, ev.scale, lp.tau / lp.N) + 2
    return dataclasses.replace(prob, loop=dataclasses.replace(lp, n_modes=lp.n_all, squarings=int(k)))


def _exact(aux) -> dict:
    """Exact constraint values of one sample (SI)."""
    return dict(actuator_voltage_3sigma=jnp.max(aux["u_peak"]), pzt_field=jnp.max(aux["field"]),
                static_deflection=jnp.max(aux["deflection"]), beam_stress=aux["stress"],
                pzt_layer_stress=aux["pzt_stress"], platform_mass=aux["mass"],
                first_frequency=jnp.min(aux["f_hz"]), beam_clearance=aux["clearance"],
                decay_rate=aux["decay"], decay_rate_2x=aux["decay_2x"], decay_rate_half=aux["decay_half"],
                decay_rate_extra_delay=aux["decay_extra_delay"])


def _validate_one(i, comp, params, prob, limits, seed):
    """One validation sample (module level, so run_batched keeps its compiled program)."""
    design = to_design(params, prob.base)
    d = sample_design(design, sample_key(seed, i), prob.scatter)
    J, _g, aux = sample_evaluate(d, comp, prob, limits, with_open=True)
    return dict(J=J, z_rms=aux["z_rms"], open_z_rms=aux["open_z_rms"], stable=aux["stable"],
                spectral_radius=aux["spectral_radius"], spectral_radius_2x=aux["spectral_radius_2x"],
                **_exact(aux))


def validate(params: Params, prob: RobustProblem, limits: Limits, n: int, *, seed: int = 1_000_003,
             full: bool = False, chunk: int = 64, strategy: str = "vmap", progress: bool = False):
    """Evaluate ``n`` fresh platforms around the design of ``params`` (module docstring).

    Sample ``i`` is ``sample_design(design, sample_key(seed, i), prob.scatter)``; the
    compiled program is reused for any design of the same problem (``run_batched``'s ``args``).

    Returns:
        ``(samples, timing)``: dict of (n, ...) NumPy arrays (``J``, ``z_rms``,
        ``open_z_rms``, ``stable``, one entry per constraint in :data:`ROBUST_CONSTRAINTS`,
        ...) and :func:`jaxplat.runtime.batching.run_batched`'s timing.
    """
    design = to_design(params, prob.base)
    # the controller a flight unit carries: synthesised once, on the nominal objective plant
    comp = jax.jit(compensator_of)(params.gains, design, prob)
    pr = full_plant_problem(prob, design) if full else prob
    out, timing = run_batched(_validate_one, int(n), chunk=min(int(chunk), int(n)), strategy=strategy,
                              progress=progress, label="validate",
                              args=(comp, params, pr, limits, jnp.asarray(seed, dtype=jnp.uint32)))
    out = {k: np.asarray(v) for k, v in out.items()}
    out["n_states"] = np.asarray(2 * pr.loop.n_modes)
    return out, timing


def _satisfied(samples: dict, limits: Limits) -> np.ndarray:
    ok = np.ones(np.asarray(samples["J"]).shape[0], dtype=bool)
    for name, (field, lower) in LIMIT_FIELDS.items():
        v, lim = np.asarray(samples[name]), float(np.asarray(getattr(limits, field)))
        ok &= (v >= lim) if lower else (v <= lim)
    return ok


def statistics(samples: dict, limits: Limits, ref: dict, p: int = 8, qs=(5, 50, 95)) -> dict:
    """Fractions and quantiles of a :func:`validate` run (quantiles over the stable samples).

    Attenuations (dB, worst axis / sensor): ``*_own`` = the sample's own open / closed
    RMS; ``*_re_paper`` = the paper design's nominal open loop on the objective's plant
    (``ref``) over the sample's closed loop.
    """
    z, z0 = np.asarray(samples["z_rms"]), np.asarray(samples["open_z_rms"])
    stable = np.asarray(samples["stable"]) & np.all(np.isfinite(z), axis=1)
    stable2 = stable & (np.asarray(samples["decay_rate_2x"]) > 0)
    wide = stable2 & (np.asarray(samples["decay_rate_half"]) > 0) & (np.asarray(samples["decay_rate_extra_delay"]) > 0)
    feas = _satisfied(samples, limits) & stable
    n = z.shape[0]
    out = dict(samples=int(n), stable_fraction=float(np.mean(stable)), stable_2x_fraction=float(np.mean(stable2)),
               stable_half_2x_and_delay_fraction=float(np.mean(wide)),
               all_constraints_fraction=float(np.mean(feas)),
               constraint_fractions={k: v["satisfied_fraction"] for k, v in constraint_table(samples, limits).items()})
    if not np.any(stable):
        return out
    zs, z0s = z[stable], z0[stable]
    with np.errstate(divide="ignore"):
        own = 20 * np.log10(z0s / zs)
        rp = np.concatenate([np.asarray(ref["sensors"]), np.asarray(ref["rwa"]), np.asarray(ref["base"])])
        rep = 20 * np.log10(rp[None, :] / zs)

    def q(x):
        return {f"p{k}": float(np.percentile(x, k)) for k in qs}

    zs_ = z_slices(p)
    out["quantiles"] = dict(
        base_force_attenuation_db_own=q(own[:, zs_.base].min(1)),
        base_force_attenuation_db_re_paper=q(rep[:, zs_.base].min(1)),
        rwa_attenuation_db_own=q(own[:, zs_.rwa].min(1)), rwa_attenuation_db_re_paper=q(rep[:, zs_.rwa].min(1)),
        sensor_attenuation_db_own=q(own[:, zs_.sensors].min(1)),
        voltage_3sigma_v=q(np.asarray(samples["actuator_voltage_3sigma"])[stable]),
        spectral_radius=q(np.asarray(samples["spectral_radius"])[stable]),
        spectral_radius_2x=q(np.asarray(samples["spectral_radius_2x"])[stable]))
    return out


def constraint_table(samples: dict, limits: Limits) -> dict:
    """``{name: {value, limit, kind, satisfied, satisfied_fraction}}`` over the samples (worst value)."""
    out = {}
    for name, (field, lower) in LIMIT_FIELDS.items():
        v = np.asarray(samples[name], dtype=float)
        lim = float(np.asarray(getattr(limits, field)))
        worst = float(np.min(v) if lower else np.max(v))
        ok = (v >= lim) if lower else (v <= lim)
        out[name] = dict(value=worst, limit=lim, kind="min" if lower else "max", satisfied=bool(np.all(ok)),
                         satisfied_fraction=float(np.mean(ok)), enforced=True)
    return out


def gradient_check(params: Params, prob: RobustProblem, limits: Limits, *, rel_step: float = 1e-3) -> dict:
    """Reverse-mode Jacobian of ``F = [log J, g_1 .. g_10]`` against finite differences.

    On the fixed draw ``prob.key`` (no resampling).  Every scalar entry ``x_j`` of every
    leaf of ``params`` (unconstrained: an O(1) scale, so the step is ``h = rel_step``,
    absolute) gets the central differences at ``h`` and ``h/2``, Richardson-extrapolated
    ``(4 D(h/2) - D(h)) / 3`` (truncation O(h^4)).  Why ``h = 1e-3``: the decay-rate
    outputs come from monodromy eigenvalues within 3e-4 of the unit circle, whose
    round-off (about 1e-15 times their condition number, over tau) the differences divide
    by ``h``; the clearance and stress outputs (soft minima and KS maxima of sampled
    points) have curvature that a large ``h`` sees.  Measured on the paper design with PPF,
    every entry (docs/robust.md): the worst output is the decay rate at 1x, 5.8e-6, at
    ``h = 1e-3``; at 1e-4 the decay outputs' noise reaches 5e-5, and at 1e-2 the
    clearance's truncation 1.7e-3.  Headline ``max_rel_error``: the
    largest over the outputs of ``||J_ad - J_fd||_2 / ||J_ad||_2`` (norm-wise over all
    entries), as in :func:`jaxplat.optim.gradcheck.gradient_check`.
    """
    def F(p):
        J, g, _ = robust_evaluate(p, prob, limits)
        return jnp.concatenate([jnp.log(J)[None], g])

    Fj = jax.jit(F)
    jac = jax.jit(jax.jacrev(F))(params)
    leaves, treedef = jax.tree_util.tree_flatten(params)
    jleaves = jax.tree_util.tree_leaves(jac)
    ad_cols, fd_cols, names = [], [], []
    leaf_names = [str(k) for k in jax.tree_util.tree_flatten_with_path(params)[0]]
    for li, (x, ja) in enumerate(zip(leaves, jleaves, strict=True)):
        if "gain_scale" in leaf_names[li]:  # a fixed normalisation, not a design variable
            continue
        x = np.asarray(x)
        ja = np.asarray(ja).reshape(-1, x.size) if x.size else np.zeros((ja.shape[0], 0))
        for j in range(x.size):
            def at(dx, li=li, j=j, x=x):
                xn = x.ravel().copy()
                xn[j] += dx
                new = list(leaves)
                new[li] = jnp.asarray(xn.reshape(x.shape), dtype=leaves[li].dtype)
                return np.asarray(Fj(jax.tree_util.tree_unflatten(treedef, new)))

            h = rel_step
            d1 = (at(h) - at(-h)) / (2 * h)
            d2 = (at(h / 2) - at(-h / 2)) / h
            fd_cols.append((4 * d2 - d1) / 3)
            ad_cols.append(ja[:, j])
            names.append(f"{leaf_names[li]}[{j}]")
    ad, fd = np.stack(ad_cols, axis=1), np.stack(fd_cols, axis=1)
    nrm = np.linalg.norm(ad, axis=1)
    err = np.linalg.norm(ad - fd, axis=1) / np.maximum(nrm, 1e-300)
    outs = ("log_objective",) + ROBUST_CONSTRAINTS
    return dict(max_rel_error=float(np.max(err)), per_output={o: float(e) for o, e in zip(outs, err, strict=True)},
                n_entries=int(ad.shape[1]), rel_step=rel_step, samples=int(prob.samples),
                method="central differences at h and h/2, Richardson-extrapolated; norm-wise per output")
