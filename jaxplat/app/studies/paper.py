"""``jaxplat run paper``: the paper's Section 4-5 experiment (Table 3, POF, Fig. 7-9).

Writes ``summary.json``, ``plant.npz``, ``plant_full.npz``, ``controller.npz``,
``model.json`` and the figures; docs/paper_reproduction.md explains every entry.
"""

from __future__ import annotations

import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ... import io, plot
from ...control.compensator import delay_compensator
from ...control.controllers import assess, controller_arrays, dvf_compensator, pof_compensator
from ...control.loop import REALISTIC, loop_response, realistic_evaluation_plant, sample_fast
from ...control.pof import best_dvf_gain, state_feedback_lqr
from ...control.response import attenuation_db, pof_frf, steady_state_covariance
from ...paper import (
    PaperProblem,
    evaluate_controller,
    paper_pof_design,
    simulate_shaped,
    spillover_aware_design,
    time_vs_covariance,
    voltage_limited_design,
)
from ...plant.disturbance import band_limited_white_noise
from ...plant.evalplant import evaluation_plant, plant_eval_arrays
from ...plant.statespace import Plant
from ...structure.modal import (
    PAPER_MODE_KINDS,
    PAPER_TABLE3_ANSYS,
    PAPER_TABLE3_EQUATION,
    classify_modes,
    modes,
)
from .. import config as cfgmod
from .common import check_simulation_length, log, problem_from_config, write_json
from .fields import PAPER as FIELDS  # the study's own section (with its defaults)
from .verdict import with_verdict

__all__ = ["FIELDS", "run"]




def _figures(out: Path, prob: PaperProblem, t, w, sim_open, sim_closed, K, dpi):
    labels_s = [f"sensor {i + 1}" for i in range(8)]
    labels_a = [f"actuator {i + 1}" for i in range(8)]
    fig = plot.plot_time_histories(t, np.asarray(w), labels=["Fx", "Fy", "Fz"],
                                   title="Disturbance forces at node 1 (Fig. 7)", ylabel="force (N)")
    plot.save(fig, out / "fig7_disturbances.png", dpi)
    fig = plot.plot_time_histories(t, np.asarray(sim_open.y), labels=labels_s,
                                   title="Sensor outputs, open vs closed loop (Fig. 8)", ylabel="voltage (V)",
                                   Y2=np.asarray(sim_closed.y), legend=("open loop", "POF"))
    plot.save(fig, out / "fig8_sensors.png", dpi)
    fig = plot.plot_time_histories(t, np.asarray(sim_closed.u), labels=labels_a,
                                   title="Actuator voltages under POF (Fig. 9)", ylabel="voltage (V)")
    plot.save(fig, out / "fig9_actuators.png", dpi)
    f = np.logspace(np.log10(10.0), np.log10(0.5 / prob.tau), 400)
    H_o = np.asarray(pof_frf(prob.plant, jnp.zeros_like(K), prob.tau, f))
    H_c = np.asarray(pof_frf(prob.plant, K, prob.tau, f))
    fig = plot.plot_frf(f, H_o, H_c, labels=labels_s, input_labels=["Fx", "Fy", "Fz"],
                        title="Disturbance to sensor, open vs closed loop", ylabel="|H| (dB re 1 V/N)",
                        legend=("open loop", "POF"))
    plot.save(fig, out / "frf_closed_vs_open.png", dpi)
    # what would be felt: the force into the spacecraft and the RWA motion per force at the RWA
    red = prob.reduced
    for stem, cz, labels, unit, what in (
            ("transmissibility", red.Cz_base, ["base Fx", "base Fy", "base Fz"], "N/N",
             "Force transmitted to the base"),
            ("rwa_motion_frf", red.Cz_rwa[:3], ["RWA x", "RWA y", "RWA z"], "m/N", "RWA centroid translation")):
        H_o = np.asarray(pof_frf(prob.plant, jnp.zeros_like(K), prob.tau, f, Cz=cz))
        H_c = np.asarray(pof_frf(prob.plant, K, prob.tau, f, Cz=cz))
        fig = plot.plot_frf(f, H_o, H_c, labels=labels, input_labels=["Fx", "Fy", "Fz"],
                            title=f"{what} per force at the RWA ({prob.plant.A.shape[0] // 2}-mode design model)",
                            ylabel=f"|H| (dB re 1 {unit})", legend=("open loop", "POF"))
        plot.save(fig, out / f"{stem}.png", dpi)
    fig = plot.plot_modes(prob.design, n=6)
    plot.save(fig, out / "modes.png", dpi)


def run(cfg: dict, out_dir, quiet: bool = False) -> dict:
    """The paper's Section 4-5 experiment (``jaxplat run paper``).

    Writes ``summary.json`` (with ``realistic``: every controller on the design model and on
    the realistic evaluation plant), ``plant.npz``, ``plant_full.npz``, ``plant_eval.npz``,
    ``controller.npz`` (``K`` and the general periodic form ``Ac, Bc, Cc, Dc``),
    ``model.json`` and the figures to ``out_dir``.
    """
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    get = lambda k: cfgmod.get(cfg, k)  # noqa: E731
    design = cfgmod.design_from_config(cfg)

    m = modes(design, 6)
    freqs = np.asarray(m.frequencies_hz)
    kinds = classify_modes(m, design)
    log.info("modes: %s Hz", np.round(freqs, 2))

    _, prob = problem_from_config(cfg, design)
    log.info("tau = %.4g s, N = %d", prob.tau, prob.N)
    check_simulation_length(get("disturbance.duration"), prob.tau, "disturbance.duration")
    steps, lr = get("controller.steps"), get("controller.learning_rate")
    res = paper_pof_design(prob, 1.0, steps, lr)
    K = res.K
    ev = evaluate_controller(prob, K)
    ev_full = evaluate_controller(prob, K, prob.full.plant)
    log.info("POF (paper weights): attenuation %s dB", np.round(ev["attenuation_db"], 2))

    v_lim = get("controller.voltage_limit")
    res_v, r_scale = voltage_limited_design(prob, v_lim, steps, lr)
    ev_v = evaluate_controller(prob, res_v.K)
    ev_v_full = evaluate_controller(prob, res_v.K, prob.full.plant)

    # baselines on the same plant
    dvf = best_dvf_gain(prob.sys, prob.plant.C, prob.Q, prob.R, X0=prob.X0)
    ev_dvf = evaluate_controller(prob, dvf.K)
    delta = prob.tau / prob.N
    F, _ = state_feedback_lqr(prob.plant, delta, prob.Q, prob.R)
    sp = prob.shaped()
    n_aug = sp.n_states
    p_state = Plant(A=sp.A, B=sp.B, C=jnp.eye(n_aug), E=sp.E)  # full state incl. the filter's
    K_lqr = -jnp.concatenate([F, jnp.zeros((F.shape[0], n_aug - F.shape[1]))], axis=1)[None]
    op = steady_state_covariance(p_state, jnp.zeros_like(K_lqr), delta, prob.W, sp.C)
    cl = steady_state_covariance(p_state, K_lqr, delta, prob.W, sp.C)
    ev_lqr = dict(attenuation_db=np.asarray(attenuation_db(op.output_rms, cl.output_rms)).tolist(),
                  actuator_peak_3sigma=np.asarray(cl.actuator_peak).tolist(),
                  spectral_radius=float(cl.spectral_radius), stable=bool(cl.stable), dt=delta)

    # spillover-aware redesign on the full-order plant
    res_s, s_scale, pf = spillover_aware_design(prob, K, steps, lr)
    ev_s_full = evaluate_controller(prob, res_s.K, prob.full.plant)
    ev_s_red = evaluate_controller(prob, res_s.K)

    # time simulation (Fig. 7-9)
    seed = get("disturbance.seed")
    key = jax.random.PRNGKey(seed)
    k_sim, k_stat = jax.random.split(key)
    n_steps = int(round(get("disturbance.duration") / prob.tau)) * prob.N
    xi = band_limited_white_noise(k_sim, n_steps, delta, jnp.diag(prob.W))
    sim_o, w = simulate_shaped(prob, prob.plant, jnp.zeros_like(K), xi)
    sim_c, _ = simulate_shaped(prob, prob.plant, K, xi)
    sim_cf, _ = simulate_shaped(prob, prob.full.plant, K, xi)
    sim_sf, _ = simulate_shaped(prob, prob.full.plant, res_s.K, xi)
    sim_sf_o, _ = simulate_shaped(prob, prob.full.plant, jnp.zeros_like(K), xi)
    rms = lambda y: np.sqrt(np.mean(np.asarray(y) ** 2, axis=0))  # noqa: E731
    stat = time_vs_covariance(prob, K, k_stat)

    summary = dict(
        frequencies_hz=freqs.tolist(),
        mode_kinds=list(kinds),
        paper_table3=dict(ansys=list(PAPER_TABLE3_ANSYS), equation=list(PAPER_TABLE3_EQUATION),
                          kinds=list(PAPER_MODE_KINDS)),
        n_dof=int(m.K.shape[0]),
        tau=prob.tau, N=prob.N, n_states=prob.plant.n_states, n_states_full_order=prob.full.plant.n_states,
        disturbance=dict(rms_n=get("disturbance.rms"), f_max_hz=get("disturbance.f_max"),
                         intensity_n2s=float(prob.W[0, 0]), seed=seed),
        weights=dict(Q=get("controller.Q"), R=get("controller.R")),
        attenuation_db=ev["attenuation_db"],
        attenuation_db_full_order=ev_full["attenuation_db"],
        attenuation_db_time_simulation=(20 * np.log10(rms(sim_o.y) / rms(sim_c.y))).tolist(),
        max_voltage_v=float(np.max(np.abs(np.asarray(sim_c.u)))),
        max_voltage_v_per_actuator=np.max(np.abs(np.asarray(sim_c.u)), axis=0).tolist(),
        max_voltage_v_full_order=float(np.max(np.abs(np.asarray(sim_cf.u)))),
        disturbance_rms_time_simulation_n=rms(w).tolist(),
        actuator_peak_3sigma_v=ev["actuator_peak_3sigma"],
        closed_loop_stable=ev["stable"],
        closed_loop_stable_full_order=ev_full["stable"],
        spectral_radius=ev["spectral_radius"],
        spectral_radius_full_order=ev_full["spectral_radius"],
        pof_cost=float(res.cost), pof_cost_start=float(res.cost_start),
        time_vs_covariance_db=stat,
        voltage_limited=dict(
            voltage_limit_v=v_lim, R_scale=r_scale, R=get("controller.R") * r_scale,
            attenuation_db=ev_v["attenuation_db"], attenuation_db_full_order=ev_v_full["attenuation_db"],
            actuator_peak_3sigma_v=ev_v["actuator_peak_3sigma"], spectral_radius=ev_v["spectral_radius"],
            stable=ev_v["stable"], stable_full_order=ev_v_full["stable"],
        ),
        spillover_aware=dict(
            note="POF re-designed on the full-order plant (every mode below 2 kHz), started from the "
                 "reduced-model gains scaled into its stable region; output-weighted Q",
            start_scale=s_scale, stable=ev_s_full["stable"], spectral_radius=ev_s_full["spectral_radius"],
            attenuation_db_full_order=ev_s_full["attenuation_db"],
            attenuation_db_design_model=ev_s_red["attenuation_db"],
            actuator_peak_3sigma_v=ev_s_full["actuator_peak_3sigma"],
            attenuation_db_time_simulation_full_order=(
                20 * np.log10(rms(sim_sf_o.y) / rms(sim_sf.y))).tolist(),
            max_voltage_v=float(np.max(np.abs(np.asarray(sim_sf.u)))),
        ),
        baselines=dict(
            open_loop=dict(sensor_rms_v=ev["sensor_rms_open"]),
            direct_velocity_feedback=dict(gain=float(dvf.g), **{k: ev_dvf[k] for k in (
                "attenuation_db", "actuator_peak_3sigma", "spectral_radius", "stable")}),
            full_state_lqr=ev_lqr,
        ),
    )
    att = np.asarray(ev["attenuation_db"])
    summary["targets"] = dict(
        attenuation_20db_every_sensor=bool(np.all(att >= 20.0)),
        voltage_50v_every_actuator=summary["max_voltage_v"] <= 50.0,
        stable=ev["stable"],
        voltage_limited_attenuation_20db=bool(np.all(np.asarray(ev_v["attenuation_db"]) >= 20.0)),
    )

    filt = dict(filter_A=np.asarray(prob.filt.Af), filter_B=np.asarray(prob.filt.Bf),
                filter_C=np.asarray(prob.filt.Cf))
    io.save_statespace(out / "plant.npz", prob.plant, noise_psd=np.asarray(prob.W), **filt)
    io.save_statespace(out / "plant_full.npz", prob.full.plant, noise_psd=np.asarray(prob.W), **filt)
    # the same controllers on the plant that would be built (docs/realistic_loop.md)
    ev = realistic_evaluation_plant(design)
    fs_eval = sample_fast(ev, prob.tau, prob.N, prob.W)
    fs_des = sample_fast(evaluation_plant(design, n_modes=prob.reduced.n_modes, static=False), prob.tau, prob.N,
                         prob.W)
    v_lim_ = float(v_lim)
    op_e = loop_response(fs_eval, dvf_compensator(0.0, prob.tau, prob.N))
    op_d = loop_response(fs_des, dvf_compensator(0.0, prob.tau, prob.N))
    realistic = dict(
        plant=dict(**REALISTIC, n_modes=int(ev.n_modes), n_states=int(ev.plant.A.shape[0]),
                   layout=str(design.piezo.layout)),
        note="evaluation plant: every mode, 0.5 % modal damping, one-Delta computation delay, 2nd-order 2 kHz "
             "anti-aliasing filter; design model: the 6-mode plant, zero latency. Attenuation: worst axis.")
    for tag, Kx in (("paper_weights", K), ("voltage_limited", res_v.K), ("spillover_aware", res_s.K),
                    ("direct_velocity_feedback", dvf.K)):
        comp = pof_compensator(Kx, prob.tau)
        realistic[tag] = dict(
            design_model=assess(fs_des, comp, op_d, v_lim_),
            evaluation_plant=assess(fs_eval, delay_compensator(comp, REALISTIC["delay_steps"]), op_e, v_lim_))
    summary["realistic"] = realistic
    pw = realistic["paper_weights"]["evaluation_plant"]
    if pw["stable"]:
        log.info("realistic plant: paper POF stable (rho %.4g)", pw["spectral_radius"])
    else:  # what would be built does not work: a warning, not an info line
        log.warning("realistic plant (every mode, delay, AA filter): the paper POF is UNSTABLE (spectral radius "
                    "%.4g); its design-model attenuation does not describe the built platform", pw["spectral_radius"])
    io.save_npz(out / "controller.npz", K=np.asarray(K), tau=np.asarray(prob.tau),
                K_voltage_limited=np.asarray(res_v.K), K_spillover_aware=np.asarray(res_s.K),
                **{k: v for k, v in controller_arrays(pof_compensator(K, prob.tau)).items() if k != "tau"})
    io.save_npz(out / "plant_eval.npz", **plant_eval_arrays(ev, np.asarray(prob.W), prob.filt))
    io.export_json(design, out / "model.json")
    if get("output.plots"):
        t = np.arange(n_steps) * delta
        _figures(out, prob, t, w, sim_o, sim_c, K, get("output.dpi"))
    unstable = "closed loop unstable on this plant: no stationary RMS"
    undefined = {}
    if not ev_full["stable"]:
        undefined.update(attenuation_db_full_order=unstable, max_voltage_v_full_order=unstable + " (simulation diverged)")
    if not ev_v_full["stable"]:
        undefined["voltage_limited.attenuation_db_full_order"] = unstable
    if not ev_s_full["stable"]:
        undefined.update({"spillover_aware.attenuation_db_full_order": unstable,
                          "spillover_aware.attenuation_db_time_simulation_full_order": unstable,
                          "spillover_aware.max_voltage_v": unstable})
    if not ev_s_red["stable"]:
        undefined["spillover_aware.attenuation_db_design_model"] = unstable
    summary["wall_time_s"] = time.perf_counter() - t_start
    summary = with_verdict("paper", summary)
    write_json(out / "summary.json", summary, undefined=undefined)
    return summary
