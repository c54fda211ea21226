"""The model-based rows of ``jaxplat run controllers``: textbook LQG, robust H2, reduced orders, the LQR bound.

Thin driver over :mod:`jaxplat.control.synthesis` (docs/synthesis.md).  Everything is
designed on the evaluation plant with every mode and judged on the same plant: the
attenuation is "on the evaluation plant", the margins are the spectral radii at every
gain scale of :data:`~jaxplat.control.synthesis.MARGIN_SCALES` and with one extra fast
step of delay.
"""

from __future__ import annotations

import time

import numpy as np

from ...control.compensator import delay_compensator
from ...control.controllers import assess
from ...control.loop import loop_response
from ...control.synthesis import (
    DECAY_RATE_MIN,
    MARGIN_SCALES,
    H2Weights,
    balanced_truncation,
    disk_margin,
    gain_margin_of,
    lqg_compensator,
    lqr_bound,
    margins,
    tune_robust,
)

__all__ = ["TEXTBOOK_LQG", "REDUCED_ORDERS", "synthesis_rows", "synthesis_score", "structured_row", "unstable_poles"]

#: The textbook digital LQG of the table: the base-force and RWA weights of the robust
#: design, 10 % sensor noise, no input noise and no roll-off (docs/synthesis.md).
TEXTBOOK_LQG = dict(r=1e-3, noise=0.1, input_noise=0.0)

#: Orders at which the robust compensator is reduced and reported.
REDUCED_ORDERS = (10, 20, 30, 40)

#: The acceptance of the synthesis (docs/synthesis.md): worst-axis base force and RWA translation.
TARGET_BASE_DB, TARGET_RWA_DB = 15.0, 6.0


def synthesis_score(m: dict, v_limit: float) -> float:
    """``min(base - 15, rwa - 6)`` dB for a loop stable at every checked gain scale in ``[0.5, 2]``
    and with the extra delay, each decaying at ``DECAY_RATE_MIN`` 1/s or faster, within the
    voltage limit; ``-inf`` otherwise."""
    mg = m.get("margins")
    if not (mg and mg["stable_all"] and (mg.get("decay_rate_min") or 0.0) >= DECAY_RATE_MIN
            and m.get("voltage_3sigma_v", np.inf) <= v_limit):
        return -np.inf
    return min(m["base_force_attenuation_db"] - TARGET_BASE_DB, m["rwa_attenuation_db"] - TARGET_RWA_DB)


def _judge(fs, comp, op, delay, v_lim):
    m = assess(fs, delay_compensator(comp, delay), op, v_lim)
    mg = margins(fs, comp, delay, scales=MARGIN_SCALES)  # every scale: the table reports them all
    m["margins"] = mg
    m["gain_margin"] = gain_margin_of(mg["scales"], mg["spectral_radius"])
    m["meets_synthesis_target"] = bool(np.isfinite(synthesis_score(m, v_lim)) and synthesis_score(m, v_lim) >= 0)
    return m


def synthesis_rows(fs_e, op_e, ev_eval, W, f_band, N: int, delay: int, v_lim: float, reduced_order: int,
                   log=None) -> dict:
    """Design and judge the synthesis rows on the evaluation plant (concrete).

    Args:
        fs_e: the evaluation plant sampled (:func:`jaxplat.control.loop.sample_fast`); op_e its
            open loop (:func:`~jaxplat.control.loop.loop_response` of a zero compensator);
            ev_eval: the :class:`~jaxplat.plant.evalplant.EvalPlant` (LQR bound); W, f_band: the
            disturbance; N: fast steps per period; delay: computation delay (fast steps);
            v_lim: voltage limit, V; reduced_order: order of the exported reduced row.

    Returns:
        dict ``rows`` (name -> evaluation-plant assessment incl. margins), ``compensators``
        (name -> undelayed compensator), ``robust_candidates``, ``reduction`` (per order),
        ``lqr_bound`` (at ``v_lim`` and at the robust design's voltage), ``timing_s``.
    """
    t0 = time.perf_counter()
    z_open, y_open = np.asarray(op_e.z_rms), np.asarray(op_e.y_rms)
    rows, comps, timing = {}, {}, {}

    c_lqg = lqg_compensator(fs_e, H2Weights(**TEXTBOOK_LQG), z_open, y_open, N=N, delay=delay)
    rows["LQG"], comps["LQG"] = _judge(fs_e, c_lqg, op_e, delay, v_lim), c_lqg
    timing["lqg"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    tuned = tune_robust(fs_e, z_open, y_open, N, delay, v_lim, evaluate=lambda c: _quick(fs_e, c, op_e, delay),
                        log=log)
    timing["robust_tuning"] = time.perf_counter() - t1
    cands = tuned["candidates"]
    ranked = tuned["ranked"]
    # no robust candidate: report the one with the largest gain margin (its row says so)
    b = ranked[0] if ranked else int(np.argmax([c["gain_margin"] for c in cands]))
    c_rob = tuned["compensators"][b]
    rows["robust H2"] = _judge(fs_e, c_rob, op_e, delay, v_lim)
    rows["robust H2"]["weights"] = cands[b]["weights"]
    comps["robust H2"] = c_rob

    # the reduced compensator a flight computer runs: the best robust candidate whose
    # reduction to reduced_order is still robust (a reduction can cost the 2x margin)
    t2 = time.perf_counter()
    k_red = int(reduced_order)
    tried = []
    for i in (ranked or [b])[:3]:
        try:
            red, _ = balanced_truncation(tuned["compensators"][i], k_red)
        except ValueError as exc:
            tried.append(dict(candidate=i, error=str(exc)))
            continue
        m = _judge(fs_e, red, op_e, delay, v_lim)
        ok = bool(np.isfinite(synthesis_score(m, np.inf)))
        tried.append(dict(candidate=i, robust=ok, gain_margin=m["gain_margin"],
                          decay_rate_min=m["margins"]["decay_rate_min"]))
        name = f"robust H2 ({k_red} states)"
        if name not in rows or ok:
            rows[name], comps[name] = m, red
            rows[name]["weights"] = cands[i]["weights"]
        if ok:
            break
    # attenuation per order of the full-order robust design
    reduction = []
    for k in REDUCED_ORDERS:
        try:
            red, hsv = balanced_truncation(c_rob, k)
        except ValueError as exc:
            reduction.append(dict(order=k, error=str(exc)))
            continue
        m = _judge(fs_e, red, op_e, delay, v_lim)
        reduction.append(dict(order=k, **{key: m[key] for key in m if key != "sensor_attenuation_db"}))
    timing["reduction"] = time.perf_counter() - t2

    t3 = time.perf_counter()
    bound = {"at_voltage_limit": lqr_bound(ev_eval, W, f_band, v_lim)}
    v_rob = rows["robust H2"].get("voltage_3sigma_v")
    if v_rob is not None and np.isfinite(v_rob) and v_rob < v_lim:
        bound["at_robust_h2_voltage"] = lqr_bound(ev_eval, W, f_band, v_rob)
    if 15.0 < v_lim:
        bound["at_15_v"] = lqr_bound(ev_eval, W, f_band, 15.0)
    timing["lqr_bound"] = time.perf_counter() - t3
    timing["total"] = time.perf_counter() - t0
    return dict(rows=rows, compensators=comps, robust_candidates=cands, robust_best=tuned["best"],
                reduction=reduction, reduced_tried=tried, lqr_bound=bound, timing_s=timing)


def _quick(fs, comp, op, delay) -> dict:
    """Attenuation (worst axes) and 3-sigma voltage of the delayed ``comp`` at 1x only (one covariance)."""
    r = loop_response(fs, delay_compensator(comp, delay))
    if not bool(r.stable):
        return dict(stable=False)
    att = 20 * np.log10(np.asarray(op.z_rms) / np.asarray(r.z_rms))
    p = fs.C.shape[0]
    return dict(stable=True, sensor_attenuation_db_min=float(att[:p].min()), rwa_attenuation_db=float(att[p:p + 3].min()),
                base_force_attenuation_db=float(att[p + 3:p + 6].min()), voltage_3sigma_v=float(np.max(r.u_peak)))


def unstable_poles(comp, delta: float) -> list:
    """The compensator's poles outside the unit circle (time-invariant ``comp``): list of dicts
    ``modulus`` and ``f_hz`` (``arg(z) / (2 pi Delta)``, one per conjugate pair)."""
    lam = np.linalg.eigvals(np.asarray(comp.Ac[0]))
    out = [dict(modulus=float(abs(z)), f_hz=float(abs(np.angle(z)) / (2 * np.pi * delta)))
           for z in lam if abs(z) > 1.0 and z.imag >= 0]
    return sorted(out, key=lambda d: -d["modulus"])


def structured_row(fs_e, op_e, ev_eval, W, f_band, N: int, delay: int, v_lim: float, start, settings, *,
                   n_modes: int, platforms=(), log=None) -> dict:
    """The structured multi-model synthesis row (:mod:`jaxplat.control.structured`; concrete).

    Args:
        fs_e, op_e, ev_eval, W, f_band, N, delay, v_lim: as :func:`synthesis_rows`.
        start: the undelayed time-invariant start (the robust H2, reduced); settings:
            :class:`~jaxplat.control.structured.StructuredSettings`; n_modes: modes of the
            design model (:func:`~jaxplat.control.design_loops.truncate_loop`);
            platforms: extra ``(FastSystem, open-loop LoopResult)`` of scattered platforms.

    Returns:
        dict ``row`` (evaluation-plant assessment with margins, every mode), ``compensator``
        (undelayed, as the other rows: ``delay_compensator(compensator, delay)`` runs exactly
        what ``running`` runs), ``running`` (the compensator as it runs, minimal), ``report`` (synthesis record for ``summary.json``:
        settings, iterations, timing, design-model size, start and result, unstable poles,
        the disk margin at the plant input of the result and of the start
        (:func:`~jaxplat.control.synthesis.disk_margin`), the LQR bound at the row's voltage).
    """
    import dataclasses

    from ...control import design_loops as dl_mod
    from ...control import structured as st_mod

    t0 = time.perf_counter()
    n_all = int(ev_eval.n_modes)

    def design(fs, op):
        lp, kept = dl_mod.truncate_loop(dl_mod.design_loop(fs, op.z_rms), n_all, n_modes)
        return lp, kept

    nominal, kept = design(fs_e, op_e)
    loops = dl_mod.stack_loops([nominal] + [design(f, o)[0] for f, o in platforms])
    settings = dataclasses.replace(settings, delay=int(delay))
    p0 = st_mod.params_from_compensator(start, settings.form)
    res = st_mod.synthesize(p0, loops, settings, log=log)
    comp = st_mod.to_compensator(res["params"], N, start.tau, settings.form)
    running = st_mod.running_compensator(res["params"], N, start.tau, delay, settings.form)
    t1 = time.perf_counter()
    m = _judge(fs_e, comp, op_e, delay, v_lim)
    rep = dict(settings=dataclasses.asdict(settings), iterations=res["iterations"], rejected=res["rejected"],
               checked_iteration=res["checked_iteration"], check_decay_min=res["check_decay_min"],
               design_model_modes=int(len(kept)), evaluation_plant_modes=n_all, platforms=1 + len(platforms),
               start=res["start"], result=res["result"], phase1=res["phase1"],
               history={k: res["history"][k][-1:] for k in res["history"]},
               unstable_poles=unstable_poles(comp, float(fs_e.delta)),
               unstable_poles_start=unstable_poles(start, float(fs_e.delta)))
    rep["disk_margin_input"] = disk_margin(fs_e, comp, delay)
    rep["disk_margin_input_start"] = disk_margin(fs_e, start, delay)
    v = m.get("voltage_3sigma_v")
    if v is not None and np.isfinite(v):
        rep["lqr_bound_at_voltage"] = lqr_bound(ev_eval, W, f_band, v)
    rep["timing_s"] = dict(synthesis=res["wall_time_s"], judge=time.perf_counter() - t1, total=time.perf_counter() - t0)
    return dict(row=m, compensator=comp, running=running, report=rep)
