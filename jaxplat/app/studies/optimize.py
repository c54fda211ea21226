"""``jaxplat run optimize``: joint optimisation of shape, piezo layout and POF gains.

Thin driver over :mod:`jaxplat.optim`; docs/optimize.md describes the problem and
every output.
"""

from __future__ import annotations

import functools
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ... import io, plot
from ...control.pof import closed_loop, dvf_gains
from ...control.response import attenuation_db, pof_frf
from ...control.sampling import sample
from ...design import Design
from ...optim import (
    CONSTRAINT_NAMES,
    OptResult,
    Problem,
    constraint_report,
    design_model_jit,
    evaluate_jit,
    gains_of,
    gradient_check,
    init_params,
    make_problem,
    merit,
    optimize,
    pareto,
    shaped_covariance,
    stack_limits,
    to_design,
    truncate,
)
from ...optim.baseline import scipy_baseline
from ...paper import paper_problem, voltage_limited_design
from ...plant.statespace import reduced_plant
from .. import config as cfgmod
from .common import (
    checked_gradient,
    history_undefined,
    launch_lock,
    log,
    study_output,
    timed,
    write_json,
)
from .fields import OPTIMIZE as FIELDS  # the study's own section (with its defaults)
from .verdict import with_verdict

__all__ = ["FIELDS", "run", "problem_from_config"]




#: The one mapping from a configuration to :func:`jaxplat.optim.make_problem`: its keyword
#: argument -> the configuration key it is read from (the defaults are the schema's).
PROBLEM_KEYS = {
    "objective": "optimize.objective", "n_modes": "optimize.n_modes", "stability_modes": "optimize.stability_modes",
    "tau": "controller.tau", "N": "controller.N", "sampling_modes": "controller.n_modes",
    "samples_per_period": "controller.samples_per_period", "rms": "disturbance.rms", "f_max": "disturbance.f_max",
    "load_factor": "optimize.load_factor", "voltage_limit": "controller.voltage_limit",
    "field_limit": "optimize.field_limit", "deflection_limit": "optimize.deflection_limit",
    "allowable_stress": "optimize.allowable_stress", "mass_ratio": "optimize.mass_ratio",
    "f1_min": "optimize.f1_min", "decay_rate_min": "optimize.decay_rate_min",
}


def problem_from_config(cfg: dict, base: Design | None = None, **overrides):
    """:func:`jaxplat.optim.make_problem` with every setting read from a configuration
    (:data:`PROBLEM_KEYS`); ``overrides`` replace what the configuration gives."""
    base = base if base is not None else cfgmod.design_from_config(cfg)
    kw = {arg: cfgmod.get(cfg, key) for arg, key in PROBLEM_KEYS.items()}
    kw["launch_lock"] = launch_lock(cfg, auto=False)  # the paper comparison keeps the flexures' 20 g case
    return make_problem(base, **{**kw, **overrides})


def _tolist(x):
    return np.asarray(x, dtype=np.float64).tolist()


def _closed_loop_metrics(design: Design, K, prob: Problem, refs: dict, n_modes_reduced: int) -> dict:
    """Paper-metric statistics of ``K`` on ``design``'s 6-mode and full-order (< 2 kHz) plants.

    ``attenuation_db`` is ``20 log10(paper design's open-loop RMS / this closed-loop RMS)``
    per sensor (so a design whose own open loop is worse cannot inflate it);
    ``attenuation_db_own`` is this design's own open/closed ratio (the paper's
    definition for a fixed structure).  Same for the RWA centroid translation and the
    force transmitted to the base.
    """
    out = {}
    for tag, red in (("reduced", reduced_plant(design, n_modes=n_modes_reduced)),
                     ("full_order", reduced_plant(design, f_max_hz=2000.0))):
        cz = jnp.concatenate([red.Cz_rwa[:3], red.Cz_base], axis=0)
        op = shaped_covariance(red.plant, jnp.zeros_like(K), prob.tau, prob.W, cz, prob.filt)
        cl = shaped_covariance(red.plant, K, prob.tau, prob.W, cz, prob.filt)
        ref = refs[tag]
        out[tag] = dict(
            n_states=int(red.plant.n_states),
            attenuation_db=_tolist(attenuation_db(ref["sensors"], cl.sensor_rms)),
            attenuation_db_own=_tolist(attenuation_db(op.sensor_rms, cl.sensor_rms)),
            rwa_attenuation_db=_tolist(attenuation_db(ref["outputs"][:3], cl.output_rms[:3])),
            rwa_attenuation_db_own=_tolist(attenuation_db(op.output_rms[:3], cl.output_rms[:3])),
            base_force_attenuation_db=_tolist(attenuation_db(ref["outputs"][3:], cl.output_rms[3:])),
            base_force_attenuation_db_own=_tolist(attenuation_db(op.output_rms[3:], cl.output_rms[3:])),
            sensor_rms_open_v=_tolist(op.sensor_rms), sensor_rms_closed_v=_tolist(cl.sensor_rms),
            rwa_rms_closed_m=_tolist(cl.output_rms[:3]), base_force_rms_closed_n=_tolist(cl.output_rms[3:]),
            actuator_peak_3sigma_v=_tolist(cl.actuator_peak),
            spectral_radius=float(cl.spectral_radius), stable=bool(cl.stable))
    return out


def _open_refs(paper: Design, prob: Problem, n_modes_reduced: int) -> dict:
    refs = {}
    for tag, red in (("reduced", reduced_plant(paper, n_modes=n_modes_reduced)),
                     ("full_order", reduced_plant(paper, f_max_hz=2000.0))):
        cz = jnp.concatenate([red.Cz_rwa[:3], red.Cz_base], axis=0)
        K0 = jnp.zeros((prob.N, red.plant.n_inputs, red.plant.n_outputs), dtype=red.plant.A.dtype)
        op = shaped_covariance(red.plant, K0, prob.tau, prob.W, cz, prob.filt)
        refs[tag] = dict(sensors=np.asarray(op.sensor_rms), outputs=np.asarray(op.output_rms))
    return refs


def _design_summary(design: Design) -> dict:
    g, s, p = design.geometry, design.sections, design.piezo
    return dict(radius_m=_tolist(g.radius), fold_angle_rad=_tolist(g.fold_angle),
                vertical_lengths_m=_tolist(g.vertical_lengths), horizontal_lengths_m=_tolist(g.horizontal_lengths),
                width_m=_tolist(s.width), thickness_m=_tolist(s.thickness), piezo_thickness_m=_tolist(p.thickness),
                piezo_start=_tolist(p.start), piezo_extent=_tolist(p.extent))


def _figures(out: Path, prob: Problem, res: OptResult, history: dict, dpi: int, pareto_res=None):
    h = {"objective (dB re paper open loop)": history["objective_db"],
         "worst normalised constraint": history["worst_constraint"],
         **{f"g: {k}": history[k] for k in CONSTRAINT_NAMES}}
    fig = plot.plot_history(h, title=f"Optimisation history (objective: {prob.objective})")
    plot.save(fig, out / "history.png", dpi)
    f = np.logspace(1.0, np.log10(3000.0), 300)
    what = {"rwa": "RWA centroid translation", "base": "the force into the base", "sensors": "sensors"}
    p0, r0, b0 = truncate(design_model_jit(res.design0, prob.n_modes), prob.n_modes)
    p1, r1, b1 = truncate(design_model_jit(res.design, prob.n_modes), prob.n_modes)
    for name, cz0, cz1, labels, unit in (
            ("rwa", r0, r1, ["x", "y", "z"], "dB re 1 m/N"),
            ("base", b0, b1, ["base Fx", "base Fy", "base Fz"], "dB re 1 N/N"),
            ("sensors", None, None, [f"sensor {i + 1}" for i in range(8)], "dB re 1 V/N")):
        H0 = np.asarray(pof_frf(p0, res.K0, prob.tau, f, cz0))
        H1 = np.asarray(pof_frf(p1, res.K, prob.tau, f, cz1))
        fig = plot.plot_frf(f, H0, H1, labels=labels, input_labels=["Fx", "Fy", "Fz"],
                            title=f"Disturbance to {what[name]}, closed loop: initial vs optimised",
                            ylabel=f"|H| ({unit})", legend=("initial", "optimised"))
        plot.save(fig, out / f"frf_{name}_before_after.png", dpi)
    # the optimised platform, open against closed: the transmissibility to the base
    H_o = np.asarray(pof_frf(p1, jnp.zeros_like(res.K), prob.tau, f, b1))
    H_c = np.asarray(pof_frf(p1, res.K, prob.tau, f, b1))
    fig = plot.plot_frf(f, H_o, H_c, labels=["base Fx", "base Fy", "base Fz"], input_labels=["Fx", "Fy", "Fz"],
                        title=f"Force transmitted to the base per force at the RWA, optimised design "
                              f"({prob.n_modes}-mode design model)", ylabel="|H| (dB re 1 N/N)",
                        legend=("open loop", "POF"))
    plot.save(fig, out / "transmissibility.png", dpi)
    plot.save(plot.plot_geometry_pair(res.design0, res.design), out / "geometry_before_after.png", dpi)
    if pareto_res:
        plot.save(plot.plot_pareto(pareto_res), out / "pareto.png", dpi)


def _pareto_points(prob, limits, res, field, levels, cfg_get, scale=1.0):
    sf = field == "voltage" and bool(cfg_get("optimize.pareto_scale_field"))
    pts_raw = pareto(prob, res.params, limits, field, [v * scale for v in levels],
                     steps=cfg_get("optimize.pareto_steps"), outer=2, learning_rate=0.3 * cfg_get("optimize.learning_rate"),
                     gain_lr=cfg_get("optimize.gain_lr"), lam0=res.lam, mu0=res.mu,
                     batch=cfg_get("optimize.pareto_batch"), quiet=True, scale_field=sf)
    ev = functools.partial(evaluate_jit, prob=prob)
    pts = []
    for lvl, (v, p, _J, _g) in zip(levels, pts_raw, strict=True):
        lim = stack_limits(limits, field, [v], sf)
        lim = jax.tree_util.tree_map(lambda x: x[0], lim)
        d = to_design(p, prob.base)
        Jv, gv, aux = ev(d, gains_of(p), limits=lim)
        rep = constraint_report(aux, lim, prob.tau, orders=prob.stab_orders)
        feas = all(r["satisfied"] for k, r in rep.items() if r.get("enforced"))
        cz_ref = np.concatenate([prob.ref["rwa"], prob.ref["base"]])
        m = design_model_jit(d, prob.n_modes)
        cov = shaped_covariance(m.plant, gains_of(p), prob.tau, prob.W,
                                jnp.concatenate([m.Cz_rwa[:3], m.Cz_base], axis=0), prob.filt)
        att_s = 20 * np.log10(prob.ref["sensors"] / np.asarray(cov.sensor_rms))
        att_o = 20 * np.log10(cz_ref / np.asarray(cov.output_rms))
        pts.append(dict(level=float(lvl), limit_si=float(v), objective=float(Jv),
                        objective_attenuation_db=float(-10 * np.log10(float(Jv))), feasible=feas,
                        worst_constraint=float(np.max(np.asarray(gv))),
                        rwa_attenuation_db_x=float(att_o[0]), rwa_attenuation_db=att_o[:3].tolist(),
                        base_force_attenuation_db=att_o[3:].tolist(), sensor_attenuation_db=att_s.tolist(),
                        sensor1_attenuation_db=float(att_s[0]), sensor5_attenuation_db=float(att_s[4]),
                        voltage_3sigma_v=float(np.max(np.asarray(aux["actuator_peak"]))),
                        field_limit_v_per_m=float(lim.field),
                        active_constraints=[k for k, gi in zip(CONSTRAINT_NAMES, np.asarray(gv), strict=True)
                                            if gi > -0.01],
                        mass_kg=float(aux["mass"])))
    return pts


def run(cfg: dict, out_dir, quiet: bool = False) -> dict:
    """The joint design optimisation experiment (``jaxplat run optimize --out DIR``).

    Writes ``summary.json``, ``history.json``, ``design.json`` (the optimised design,
    :func:`jaxplat.io.save_design`), ``model.json``, ``plant.npz`` (6-mode reduced plant of
    the optimised design), ``plant_full.npz`` (every mode below 2 kHz), ``controller.npz``
    (``K``, ``K_initial``, ``tau``, ``N``) and the figures ``history.png``,
    ``frf_rwa_before_after.png``, ``frf_sensors_before_after.png``,
    ``geometry_before_after.png`` (and ``pareto.png``, ``pareto.json`` with
    ``optimize.pareto = true``).  docs/optimize.md describes every entry.
    """
    t_start = time.perf_counter()
    timings = {}
    out, get, bar_quiet = study_output(cfg, out_dir, quiet, "optimize")
    base = cfgmod.design_from_config(cfg)
    prob, limits = problem_from_config(cfg, base)
    n_red = int(get("controller.n_modes"))
    m_, p_ = 8, 8
    K0 = dvf_gains(prob.N, m_, p_, float(get("optimize.initial_gain"))).astype(base.geometry.radius.dtype)
    params0 = init_params(base, K0, mode=get("optimize.mode"))
    if get("optimize.frozen"):
        params0 = params0.replace(frozen=True)
    timings["setup_s"] = time.perf_counter() - t_start
    log.info("optimize: objective %s, mode %s, %d design-model modes, tau = %.4g s, N = %d",
             prob.objective, params0.mode, prob.n_modes, prob.tau, prob.N)

    # no NaN at the (symmetric) start: value and gradient finite
    dt = base.geometry.radius.dtype
    v0, g0 = jax.jit(jax.value_and_grad(lambda p: merit(p, jnp.zeros(7, dtype=dt), jnp.asarray(1.0, dtype=dt),
                                                         prob, limits)[0]))(params0)
    start_finite = bool(np.isfinite(float(v0)) and all(bool(jnp.all(jnp.isfinite(x)))
                                                       for x in jax.tree_util.tree_leaves(g0)))

    with timed(timings, "optimisation_s"):
        res = optimize(prob, limits, params0, steps=get("optimize.steps"), outer=get("optimize.outer"),
                       learning_rate=get("optimize.learning_rate"), gain_lr=get("optimize.gain_lr"),
                       lbfgs_steps=get("optimize.lbfgs_steps"), mu0=get("optimize.mu0"),
                       mu_max=get("optimize.mu_max"), quiet=bar_quiet)

    J0, gv0, aux0 = evaluate_jit(res.design0, res.K0, prob, limits)
    J1, gv1, aux1 = evaluate_jit(res.design, res.K, prob, limits)
    pzt_lim = float(get("optimize.pzt_stress_limit"))
    cons0 = constraint_report(aux0, limits, prob.tau, pzt_lim, prob.stab_orders)
    cons1 = constraint_report(aux1, limits, prob.tau, pzt_lim, prob.stab_orders)

    stab_check = {}
    for tag, d_, k_ in (("initial", res.design0, res.K0), ("final", res.design, res.K)):
        m30 = design_model_jit(d_, 30)
        rho = {}
        for r in range(6, 31, 4):
            p_r = truncate(m30, r)[0]
            rho[str(r)] = float(np.max(np.abs(np.linalg.eigvals(np.asarray(
                closed_loop(sample(p_r, prob.tau, prob.N), k_, p_r.C))))))
        stab_check[tag] = dict(spectral_radius_by_truncation=rho,
                               frequencies_hz=_tolist(np.sqrt(np.asarray(m30.omega2[:30])) / (2 * np.pi)))

    with timed(timings, "evaluation_s"):
        refs = _open_refs(prob.paper, prob, n_red)
        met0 = _closed_loop_metrics(res.design0, res.K0, prob, refs, n_red)
        met1 = _closed_loop_metrics(res.design, res.K, prob, refs, n_red)

    paper_ref = None
    if get("optimize.paper_reference"):
        with timed(timings, "paper_reference_s"):
            pp = paper_problem(prob.paper, n_modes=n_red, tau=prob.tau, N=prob.N, Q=get("controller.Q"),
                               R=get("controller.R"), rms=get("disturbance.rms"), f_max=get("disturbance.f_max"))
            res_v, r_scale = voltage_limited_design(pp, float(get("controller.voltage_limit")),
                                                    get("controller.steps"), get("controller.learning_rate"))
            paper_ref = dict(description="paper design, POF with the paper's weights and R scaled so that the "
                                         "worst 3-sigma voltage meets the voltage limit (jaxplat.paper.voltage_limited_design)",
                             R_scale=float(r_scale), **_closed_loop_metrics(prob.paper, res_v.K, prob, refs, n_red))

    grad = checked_gradient(get("optimize.gradient_check"), timings, "gradient check",
                            lambda: gradient_check(prob, limits, res.design, res.K, quiet=bar_quiet))

    pareto_res = None
    if get("optimize.pareto"):
        with timed(timings, "pareto_s"):
            pareto_res = dict(
                batch=get("optimize.pareto_batch"), steps=get("optimize.pareto_steps"),
                voltage=_pareto_points(prob, limits, res, "voltage", _tolist(get("optimize.pareto_voltages")), get),
                mass=_pareto_points(prob, limits, res, "mass", _tolist(get("optimize.pareto_mass_ratios")), get,
                                    scale=float(prob.mass_paper)))
        write_json(out / "pareto.json", pareto_res)

    baseline = None
    if get("optimize.baseline"):
        with timed(timings, "baseline_s"):
            baseline = scipy_baseline(prob, limits, params0, gain_lr=get("optimize.gain_lr"),
                                      learning_rate=get("optimize.learning_rate"),
                                      max_seconds=float(get("optimize.baseline_seconds")))

    # files
    red = reduced_plant(res.design, n_modes=n_red)
    full = reduced_plant(res.design, f_max_hz=2000.0)
    io.save_design(res.design, out / "design.json")
    io.export_json(res.design, out / "model.json")
    io.save_statespace(out / "plant.npz", red.plant, noise_psd=np.asarray(prob.W))
    io.save_statespace(out / "plant_full.npz", full.plant, noise_psd=np.asarray(prob.W))
    io.save_npz(out / "controller.npz", K=np.asarray(res.K), K_initial=np.asarray(res.K0),
                tau=np.asarray(prob.tau), N=np.asarray(prob.N))
    write_json(out / "history.json", res.history, indent=None, undefined=history_undefined(res.history))
    if get("output.plots"):
        with timed(timings, "plots_s"):
            _figures(out, prob, res, res.history, get("output.dpi"), pareto_res)

    enforced_ok = all(v["satisfied"] for v in cons1.values() if v.get("enforced"))
    att1 = np.asarray(met1["reduced"]["attenuation_db"])
    n_full = met1["full_order"]["n_states"] // 2  # the modes below 2 kHz: a truncation, named as one
    targets = dict(constraints_satisfied=enforced_ok, no_nan_at_start=start_finite,
                   full_order_stable=met1["full_order"]["stable"],  # the old spelling (public since 0.1)
                   **{f"stable_{n_full}_modes_below_2khz": met1["full_order"]["stable"]})
    if paper_ref is not None:
        att_p = np.asarray(paper_ref["reduced"]["attenuation_db"])
        targets["attenuation_10db_more_every_sensor"] = bool(np.all(att1 >= att_p + 10.0))
        targets["attenuation_gain_db_vs_paper_50v"] = (att1 - att_p).tolist()
    if grad is not None:
        targets["gradient_within_1e-5"] = bool(grad["max_rel_error"] <= 1e-5)
    summary = dict(
        objective_name=prob.objective,
        objective_definition=("mean over the outputs of (closed-loop RMS / paper design's open-loop RMS)^2 "
                              f"on the {prob.n_modes}-mode design model"),
        mode=params0.mode, frozen=bool(params0.frozen),
        objective_initial=float(J0), objective_final=float(J1),
        objective_db_initial=float(10 * np.log10(float(J0))), objective_db_final=float(10 * np.log10(float(J1))),
        attenuation_db_initial=met0["reduced"]["attenuation_db"],
        attenuation_db_final=met1["reduced"]["attenuation_db"],
        attenuation_definition=("20 log10(paper design's open-loop sensor RMS / closed-loop sensor RMS), "
                                "6-mode reduced plant, 1 N RMS (0-1 kHz) white force at node 1 per axis, "
                                "as in the paper run; *_own: the design's own open/closed ratio"),
        attenuation_db_own_initial=met0["reduced"]["attenuation_db_own"],
        attenuation_db_own_final=met1["reduced"]["attenuation_db_own"],
        initial=met0, final=met1, paper_reference=paper_ref, stability_by_truncation=stab_check,
        constraints=cons1, constraints_initial=cons0,
        multipliers={k: float(v) for k, v in zip(CONSTRAINT_NAMES, res.lam, strict=True)}, penalty=res.mu,
        gradient_check=grad, pareto=pareto_res, baseline=baseline, targets=targets,
        design_initial=_design_summary(res.design0), design_final=_design_summary(res.design),
        frequencies_hz_initial=_tolist(aux0["f_hz"]), frequencies_hz_final=_tolist(aux1["f_hz"]),
        tau=prob.tau, N=prob.N, n_modes_design_model=prob.n_modes,
        load_case=dict(load_factor_g=float(get("optimize.load_factor")), force_n=float(prob.load),
                       launch_lock=launch_lock(cfg, auto=False),
                       directions=["x", "y", "z"], applied_at="node 1 (RWA centroid)"),
        mass_paper_kg=float(prob.mass_paper),
        steps=dict(adam=len(res.history["objective"]) - 0, outer=get("optimize.outer"),
                   lbfgs=get("optimize.lbfgs_steps")),
        timings=timings)
    summary["wall_time_s"] = time.perf_counter() - t_start
    summary = with_verdict("optimize", summary)
    write_json(out / "summary.json", summary)
    return summary
