"""``jaxplat run controllers``: controller structures on the design model and on the realistic plant.

Thin driver over :mod:`jaxplat.control.loop` (evaluation plant, fast-rate sampling, periodic
closed loop) and :mod:`jaxplat.control.controllers` (POF, DVF, low-pass DVF, PPF, lag and an
H2-refined dynamic compensator); docs/realistic_loop.md explains the physics and the
measured table.

Design model: 6 modes, the paper's Rayleigh damping, no AA filter, zero latency.
Evaluation plant: every mode of the FE model, ``controllers.modal_zeta`` modal damping,
a ``controllers.delay_steps`` fast-step computation delay and an AA filter per sensor.
Sensor: ``controllers.sensor`` (``"current"``, the paper's rate signal, or ``"charge"``, a
charge amplifier of gain ``controllers.charge_gain``; with a charge sensor the POF row is
dropped and PPF reads the charge signal without the leaky integrator).
Disturbance: the paper run's (``disturbance.rms`` N RMS per axis, band-limited to
``disturbance.f_max``).  A structure meets the target when, on the evaluation plant, it
is stable at 2x its gains with >= 20 dB on every sensor, >= 10 dB on RWA translation and
on base force, at <= ``controller.voltage_limit`` 3-sigma.

With ``controllers.synthesis`` the model-based rows follow (:mod:`.synthesis`): LQG, robust
H2 and its reduction, the full-state LQR bound, and with ``controllers.structured`` the row
"structured robust (n states)" (:mod:`jaxplat.control.structured`, settings
``controllers.structured_*``; ``summary.json`` key ``structured``).

Writes ``summary.json`` (every point of every sweep, the table rows, the target),
``table.md``, ``plant_eval.npz``, ``controller.npz`` (the best structure) and
``controllers/<name>.npz`` for every structure (docs/export.md), ``pareto.png`` and
``frf.png``.
"""

from __future__ import annotations

import dataclasses
import re
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ... import io, plot
from ...control.compensator import delay_compensator
from ...control.controllers import (
    assess,
    controller_arrays,
    design_dynamic,
    dvf_compensator,
    lag_compensator,
    lowpass_dvf_compensator,
    pof_compensator,
    ppf_compensator,
)
from ...control.loop import loop_frf, loop_response, sample_fast
from ...control.structured import StructuredSettings
from ...control.synthesis import MARGIN_SCALES, balanced_truncation, gain_margin_of, margins
from ...plant.disturbance import band_limit_filter
from ...plant.evalplant import evaluation_plant, plant_eval_arrays
from ...plant.scatter import Scatter, sample_design, sample_key
from ...plant.statespace import reduced_plant
from .. import config as cfgmod
from .common import log, paper_controller, problem_from_config, write_json
from .fields import CONTROLLERS as FIELDS  # the study's own section (with its defaults)
from .synthesis import (
    TARGET_BASE_DB,
    TARGET_RWA_DB,
    TEXTBOOK_LQG,
    structured_row,
    synthesis_rows,
    synthesis_score,
)
from .verdict import with_verdict

__all__ = ["FIELDS", "run"]



#: Gains swept per structure (chosen around each structure's 2x-gain stability limit on
#: the paper geometry, docs/realistic_loop.md).
SWEEPS = {
    "POF (paper weights)": [0.03, 0.1, 0.3, 1.0],
    "DVF": [0.03, 0.1, 0.3, 1.0, 3.0],
    "low-pass DVF 300 Hz": [1.0, 3.0, 10.0, 30.0, 100.0],
    "PPF 200 Hz": [2e3, 5e3, 1e4, 1.5e4, 2e4],
    "lag 300 Hz": [1.0, 3.0, 10.0, 30.0],
}


def _score(m, v_limit):
    if not (m["stable_2x"] and m.get("voltage_3sigma_v", np.inf) <= v_limit):
        return -np.inf
    return min(m["sensor_attenuation_db_min"] - 20, m["rwa_attenuation_db"] - 10, m["base_force_attenuation_db"] - 10)


def _slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_")


def run(cfg: dict, out_dir, quiet: bool = False) -> dict:
    """``jaxplat run controllers`` (module docstring)."""
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    get = lambda k: cfgmod.get(cfg, k)  # noqa: E731
    v_lim = float(get("controller.voltage_limit"))
    d_cfg = cfgmod.design_from_config(cfg)
    layout = get("controllers.layout")
    d_des = dataclasses.replace(d_cfg, piezo=dataclasses.replace(d_cfg.piezo, layout=layout))
    d_eval = dataclasses.replace(d_des, damping=dataclasses.replace(
        d_des.damping, model="modal", modal_zeta=jnp.asarray(get("controllers.modal_zeta"),
                                                             dtype=d_des.damping.modal_zeta.dtype)))
    aa_order, aa_cut, delay = int(get("controllers.aa_order")), float(get("controllers.aa_cut_hz")), \
        int(get("controllers.delay_steps"))
    sensor, q_gain = get("controllers.sensor"), float(get("controllers.charge_gain"))
    if sensor == "charge" and aa_order == 0:
        raise cfgmod.ConfigError("controllers.sensor = 'charge' needs controllers.aa_order >= 1 (the charge rows' "
                                 "static correction enters the loop through the AA filter)")
    _, prob = problem_from_config(cfg, d_des)  # the paper run's sampling, weights and disturbance
    tau, N, W = prob.tau, prob.N, prob.W
    sk = dict(sensor=sensor, charge_gain=q_gain)
    ev_des = evaluation_plant(d_des, n_modes=prob.reduced.n_modes, static=False, **sk)
    ev_eval = evaluation_plant(d_eval, aa_order=aa_order, aa_cut_hz=aa_cut, full=reduced_plant(d_eval, f_max_hz=np.inf),
                               **sk)
    fs = {"design_model": sample_fast(ev_des, tau, N, W), "evaluation_plant": sample_fast(ev_eval, tau, N, W)}
    lag = {"design_model": 0, "evaluation_plant": delay}
    op = {k: loop_response(v, dvf_compensator(0.0, tau, N)) for k, v in fs.items()}
    log.info("controllers: tau = %.4g s, N = %d; evaluation plant %d modes, %d states", tau, N, ev_eval.n_modes,
             ev_eval.plant.A.shape[0])
    K = paper_controller(cfg, prob).K
    builders = {
        "POF (paper weights)": lambda s: pof_compensator(K * s, tau),
        "DVF": lambda g: dvf_compensator(g, tau, N),
        "low-pass DVF 300 Hz": lambda g: lowpass_dvf_compensator(g, 300.0, 0.7, tau, N),
        "PPF 200 Hz": lambda g: ppf_compensator(g, 200.0, 0.7, tau, N),
        "lag 300 Hz": lambda g: lag_compensator(g, 300.0, tau, N),
    }
    sweeps_of = dict(SWEEPS)
    if sensor == "charge":
        # the POF gains are designed for the paper's rate signal: not applicable.  PPF reads the
        # charge (strain) signal directly; its gains are the rate sweep's times G_c / G_q, the
        # same loop gain as the integrated rate signal above the leak frequency.
        builders.pop("POF (paper weights)")
        s_q = float(d_des.piezo.gc) / q_gain
        builders["PPF 200 Hz"] = lambda g: ppf_compensator(g, 200.0, 0.7, tau, N, integrate=False)
        sweeps_of["PPF 200 Hz"] = [g * s_q for g in SWEEPS["PPF 200 Hz"]]
    sweeps, rows, best = {}, [], {}
    for name, build in builders.items():
        pts = []
        for g in sweeps_of[name]:
            c = build(g)
            pts.append(dict(gain=float(g), **{k: assess(fs[k], delay_compensator(c, lag[k]), op[k], v_lim)
                                             for k in fs}))
        sweeps[name] = pts
        scores = [_score(p["evaluation_plant"], v_lim) for p in pts]
        i = int(np.argmax(scores)) if np.isfinite(max(scores)) else (len(pts) - 1 if name.startswith("POF") else 0)
        rows.append(dict(structure=name, **pts[i]))
        best[name] = build(pts[i]["gain"])
        log.info("controllers: %s done", name)
    # a general dynamic compensator: the best low-pass DVF refined by gradient on the design
    # model's H2 cost (with the evaluation plant's delay), then judged like the others
    steps = int(get("controllers.h2_steps"))
    if steps > 0:
        fs_h2 = sample_fast(ev_des, tau, N, W, shaped=False, noise="held")
        try:
            c_h2, hist = design_dynamic(fs_h2, best["low-pass DVF 300 Hz"], prob.Q, prob.R, steps=steps,
                                        learning_rate=0.02, delay=delay)
            pt = dict(gain=1.0, h2_cost=[float(hist[0]), float(hist[-1])],
                      **{k: assess(fs[k], delay_compensator(c_h2, lag[k]), op[k], v_lim) for k in fs})
            sweeps["H2-refined dynamic"] = [pt]
            rows.append(dict(structure="H2-refined dynamic", **pt))
            best["H2-refined dynamic"] = c_h2
        except ValueError as exc:  # the start was not stabilising on the design model
            log.warning("controllers: H2 refinement skipped: %s", exc)

    synth = None
    if get("controllers.synthesis"):
        # model-based rows, designed and judged on the evaluation plant (docs/synthesis.md)
        synth = synthesis_rows(fs["evaluation_plant"], op["evaluation_plant"], ev_eval, W, prob.f_max, N, delay,
                               v_lim, int(get("controllers.reduced_order")), log=log.info)
        for name, m in synth["rows"].items():
            c = synth["compensators"][name]
            pt = dict(gain=1.0, design_model=assess(fs["design_model"], delay_compensator(c, lag["design_model"]),
                                                    op["design_model"], v_lim), evaluation_plant=m)
            sweeps[name] = [pt]
            rows.append(dict(structure=name, **pt))
            best[name] = c
        log.info("controllers: synthesis done (%.1f s)", synth["timing_s"]["total"])
    structured = None
    running = {}  # a row's compensator as it runs, where it is not delay_compensator(best[name], delay)
    if synth is not None and get("controllers.structured"):
        structured = _structured(get, synth, fs, op, ev_eval, d_eval, prob, N, delay, v_lim, sk, aa_order, aa_cut)
        if structured is not None:
            name, c, pt = structured.pop("name"), structured.pop("compensator"), structured.pop("point")
            sweeps[name] = [pt]
            rows.append(dict(structure=name, **pt))
            best[name] = c
            running[name] = structured.pop("running")
    # margins of every row at the gain scales of the synthesis (all channels at once) and
    # with one extra fast step of delay
    for r in rows:
        m = r["evaluation_plant"]
        if "margins" not in m:
            m["margins"] = margins(fs["evaluation_plant"], best[r["structure"]], delay, scales=MARGIN_SCALES)
            m["gain_margin"] = gain_margin_of(m["margins"]["scales"], m["margins"]["spectral_radius"])
            m["meets_synthesis_target"] = bool(synthesis_score(m, v_lim) >= 0)

    # every file holds the compensator as it runs: the computation delay inside (Dc = 0)
    def runs(name):
        return running[name] if name in running else delay_compensator(best[name], delay)

    # the best row: robust on [0.5, 2] with the extra delay (synthesis_score), preferring what a
    # flight computer runs (at most controllers.reduced_order states and the delay register, as
    # it runs), then the old target's score
    n_max = int(get("controllers.reduced_order")) + int(fs["evaluation_plant"].Gamma.shape[1]) * delay

    def rank(r):
        m = r["evaluation_plant"]
        a, b = synthesis_score(m, v_lim), _score(m, v_lim)
        big = runs(r["structure"]).n_states > n_max
        return (not np.isfinite(a), big, -a if np.isfinite(a) else 0.0, -b if np.isfinite(b) else np.inf)

    top = sorted(rows, key=rank)[0]["structure"]
    (out / "controllers").mkdir(exist_ok=True)

    for name in best:
        io.save_npz(out / "controllers" / f"{_slug(name)}.npz",
                    **controller_arrays(runs(name), K if name.startswith("POF") else None), delay_steps_inside=delay)
    io.save_npz(out / "controller.npz", **controller_arrays(runs(top), K if top.startswith("POF") else None),
                delay_steps_inside=delay)
    arrs = plant_eval_arrays_of(ev_eval, prob)
    io.save_npz(out / "plant_eval.npz", **arrs)
    io.write_text(out / "table.md", _table(rows) + "\n")
    summary = dict(
        layout=layout, sensor=sensor, charge_gain_v_per_c=q_gain if sensor == "charge" else None,
        tau=tau, N=N, delay_steps=delay, aa_filter=dict(order=aa_order, cut_hz=aa_cut),
        modal_zeta=float(get("controllers.modal_zeta")), n_states_evaluation_plant=int(ev_eval.plant.A.shape[0]),
        voltage_limit_v=v_lim, rows=rows, sweeps=sweeps, best_structure=top,
        target_met=bool(any(r["evaluation_plant"]["meets_target"] for r in rows)),
        synthesis_target=dict(base_force_db=TARGET_BASE_DB, rwa_db=TARGET_RWA_DB, voltage_limit_v=v_lim,
                              gain_scales=list(MARGIN_SCALES), extra_delay_steps=1),
        synthesis_target_met=bool(any(r["evaluation_plant"].get("meets_synthesis_target") for r in rows)),
        notes=("attenuation = 20 log10(open / closed) RMS over the fast instants, worst axis for RWA translation "
               "and base force; unstable loops have no attenuation"),
    )
    if get("output.plots"):
        dpi = int(get("output.dpi"))
        plot.save(plot.plot_controller_pareto(sweeps, v_lim), out / "pareto.png", dpi)
        if synth is not None:
            plot.save(plot.plot_synthesis_pareto(synth["robust_candidates"], {r["structure"]: r for r in rows}, sweeps,
                                                 synth["lqr_bound"], v_lim), out / "synthesis.png", dpi)
        fsw = sample_fast(ev_eval, tau, N, W, shaped=False)
        freqs = np.logspace(0, np.log10(0.45 / float(fsw.delta)), 400)
        h_open = np.abs(np.asarray(loop_frf(fsw, dvf_compensator(0.0, tau, N), freqs)))
        closed = {n: np.abs(np.asarray(loop_frf(fsw, delay_compensator(best[n], delay), freqs)))
                  for n in best if not n.startswith("POF")}
        plot.save(plot.plot_controller_frf(freqs, h_open, closed), out / "frf.png", dpi)
    if synth is not None:
        summary["lqr_bound"] = synth["lqr_bound"]
        summary["synthesis"] = dict(robust_candidates=synth["robust_candidates"], robust_best=synth["robust_best"],
                                    reduction=synth["reduction"], reduced_tried=synth["reduced_tried"],
                                    timing_s=synth["timing_s"], textbook_lqg=TEXTBOOK_LQG)
        lb = synth["lqr_bound"]["at_voltage_limit"]
        log.info("controllers: full-state LQR bound at %.3g V: base force %.2f dB, RWA %.2f dB (the physical limit)",
                 lb["voltage_3sigma_v"], lb["base_force_attenuation_db"], lb["rwa_attenuation_db"])
    if structured is not None:
        summary["structured"] = structured["report"]
    summary["wall_time_s"] = time.perf_counter() - t_start
    summary = with_verdict("controllers", summary)
    write_json(out / "summary.json", summary, indent=1)
    return summary


def _structured(get, synth, fs, op, ev_eval, d_eval, prob, N, delay, v_lim, sk, aa_order, aa_cut):
    """The row "structured robust (n states)" (:func:`.synthesis.structured_row`), or None when the
    robust H2 cannot be reduced to the order."""
    order = int(get("controllers.structured_order"))
    fs_e, op_e = fs["evaluation_plant"], op["evaluation_plant"]
    m = int(fs_e.Gamma.shape[1])
    try:
        start, _ = balanced_truncation(synth["compensators"]["robust H2"], order - m * delay)
    except ValueError as exc:
        log.warning("controllers: structured synthesis skipped: %s", exc)
        return None
    settings = StructuredSettings(
        steps=int(get("controllers.structured_steps")), max_seconds=float(get("controllers.structured_seconds")),
        scales=tuple(float(x) for x in np.ravel(get("controllers.structured_scales"))),
        extra_delay=int(get("controllers.structured_extra_delay")),
        model_weight=float(get("controllers.structured_model_weight")), v_limit=v_lim,
        form=str(get("controllers.structured_form")), smooth_max_p=float(get("controllers.structured_smooth_max_p")),
        barrier_decay=float(get("controllers.structured_barrier_decay")))
    platforms = []
    seed = int(get("controllers.structured_seed"))
    for i in range(int(get("controllers.structured_platforms"))):
        d_i = sample_design(d_eval, sample_key(seed, i), Scatter())
        ev_i = evaluation_plant(d_i, aa_order=aa_order, aa_cut_hz=aa_cut, full=reduced_plant(d_i, f_max_hz=np.inf),
                                **sk)
        fs_i = sample_fast(ev_i, prob.tau, N, prob.W)
        platforms.append((fs_i, loop_response(fs_i, dvf_compensator(0.0, prob.tau, N))))
    res = structured_row(fs_e, op_e, ev_eval, prob.W, prob.f_max, N, delay, v_lim, start, settings,
                         n_modes=int(get("controllers.structured_modes")) or int(ev_eval.n_modes), platforms=platforms,
                         log=log.info)
    name = f"structured robust ({res['running'].n_states} states)"  # as it runs, the delay included
    comp = res["compensator"]
    pt = dict(gain=1.0, design_model=assess(fs["design_model"], comp, op["design_model"], v_lim),  # no delay there
              evaluation_plant=res["row"])
    res["report"]["seed"] = seed
    log.info("controllers: %s: base %.2f dB, RWA %.2f dB, %.2f V (%.1f s)", name,
             res["row"].get("base_force_attenuation_db", np.nan), res["row"].get("rwa_attenuation_db", np.nan),
             res["row"].get("voltage_3sigma_v", np.nan), res["report"]["timing_s"]["total"])
    return dict(name=name, compensator=comp, running=res["running"], point=pt, report=res["report"])


def plant_eval_arrays_of(ev, prob) -> dict:
    """``plant_eval.npz`` arrays of an evaluation plant under the paper run's disturbance."""
    return plant_eval_arrays(ev, np.asarray(prob.W), band_limit_filter(prob.f_max, q=prob.W.shape[0]))


def _table(rows) -> str:
    def f(m, k):
        return f"{m[k]:.1f}" if k in m else "unstable"

    lines = ["| structure | gain | plant | sensors 1-4 / 5-8 (dB, worst) | RWA (dB) | base (dB) | 3 sigma V | rho "
             "| rho at 2x | gain margin | target |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        for k, label in (("design_model", "design model"), ("evaluation_plant", "evaluation plant")):
            m = r[k]
            s = m.get("sensor_attenuation_db")
            sens = f"{min(s[:4]):.1f} / {min(s[4:]):.1f}" if s else "unstable"
            tgt = ("yes" if m["meets_target"] else "no") if k == "evaluation_plant" else "-"
            gm = f"{m['gain_margin']:.2f}x" if "gain_margin" in m else "-"
            lines.append(f"| {r['structure']} | {r['gain']:.3g} | {label} | {sens} | {f(m, 'rwa_attenuation_db')} "
                         f"| {f(m, 'base_force_attenuation_db')} | {f(m, 'voltage_3sigma_v')} "
                         f"| {m['spectral_radius']:.6f} | {m['spectral_radius_2x']:.6f} | {gm} | {tgt} |")
    return "\n".join(lines)
