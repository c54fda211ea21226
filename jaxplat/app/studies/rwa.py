"""``jaxplat run rwa``: wheel-speed sweep, open vs closed loop with the paper's POF design.

Thin driver over :mod:`jaxplat.rwa` (harmonic response, sweep, time-simulation check)
and :mod:`jaxplat.plot` (waterfall, Campbell, RMS vs speed); docs/rwa.md.
"""

from __future__ import annotations

import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ... import io, plot
from ...control.compensator import delay_compensator
from ...control.controllers import dvf_compensator
from ...control.pof import closed_loop
from ...control.sampling import sample
from ...kernels.linalg import spectral_radius
from ...plant.disturbance import HarmonicWheel, harmonic_wheel, imbalance_wheel, ithaco_e_wheel
from ...plant.statespace import wheel_plant
from ...realistic import loop_decay, realistic_loop, realistic_plant
from ...runtime.process import Watchdog, blas_threads
from ...rwa import (
    BASE_FORCE,
    OUTPUT_LABELS,
    RWA_MOTION,
    SENSORS,
    harmonic_table,
    loop_sweep,
    mode_crossings,
    output_matrix,
    rss,
    simulate_wheel,
    sweep,
)
from .. import config as cfgmod
from .common import (
    check_simulation_length,
    load_run_controller,
    log,
    paper_controller,
    problem_from_config,
    write_json,
)
from .fields import RWA as FIELDS  # the study's own section (with its defaults)
from .verdict import with_verdict

__all__ = ["FIELDS", "run", "wheel_from_config", "attenuation"]




def _get(cfg, key):
    return cfgmod.get(cfg, key)


def wheel_from_config(cfg) -> HarmonicWheel:
    """The wheel disturbance model of a configuration (``rwa.wheel``; ``harmonics``: ``rwa.harmonics.*``)."""
    if _get(cfg, "rwa.wheel") == "harmonics":
        h = {k: np.ravel(np.asarray(_get(cfg, f"rwa.harmonics.{k}"), dtype=float))
             for k in ("ratio", "radial_force_n", "axial_force_n", "radial_torque_nm")}
        return harmonic_wheel(h["ratio"], h["radial_force_n"], h["axial_force_n"], h["radial_torque_nm"],
                              float(_get(cfg, "rwa.harmonics.reference_rpm")),
                              name=f"harmonics at {float(_get(cfg, 'rwa.harmonics.reference_rpm')):g} rpm (rwa.harmonics)")
    if _get(cfg, "rwa.wheel") == "imbalance":
        return imbalance_wheel(float(_get(cfg, "rwa.Us_gcm")), float(_get(cfg, "rwa.Ud_gcm2")))
    return ithaco_e_wheel()


#: Output groups of the sweep: the 17 rows of :func:`jaxplat.rwa.output_matrix` (design model) and
#: the 14 ``z`` rows of the evaluation plant (``--from RUN``: sensors, RWA translation, base force).
GROUPS = dict(sensors=SENSORS, rwa_motion=RWA_MOTION, rwa_translation=slice(8, 11), rwa_rotation=slice(11, 14),
              base_force=BASE_FORCE)
EVAL_GROUPS = dict(sensors=slice(0, 8), rwa_translation=slice(8, 11), base_force=slice(11, 14))


def _summary_block(sw, prefix, groups=None):
    g = GROUPS if groups is None else groups
    rms = sw["rms"]
    out = {
        f"{prefix}sensor_rms_v": rms[:, g["sensors"]].tolist(),
        f"{prefix}sensor_rss_v": rss(rms, g["sensors"]).tolist(),
    }
    if "rwa_motion" in g:
        out[f"{prefix}rwa_motion_rms"] = rms[:, g["rwa_motion"]].tolist()
    out[f"{prefix}rwa_translation_rss_m"] = rss(rms, g["rwa_translation"]).tolist()
    if "rwa_rotation" in g:
        out[f"{prefix}rwa_rotation_rss_rad"] = rss(rms, g["rwa_rotation"]).tolist()
    out[f"{prefix}base_force_rms_n"] = rms[:, g["base_force"]].tolist()
    out[f"{prefix}base_force_rss_n"] = rss(rms, g["base_force"]).tolist()
    return out


def attenuation(rms_open, rms_closed, rpm, groups=None) -> tuple[dict, dict]:
    """Attenuation (dB) of each output group per speed, and the reason of every undefined one.

    Args:
        rms_open, rms_closed: (n_rpm, n_outputs) RMS over the sweep.
        rpm: (n_rpm,) speeds.
        groups: the output groups (:data:`GROUPS`, the default, or :data:`EVAL_GROUPS`).

    Returns:
        ``({group: (n_rpm,) dB, NaN where undefined}, {"attenuation_db.GROUP[i]": reason})``:
        the attenuation ``20 log10(open / closed)`` is undefined where an RMS is 0 (at
        0 rpm the wheel exerts no force, so both are 0); ``summary.json`` writes those
        entries as ``null`` and lists them under ``undefined``.
    """
    g = GROUPS if groups is None else groups
    att, undefined = {}, {}
    for name, sl in (("sensor_rss", g["sensors"]), ("rwa_translation_rss", g["rwa_translation"]),
                     ("base_force_rss", g["base_force"])):
        o, c = rss(rms_open, sl), rss(rms_closed, sl)
        ok = (o > 0) & (c > 0) & np.isfinite(o) & np.isfinite(c)
        db = np.full(o.shape, np.nan)
        db[ok] = 20 * np.log10(o[ok] / c[ok])
        for i in np.flatnonzero(~ok):
            if o[i] == 0 and c[i] == 0:
                why = (f"{float(rpm[i]):g} rpm: no wheel disturbance, open- and closed-loop RMS both 0 (0/0)"
                       if float(rpm[i]) == 0 else f"{float(rpm[i]):g} rpm: open- and closed-loop RMS both 0 (0/0)")
            elif c[i] == 0:
                why = f"{float(rpm[i]):g} rpm: closed-loop RMS 0 (attenuation infinite)"
            elif o[i] == 0:
                why = f"{float(rpm[i]):g} rpm: open-loop RMS 0 (attenuation minus infinity)"
            else:
                why = f"{float(rpm[i]):g} rpm: non-finite RMS (open {float(o[i])}, closed {float(c[i])})"
            undefined[f"attenuation_db.{name}[{i}]"] = why
        att[name] = db
    return att, undefined


def _worst(rpm, vals) -> dict:
    """The speed of the largest of ``vals`` (S,) and that value."""
    v = np.asarray(vals)
    i = int(np.argmax(v))
    return dict(rpm=float(rpm[i]), value=float(v[i]))


def _closed_summary(sw_o, sw_c, rpm, open_block, groups=None) -> tuple[dict, dict]:
    """The closed-loop keys of ``summary.json`` (per-speed blocks, attenuation, worst speeds, actuator
    voltages) from the two sweeps, and the reasons of the undefined attenuations."""
    g = GROUPS if groups is None else groups
    blk_c = _summary_block(sw_c, "closed_", g)
    att, undefined = attenuation(sw_o["rms"], sw_c["rms"], rpm, g)
    keys = ("sensor_rss_v", "rwa_translation_rss_m", "base_force_rss_n")
    return dict(**blk_c, attenuation_db={k: v.tolist() for k, v in att.items()},
                worst_case_speed={k: dict(open=_worst(rpm, open_block["open_" + k]),
                                          closed=_worst(rpm, blk_c["closed_" + k])) for k in keys},
                closed_actuator_rms_v=sw_c["voltage_rms"].tolist(),
                closed_actuator_peak_bound_v=sw_c["voltage_peak_bound"].tolist(),
                closed_actuator_worst=dict(rms=_worst(rpm, np.max(sw_c["voltage_rms"], axis=1)),
                                           peak_bound=_worst(rpm, np.max(sw_c["voltage_peak_bound"], axis=1)))), \
        undefined


def _write_sweep(out, get, sw_o, sw_c, rpm, labels, mode_f, wheel, cross, groups, wd,
                 closed_label="closed loop (POF)"):
    """``sweep.npz`` and, with ``output.plots``, the waterfalls, the Campbell diagram and the RMS
    against speed (no closed-loop arrays or RMS plot when ``sw_c`` is None: an unstable loop)."""
    closed = {} if sw_c is None else dict(h0_closed=sw_c["h0_abs"], rms_closed=sw_c["rms"])
    io.save_npz(out / "sweep.npz", rpm=rpm, freqs_hz=sw_o["freqs_hz"], amplitude=sw_o["amplitude"], h=sw_o["h"],
                kind=sw_o["kind"], h0_open=sw_o["h0_abs"], rms_open=sw_o["rms"], **closed,
                output_labels=np.asarray(labels))
    if not get("output.plots"):
        return
    wd.phase("plots")
    dpi, fmax, g = int(get("output.dpi")), float(get("rwa.f_max_plot")), groups
    plot.save(plot.plot_waterfall(sw_o, sw_c, mode_f, group=g["sensors"], f_max=fmax, closed_label=closed_label),
              out / "waterfall.png", dpi)
    plot.save(plot.plot_waterfall(sw_o, sw_c, mode_f, group=g["base_force"], f_max=fmax, unit="N",
                                  title="Waterfall: force transmitted to the base (nodes 22-25)",
                                  closed_label=closed_label), out / "waterfall_base_force.png", dpi)
    plot.save(plot.plot_campbell(wheel, rpm[-1], mode_f, crossings=cross["in_range"], f_max=fmax, rpm_min=rpm[0]),
              out / "campbell.png", dpi)
    if sw_c is not None:
        plot.save(plot.plot_sweep(rpm, {
            "sensors (root-sum-square of 8)": (rss(sw_o["rms"], g["sensors"]), rss(sw_c["rms"], g["sensors"]), "V"),
            "RWA centroid translation": (rss(sw_o["rms"], g["rwa_translation"]),
                                         rss(sw_c["rms"], g["rwa_translation"]), "m"),
            "force transmitted to the base": (rss(sw_o["rms"], g["base_force"]), rss(sw_c["rms"], g["base_force"]),
                                              "N"),
        }, closed_label=closed_label), out / "sweep_rms.png", dpi)


def run(cfg: dict, out_dir, quiet: bool = False) -> dict:
    """``jaxplat run rwa``: wheel-speed sweep open vs closed loop with the paper's POF design.

    The controller is designed as in ``jaxplat run paper`` (paper weights); with ``rwa.from_run``
    (``--from RUN``) it is a finished run's design and controller on its every-mode evaluation
    plant (:func:`_run_from`).  Writes
    ``summary.json``, ``sweep.npz`` and ``waterfall.png``, ``waterfall_base_force.png``,
    ``campbell.png``, ``sweep_rms.png``.
    """
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with blas_threads(int(_get(cfg, "rwa.blas_threads"))), Watchdog(300.0, None, "rwa") as wd:
        if _get(cfg, "rwa.from_run"):
            return _run_from(cfg, out, wd, t_start)
        return _run_rwa(cfg, out, quiet, cfgmod.design_from_config(cfg), wd, t_start)


def _run_rwa(cfg, out, quiet, design, wd, t_start):
    get = lambda k: cfgmod.get(cfg, k)  # noqa: E731
    wd.phase("nominal problem")
    log.info("rwa: building the nominal problem and designing the POF controller")
    _, prob = problem_from_config(cfg, design)
    if float(_get(cfg, "rwa.check_seconds")) > 0:
        check_simulation_length(_get(cfg, "rwa.check_seconds"), prob.tau, "rwa.check_seconds")
    res = paper_controller(cfg, prob)
    K = res.K
    wd.phase("sweep")
    log.info("rwa: sweep of %d speeds", int(_get(cfg, "rwa.n_rpm")))
    which = _get(cfg, "rwa.plant")
    red = prob.reduced if which == "reduced" else prob.full
    plant = wheel_plant(red, design.n_sub)
    Cz = output_matrix(red)
    wheel = wheel_from_config(cfg)
    rpm = np.linspace(float(_get(cfg, "rwa.rpm_min")), float(_get(cfg, "rwa.rpm_max")), int(_get(cfg, "rwa.n_rpm")))
    sw_o = sweep(plant, jnp.zeros_like(K), prob.tau, wheel, rpm, Cz)
    sw_c = sweep(plant, K, prob.tau, wheel, rpm, Cz)
    sys_eval = prob.sys if which == "reduced" else sample(red.plant, prob.tau, prob.N)
    rho = float(spectral_radius(closed_loop(sys_eval, K, red.plant.C)))
    mode_f = np.asarray(prob.reduced.omega) / (2 * np.pi)
    cross = mode_crossings(mode_f, wheel, rpm[-1], rpm[0])

    blk_o = _summary_block(sw_o, "open_")
    closed, undefined = _closed_summary(sw_o, sw_c, rpm, blk_o)
    # time-simulation check at one speed
    check = None
    secs = float(_get(cfg, "rwa.check_seconds"))
    if secs > 0:
        wd.phase("time-simulation check")
        log.info("rwa: time-simulation check at %.0f rpm", float(_get(cfg, "rwa.check_rpm")))
        rpm_c = float(_get(cfg, "rwa.check_rpm"))
        H = harmonic_table(wheel)[0].size
        phases = np.asarray(jax.random.uniform(jax.random.PRNGKey(int(get("disturbance.seed"))), (H,),
                                               maxval=2 * np.pi))
        check = {}
        for name, Kx in (("open", jnp.zeros_like(K)), ("closed", K)):
            t, z, zp = simulate_wheel(plant, Kx, prob.tau, wheel, rpm_c, phases, secs, Cz)
            scale = np.max(np.abs(zp), axis=0)
            scale = np.where(scale > 0, scale, 1.0)
            check[name] = dict(max_rel_error=float(np.max(np.abs(z - zp) / scale)),
                               sim_rms_sensor_rss_v=float(rss(np.sqrt(np.mean(z**2, 0)), SENSORS)))
        check["rpm"] = rpm_c
        check["seconds"] = secs
        check["note"] = ("exact simulation (wheel as exosystem) started in the predicted periodic steady "
                         "state; max_rel_error is the largest deviation from the predicted waveform, per "
                         "output relative to its peak")
    summary = dict(
        wheel=dict(name=wheel.name, unverified=list(wheel.unverified), kind=_get(cfg, "rwa.wheel")),
        plant=which, n_states=int(plant.n_states), tau=prob.tau, N=prob.N,
        closed_loop_spectral_radius=rho,
        mode_frequencies_hz=mode_f.tolist(),
        rpm=rpm.tolist(),
        output_labels=list(OUTPUT_LABELS),
        **blk_o, **closed,
        crossings=cross,
        time_simulation_check=check,
        notes=("RMS over the fast instants of the sampled-data loop, expected over the random harmonic "
               "phases: sqrt(sum_i a_i^2 mean_l |y_il|^2 / 2) (independent harmonics). Open loop = the "
               "continuous FRF; closed loop = lifted periodic response (zeroth harmonic for the "
               "waterfall, exact fast-instant mean square for RMS). See jaxplat/rwa.py."),
    )
    summary["wall_time_s"] = time.perf_counter() - t_start
    _write_sweep(out, get, sw_o, sw_c, rpm, OUTPUT_LABELS, mode_f, wheel, cross, GROUPS, wd)
    summary = with_verdict("rwa", summary, float(get("controller.voltage_limit")))
    write_json(out / "summary.json", summary, indent=1, undefined=undefined)
    if not quiet:
        wc = closed["worst_case_speed"]["sensor_rss_v"]
        log.info("rwa: worst sensor speed open %.0f rpm, closed %.0f rpm", wc["open"]["rpm"], wc["closed"]["rpm"])
    return summary


def _run_from(cfg, out, wd, t_start):
    """``--from RUN``: a finished run's design and controller (as it runs) over the sweep, on its
    evaluation plant with every mode (the run's damping, AA filter, sensor and delay) driven by the
    wheel's six inputs at node 1 (:func:`jaxplat.rwa.loop_sweep`)."""
    get = lambda k: cfgmod.get(cfg, k)  # noqa: E731
    wd.phase("the run's plant")
    src = load_run_controller(get("rwa.from_run"), "rwa.from_run")
    st, comp, d = src["settings"], src["comp"], src["design"]
    tau, N = float(comp.tau), int(comp.N)
    m = int(comp.Cc.shape[1])
    loop = realistic_loop(d, tau=tau, N=N, W=np.eye(3), f_max_hz=np.inf, aa_order=st["aa_order"],
                          aa_cut_hz=st["aa_cut_hz"], delay_steps=max(st["delay_steps"] - src["delay_inside"], 0),
                          sensor=st["sensor"], charge_gain=st["charge_gain"])
    rp = realistic_plant(d, loop, inputs="wheel")
    running = delay_compensator(comp, loop.delay_steps)
    decay = np.asarray(loop_decay(rp.fs, running, tau))
    rho = float(np.exp(-np.min(decay) * tau))
    log.info("rwa --from %s: %d-state controller on the %d-mode evaluation plant, spectral radius %.6g",
             get("rwa.from_run"), int(running.n_states), loop.n_all, rho)
    wheel = wheel_from_config(cfg)
    rpm = np.linspace(float(get("rwa.rpm_min")), float(get("rwa.rpm_max")), int(get("rwa.n_rpm")))
    wd.phase("sweep")
    log.info("rwa: sweep of %d speeds x %d harmonics, open and closed loop", rpm.size, harmonic_table(wheel)[0].size)
    sw_o = loop_sweep(rp.ev, rp.fs, dvf_compensator(0.0, tau, N, m=m), wheel, rpm)
    sw_c = loop_sweep(rp.ev, rp.fs, running, wheel, rpm) if rho < 1.0 else None
    fmax = float(get("rwa.f_max_plot"))
    mode_f = np.asarray(rp.full.omega) / (2 * np.pi)
    mode_f = mode_f[mode_f <= fmax] if np.any(mode_f <= fmax) else mode_f[:1]
    cross = mode_crossings(mode_f, wheel, rpm[-1], rpm[0])
    summary = dict(
        wheel=dict(name=wheel.name, unverified=list(wheel.unverified), kind=get("rwa.wheel")),
        plant="evaluation", from_run=str(get("rwa.from_run")),
        controller=dict(n_states=int(running.n_states), delay_steps_inside=src["delay_inside"], N=N, tau=tau),
        evaluation_plant=dict(n_modes=loop.n_all, modal_zeta=st["modal_zeta"], aa_order=loop.aa_order,
                              aa_cut_hz=loop.aa_cut_hz, delay_steps=st["delay_steps"], sensor=st["sensor"]),
        n_states=int(rp.fs.Phi.shape[0] + running.n_states), tau=tau, N=N,
        closed_loop_spectral_radius=rho, slowest_decay_rate=float(np.min(decay)),
        mode_frequencies_hz=mode_f.tolist(), rpm=rpm.tolist(), output_labels=list(rp.ev.z_names),
        **_summary_block(sw_o, "open_", EVAL_GROUPS), crossings=cross, time_simulation_check=None,
        notes=("The run's compensator as it runs (its delay inside) on its evaluation plant with every mode, the "
               "wheel's forces and torques at node 1 entering continuously (jaxplat.control.loop.loop_harmonic: "
               "exact at the fast instants). RMS over the fast instants, expected over the random harmonic phases; "
               "voltages: the compensator's outputs at the fast instants."),
    )
    undefined = {}
    if sw_c is None:
        log.warning("rwa --from: the run's loop is UNSTABLE on its evaluation plant (spectral radius %.6g): no "
                    "closed-loop sweep", rho)
    else:
        closed, undefined = _closed_summary(sw_o, sw_c, rpm, summary, EVAL_GROUPS)
        summary.update(closed)
    summary["wall_time_s"] = time.perf_counter() - t_start
    _write_sweep(out, get, sw_o, sw_c, rpm, rp.ev.z_names, mode_f, wheel, cross, EVAL_GROUPS, wd,
                 closed_label="closed loop (the run's controller)")
    summary = with_verdict("rwa", summary, float(get("controller.voltage_limit")))
    write_json(out / "summary.json", summary, indent=1, undefined=undefined)
    return summary
