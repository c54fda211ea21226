"""One verdict per run: the first key of every ``summary.json`` and the CLI's last line.

:func:`verdict` reads a study's finished summary (nothing is recomputed) and states, in
the order a user asks: the headline attenuation with its metric, reference and plant; the
voltage against the limit; whether the loop is stable on the **every-mode evaluation
plant** (``stable_evaluation_plant``; ``None`` where the study does not build that plant,
with the truncated check it did make named by its mode count); whether every constraint is
met; and ``ok``, all of them.  ``line`` is the same in one sentence.
"""

from __future__ import annotations

import math

__all__ = ["verdict", "with_verdict"]


def _num(x):
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _fmt(x, unit="", digits=3):
    return "n/a" if x is None else f"{x:.{digits}g}{unit}"


def _paper(s):
    rl = (s.get("realistic") or {}).get("paper_weights", {}).get("evaluation_plant", {})
    lim = _num((s.get("voltage_limited") or {}).get("voltage_limit_v"))
    v = _num(s.get("max_voltage_v"))
    return dict(metric="sensors, worst of 8", attenuation_db=_num(min(s.get("attenuation_db") or [math.nan])),
                reference="own open loop", plant="6-mode design model (the paper's)",
                voltage_v=v, voltage_kind="peak of the time simulation", voltage_limit_v=lim,
                stable_design_model=bool(s.get("closed_loop_stable")), stable_evaluation_plant=bool(rl.get("stable")),
                spectral_radius_evaluation_plant=_num(rl.get("spectral_radius")),
                base_force_attenuation_db_evaluation_plant=_num(rl.get("base_force_attenuation_db")),
                constraints_met=None)


def _optimize(s):
    obj = s.get("objective_name", "base")
    red = (s.get("final") or {}).get("reduced") or {}
    key = {"base": "base_force_attenuation_db_own", "rwa": "rwa_attenuation_db_own"}.get(obj, "attenuation_db_own")
    att = red.get(key) or [math.nan]
    c = s.get("constraints") or {}
    va = c.get("actuator_voltage_3sigma") or {}
    n = s.get("n_modes_design_model")
    trunc = ((s.get("stability_by_truncation") or {}).get("final") or {}).get("spectral_radius_by_truncation") or {}
    worst_n = max((int(k) for k in trunc), default=None)
    out = dict(metric={"base": "base force, worst axis", "rwa": "RWA translation, worst axis"}.get(obj, "sensors, worst"),
               attenuation_db=_num(min(att)), reference="own open loop", plant=f"{n}-mode design model",
               voltage_v=_num(va.get("value")), voltage_kind="3 sigma", voltage_limit_v=_num(va.get("limit")),
               stable_evaluation_plant=None,
               constraints_met=bool((s.get("targets") or {}).get("constraints_satisfied")))
    out[f"stable_design_model_{n}_modes"] = bool((c.get("closed_loop_stable") or {}).get("satisfied"))
    if worst_n is not None:
        out[f"stable_{worst_n}_modes"] = bool(_num(trunc[str(worst_n)]) is not None and float(trunc[str(worst_n)]) < 1.0)
    return out


def _robust(s):
    fin = s.get("final") or {}
    full, objp = fin.get("full_plant") or {}, fin.get("objective_plant") or {}
    cons = s.get("constraints") or {}
    va = cons.get("actuator_voltage_3sigma") or {}
    mc = s.get("montecarlo") or {}
    return dict(metric="base force, worst axis", attenuation_db=_num(full.get("base_force_attenuation_db")),
                reference="own open loop", plant="every-mode evaluation plant, nominal platform",
                voltage_v=_num(full.get("voltage_3sigma_v")), voltage_kind="3 sigma",
                voltage_limit_v=_num(va.get("limit")), stable_evaluation_plant=bool(full.get("stable")),
                constraints_met=bool(all(bool(c.get("satisfied")) for c in cons.values() if isinstance(c, dict))),
                objective_plant_attenuation_db=_num(objp.get("base_force_attenuation_db")),
                feasible_fraction_scatter=_num(mc.get("all_constraints_fraction")))


def _controllers(s):
    top = s.get("best_structure")
    row = next((r for r in s.get("rows") or [] if r.get("structure") == top), {})
    m = row.get("evaluation_plant") or {}
    mg = m.get("margins") or {}
    return dict(metric="base force, worst axis", attenuation_db=_num(m.get("base_force_attenuation_db")),
                reference="own open loop", plant="every-mode evaluation plant", controller=top,
                voltage_v=_num(m.get("voltage_3sigma_v")), voltage_kind="3 sigma",
                voltage_limit_v=_num(s.get("voltage_limit_v")), stable_evaluation_plant=bool(m.get("stable")),
                stable_gain_scales_0p5_to_2_and_extra_delay=bool(mg.get("stable_all")),
                rwa_attenuation_db=_num(m.get("rwa_attenuation_db")),
                meets_synthesis_target=bool(m.get("meets_synthesis_target")), constraints_met=None)


def _montecarlo(s):
    r = s.get("realistic") or {}
    if isinstance(r.get("base_attenuation_db_quantiles"), dict):  # --from: the run's controller, every mode
        q, frac = r["base_attenuation_db_quantiles"], _num(r.get("stable_fraction"))
        metric, plant = "base force, worst axis, median over the platforms", "every-mode evaluation plant, scattered"
    else:
        q, frac = s.get("attenuation_db_quantiles") or {}, _num(s.get("stable_fraction"))
        metric, plant = "sensors, worst, median over the platforms", f"{s.get('plant')}, scattered"
    out = dict(metric=metric, attenuation_db=_num(q.get("p50")), reference="own open loop", plant=plant,
               voltage_v=None, voltage_kind=None, voltage_limit_v=None, stable_fraction=frac,
               stable_evaluation_plant=None, constraints_met=None,
               stable_on_at_least_99pct=bool(frac is not None and frac >= 0.99))
    if r.get("stable_2x_fraction") is not None:
        out["stable_2x_fraction"] = _num(r.get("stable_2x_fraction"))
    return out


def _rwa(s):
    ws = s.get("worst_case_speed") or {}
    w, sw = ws.get("base_force_rss_n") or {}, ws.get("sensor_rss_v") or {}
    vw = (s.get("closed_actuator_worst") or {}).get("peak_bound") or {}
    o, c = _num((w.get("open") or {}).get("value")), _num((w.get("closed") or {}).get("value"))
    red = 20 * math.log10(o / c) if o and c else None
    so, sc = _num((sw.get("open") or {}).get("value")), _num((sw.get("closed") or {}).get("value"))
    rho = _num(s.get("closed_loop_spectral_radius"))
    stable = bool(rho is not None and rho < 1.0)
    every_mode = s.get("plant") == "evaluation"  # --from RUN: the run's loop on the every-mode evaluation plant
    out = dict(metric="base force RSS at the worst speed, open against closed", attenuation_db=red,
               reference="own open loop", plant=("every-mode evaluation plant (the run's loop)" if every_mode
                                                 else str(s.get("plant"))), voltage_v=_num(vw.get("value")),
               voltage_kind=f"peak bound at the worst speed ({_fmt(_num(vw.get('rpm')), ' rpm', 5)})",
               voltage_limit_v=None, stable_evaluation_plant=stable if every_mode else None, constraints_met=None,
               sensor_rss_attenuation_db_worst_speed=20 * math.log10(so / sc) if so and sc else None)
    if not every_mode:
        out[f"stable_{s.get('plant')}_plant"] = stable
    return out


_KINDS = {"paper": _paper, "optimize": _optimize, "robust": _robust, "controllers": _controllers,
          "montecarlo": _montecarlo, "rwa": _rwa}


def verdict(kind: str, summary: dict, voltage_limit_v: float | None = None) -> dict:
    """The verdict of a finished ``kind`` run from its ``summary`` (module docstring).

    ``voltage_limit_v`` fills the limit where the summary does not hold one.  Returns a dict:
    ``metric``, ``attenuation_db``, ``reference``, ``plant``, ``voltage_v`` and
    ``voltage_kind``, ``voltage_limit_v``, ``within_voltage_limit`` (None when either is
    missing), ``stable_evaluation_plant``, ``constraints_met``, ``ok`` and ``line``, plus the
    study's own details.
    """
    v = _KINDS[kind](summary)
    if v.get("voltage_limit_v") is None and voltage_limit_v is not None and v.get("voltage_v") is not None:
        v["voltage_limit_v"] = float(voltage_limit_v)
    volt, lim = v.get("voltage_v"), v.get("voltage_limit_v")
    v["within_voltage_limit"] = None if volt is None or lim is None else bool(volt <= lim)
    checks = [v.get(k) for k in ("within_voltage_limit", "stable_evaluation_plant", "constraints_met")]
    checks += [val for k, val in v.items() if k.startswith("stable") and isinstance(val, bool)]
    v["ok"] = bool(v.get("attenuation_db") is not None and all(c is not False for c in checks))
    parts = [f"{kind}: {v['metric']} {_fmt(v.get('attenuation_db'), ' dB')} re {v['reference']} ({v['plant']})"]
    if volt is not None:
        rel = "" if lim is None else (f" <= {lim:g} V limit" if volt <= lim else f" > {lim:g} V LIMIT")
        parts.append(f"{_fmt(volt, ' V')} {v['voltage_kind']}{rel}")
    se = v.get("stable_evaluation_plant")
    if se is not None:
        parts.append("stable on the every-mode evaluation plant" if se else
                     "UNSTABLE on the every-mode evaluation plant")
    if v.get("stable_fraction") is not None:
        parts.append(f"stable on {100 * v['stable_fraction']:.1f} % of the platforms"
                     + (f" ({100 * v['stable_2x_fraction']:.1f} % at 2x)" if v.get("stable_2x_fraction") is not None
                        else ""))
    for k, val in v.items():
        if k.startswith("stable_") and (k.endswith("_modes") or k.endswith("_plant")) and isinstance(val, bool) \
                and k != "stable_evaluation_plant":
            parts.append(f"{'stable' if val else 'UNSTABLE'} on the {k.removeprefix('stable_').replace('_', ' ')}")
    if v.get("stable_gain_scales_0p5_to_2_and_extra_delay") is not None:
        parts.append("stable at 0.5x-2x and +1 delay" if v["stable_gain_scales_0p5_to_2_and_extra_delay"] else
                     "NOT stable at every gain scale 0.5x-2x and +1 delay")
    if v.get("constraints_met") is not None:
        parts.append("constraints met" if v["constraints_met"] else "constraints NOT met")
    v["line"] = "; ".join(parts)
    return v


def with_verdict(kind: str, summary: dict, voltage_limit_v: float | None = None) -> dict:
    """``summary`` with :func:`verdict` as its first key."""
    rest = {k: val for k, val in summary.items() if k != "verdict"}
    return {"verdict": verdict(kind, rest, voltage_limit_v), **rest}
