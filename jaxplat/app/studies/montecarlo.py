"""``jaxplat run montecarlo``: robustness of the paper's POF design to manufacturing scatter.

Thin driver: the scatter model is :mod:`jaxplat.plant.scatter`, the per-sample evaluation
and statistics :mod:`jaxplat.montecarlo` (on the realistic evaluation plant,
``montecarlo.plant = "evaluation"``, the default, or on the 6-mode design model,
``"design"``), the batching :func:`jaxplat.runtime.batching.run_batched`.
Writes ``summary.json``, ``samples.npz`` and histogram PNGs (docs/montecarlo.md).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from ... import io, plot
from ...montecarlo import (
    PLANTS,
    MonteCarloStudy,
    evaluate_realistic,
    run_study,
    time_simulation_check,
)
from ...paper import evaluate_controller
from ...plant.evalplant import realistic_design
from ...plant.scatter import Scatter
from ...realistic import realistic_loop
from ...runtime.batching import fallback_record
from ...runtime.distributed import same_on_every_process
from ...runtime.process import Watchdog, blas_threads
from ...runtime.xla import runtime_record
from .. import config as cfgmod
from .common import (
    check_simulation_length,
    load_run_controller,
    log,
    paper_controller,
    problem_from_config,
    write_json,
)
from .fields import MONTECARLO as FIELDS  # the study's own section (with its defaults)
from .verdict import with_verdict

__all__ = ["FIELDS", "run", "settings_from_config", "scatter_from_config"]




def settings_from_config(cfg: dict) -> dict:
    """Every ``[montecarlo]`` setting with defaults filled in (flat dotted keys)."""
    return {k: cfgmod.get(cfg, k) for k in FIELDS}


def scatter_from_config(cfg: dict) -> Scatter:
    """The :class:`~jaxplat.plant.scatter.Scatter` of a configuration, scaled by ``montecarlo.scale``."""
    sc = Scatter(**{f.name: float(cfgmod.get(cfg, f"montecarlo.scatter.{f.name}")) for f in dataclasses.fields(Scatter)})
    return sc.scaled(float(cfgmod.get(cfg, "montecarlo.scale")))


def run(cfg: dict, out_dir, quiet: bool = False) -> dict:
    """``jaxplat run montecarlo`` (``--samples N`` = ``--set montecarlo.samples=N``).

    Designs the nominal POF controller exactly as ``jaxplat run paper`` does
    (:func:`jaxplat.paper.paper_problem` + :func:`jaxplat.paper.paper_pof_design`), then evaluates
    ``montecarlo.samples`` random designs with that controller (or re-designs it per
    sample).  Writes ``summary.json``, ``samples.npz`` and histogram PNGs.
    """
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    s = settings_from_config(cfg)
    with blas_threads(int(s["montecarlo.blas_threads"])), \
            Watchdog(float(s["montecarlo.watchdog_s"]) or None, float(s["montecarlo.timeout_s"]) or None,
                     "montecarlo") as wd:
        return _run(cfg, out, quiet, s, wd, t_start)


def _run(cfg, out, quiet, s, wd, t_start):
    get = lambda k: cfgmod.get(cfg, k)  # noqa: E731
    if s["montecarlo.from_run"]:
        return _run_from(cfg, out, quiet, s, wd, t_start)
    if s["montecarlo.plant"] == "evaluation" and s["montecarlo.controller"] != "fixed":
        raise cfgmod.ConfigError("montecarlo.plant = 'evaluation' needs montecarlo.controller = 'fixed' "
                                 "(set montecarlo.plant=design for a per-sample re-design)")
    design, prob = problem_from_config(cfg)
    simulates = s["montecarlo.controller"] == "fixed" and s["montecarlo.plant"] == "design"  # the design model
    if simulates and int(s["montecarlo.sim_samples"]) > 0:
        check_simulation_length(s["montecarlo.sim_seconds"], prob.tau, "montecarlo.sim_seconds")  # before the work
    res = paper_controller(cfg, prob)
    if not bool(res.stable):
        log.warning("montecarlo: the nominal POF design is not stabilising; every sample will be judged "
                    "with it anyway")
    ev = evaluate_controller(prob, res.K)
    t_design = time.perf_counter() - t_start
    log.info("nominal design: attenuation %s dB (%.1f s)", np.round(ev["attenuation_db"], 2), t_design)
    K, tau = same_on_every_process((np.asarray(res.K), np.float64(prob.tau)))  # process 0's (jax.distributed)
    plant = s["montecarlo.plant"]
    loop, nominal, nominal_eval = None, design, None
    if plant == "evaluation":
        nominal = realistic_design(design, float(s["montecarlo.modal_zeta"]))
        loop = realistic_loop(nominal, tau=float(tau), N=int(K.shape[0]), W=prob.W, f_max_hz=float(s["montecarlo.eval_f_max_hz"]),
                              aa_order=int(s["montecarlo.aa_order"]), aa_cut_hz=float(s["montecarlo.aa_cut_hz"]),
                              delay_steps=int(s["montecarlo.delay_steps"]), f_band=float(prob.f_max))
        # an unstable loop has no attenuation or voltage (JSON has no inf): None
        nom = {k: np.asarray(v) for k, v in evaluate_realistic(nominal, K, loop).items()
               if k not in ("z_rms_open", "z_rms_closed")}
        nominal_eval = {k: v.tolist() if v.dtype == bool or np.all(np.isfinite(v)) else None for k, v in nom.items()}
        log.info("montecarlo: evaluation plant, %d of %d modes exact, %d squarings; nominal spectral radius %.6g",
                 loop.n_modes, loop.n_all, loop.squarings, nominal_eval["spectral_radius"])
    study = MonteCarloStudy(
        nominal=nominal, K=K, tau=float(tau), W=prob.W, filt=prob.filt, scatter=scatter_from_config(cfg),
        seed=int(get("experiment.seed")), n_modes=int(prob.reduced.n_modes),
        eigensolver=s["montecarlo.eigensolver"], controller=s["montecarlo.controller"],
        Q=prob.Q, R=prob.R, redesign_steps=int(s["montecarlo.redesign_steps"]),
        redesign_lbfgs_steps=int(s["montecarlo.redesign_lbfgs_steps"]), plant=plant, loop=loop)
    n = int(s["montecarlo.samples"])
    samples, stats, timing = run_study(
        study, n, chunk=int(s["montecarlo.chunk"]), strategy=s["montecarlo.strategy"],
        batch_size=int(s["montecarlo.batch_size"]), progress=bool(s["montecarlo.progress"]) and not quiet,
        watchdog=wd)
    log.info("montecarlo: %d samples on %d device(s), %.1f samples/s; stable %.3f; min attenuation "
             "p5/p50/p95 %s dB", n, stats["devices"], stats["throughput_samples_per_s"] or 0.0,
             stats["stable_fraction"], stats["attenuation_db_quantiles"])
    sim = None
    ns = min(int(s["montecarlo.sim_samples"]), n)
    if ns > 0 and simulates:
        sim = time_simulation_check(study, range(ns), float(s["montecarlo.sim_seconds"]),
                                    int(get("disturbance.seed")))
    summary = dict(
        samples=n,
        devices=stats["devices"],
        runtime=runtime_record(),  # devices, cores, XLA pool and OpenBLAS threads of this run
        attenuation_db_quantiles=stats["attenuation_db_quantiles"],
        stable_fraction=stats["stable_fraction"],
        counts=dict(stable=stats["samples"] - stats["n_unstable"] - stats["n_invalid"],
                    unstable=stats["n_unstable"], invalid=stats["n_invalid"]),
        batching=dict(strategy=timing["strategy"], batch_size=timing["batch_size"], chunk=timing["chunk"],
                      devices=timing["devices"], **fallback_record(timing)),
        throughput_samples_per_s=stats["throughput_samples_per_s"],
        statistics=stats,
        nominal=dict(attenuation_db=ev["attenuation_db"], min_attenuation_db=float(min(ev["attenuation_db"])),
                     spectral_radius=ev["spectral_radius"], tau=prob.tau, N=prob.N,
                     design_time_s=t_design),
        settings={k: (v if not isinstance(v, float) else float(v)) for k, v in s.items()},
        scatter=dataclasses.asdict(study.scatter),
        seed=int(get("experiment.seed")),
        timing=dict(compile_s=timing["compile_s"], run_s=timing["run_s"], chunk=timing["chunk"],
                    chunks=len(timing["chunk_s"]), strategy=timing["strategy"],
                    batch_size=timing["batch_size"], per_sample_s=timing["run_s"] / n),
        time_simulation_check=sim,
        plant=PLANTS[plant][0],
        plant_description=PLANTS[plant][1],
        notes=("Attenuation = 20 log10(open/closed sensor RMS), exact stationary covariance of the "
               "sampled-data POF loop; quantiles over stable samples. Covariance statistics do not "
               "depend on the disturbance seed; time_simulation_check re-simulates the first samples."),
    )
    if plant == "evaluation":
        summary["realistic"] = stats["realistic"]
        summary["nominal"]["evaluation_plant"] = nominal_eval
        summary["evaluation_plant"] = dict(n_modes_exact=loop.n_modes, n_modes=loop.n_all, squarings=loop.squarings,
                                           modal_zeta=float(s["montecarlo.modal_zeta"]), aa_order=loop.aa_order,
                                           aa_cut_hz=loop.aa_cut_hz, delay_steps=loop.delay_steps,
                                           f_max_hz=float(s["montecarlo.eval_f_max_hz"]))
        summary["notes"] = ("Plant: evaluation_plant. Attenuation = 20 log10(open/closed) RMS of the sample's own "
                            "open loop on the same evaluation plant (sensors: worst sensor; RWA translation and base "
                            "force: worst axis), exact stationary covariance of the periodic loop over the fast "
                            "instants; quantiles over stable samples. The top-level attenuation_db_quantiles and "
                            "stable_fraction are those of the evaluation plant; nominal.attenuation_db is the "
                            "controller's design-model value. No time-simulation check (it simulates the design "
                            "model).")
    summary["wall_time_s"] = time.perf_counter() - t_start
    io.save_npz(out / "samples.npz", **{k: np.asarray(v) for k, v in samples.items()})
    if get("output.plots"):
        figs = plot.plot_montecarlo_histograms(samples, stats, float(min(ev["attenuation_db"])))
        for stem, fig in figs.items():
            plot.save(fig, out / f"{stem}.png", int(get("output.dpi")))
    summary = with_verdict("montecarlo", summary)
    write_json(out / "summary.json", summary, indent=1)
    return summary


def _run_from(cfg, out, quiet, s, wd, t_start):
    """``--from RUN``: the run's design and controller over scatter, on its evaluation plant with every mode."""
    get = lambda k: cfgmod.get(cfg, k)  # noqa: E731
    src = load_run_controller(s["montecarlo.from_run"])
    st = src["settings"]
    _, prob = problem_from_config(src["cfg"], src["design"])  # the run's sampling and disturbance
    comp = src["comp"]
    N = int(comp.Ac.shape[0])
    loop = realistic_loop(src["design"], tau=float(comp.tau), N=N, W=prob.W, f_max_hz=np.inf,
                          aa_order=st["aa_order"], aa_cut_hz=st["aa_cut_hz"],
                          delay_steps=max(st["delay_steps"] - src["delay_inside"], 0), f_band=float(prob.f_max),
                          sensor=st["sensor"], charge_gain=st["charge_gain"])
    nom = {k: np.asarray(v) for k, v in evaluate_realistic(src["design"], comp, loop).items()
           if k not in ("z_rms_open", "z_rms_closed")}
    nominal_eval = {k: v.tolist() if v.dtype == bool or np.all(np.isfinite(v)) else None for k, v in nom.items()}
    log.info("montecarlo --from %s: %d-state controller, %d modes, nominal spectral radius %.6g",
             s["montecarlo.from_run"], int(comp.Ac.shape[1]), loop.n_all, nominal_eval["spectral_radius"])
    study = MonteCarloStudy(nominal=src["design"], K=comp, tau=float(comp.tau), W=prob.W, filt=prob.filt,
                            scatter=scatter_from_config(cfg), seed=int(get("experiment.seed")), plant="evaluation",
                            loop=loop)
    n = int(s["montecarlo.samples"])
    samples, stats, timing = run_study(
        study, n, chunk=int(s["montecarlo.chunk"]), strategy=s["montecarlo.strategy"],
        batch_size=int(s["montecarlo.batch_size"]), progress=bool(s["montecarlo.progress"]) and not quiet,
        watchdog=wd)
    rs = stats["realistic"]
    log.info("montecarlo --from: %d samples, stable %.4f at 1x, %.4f at 2x; base force p5/p50/p95 %s dB",
             n, rs["stable_fraction"], rs["stable_2x_fraction"], rs["base_attenuation_db_quantiles"])
    summary = dict(
        samples=n, devices=stats["devices"], runtime=runtime_record(), from_run=str(s["montecarlo.from_run"]),
        controller=dict(n_states=int(comp.Ac.shape[1]), delay_steps_inside=src["delay_inside"], N=N,
                        tau=float(comp.tau)),
        attenuation_db_quantiles=stats["attenuation_db_quantiles"], stable_fraction=stats["stable_fraction"],
        counts=dict(stable=stats["samples"] - stats["n_unstable"] - stats["n_invalid"],
                    unstable=stats["n_unstable"], invalid=stats["n_invalid"]),
        batching=dict(strategy=timing["strategy"], batch_size=timing["batch_size"], chunk=timing["chunk"],
                      devices=timing["devices"], **fallback_record(timing)),
        throughput_samples_per_s=stats["throughput_samples_per_s"], statistics=stats, realistic=rs,
        nominal=dict(evaluation_plant=nominal_eval, tau=float(comp.tau), N=N),
        settings={k: (v if not isinstance(v, float) else float(v)) for k, v in s.items()},
        scatter=dataclasses.asdict(study.scatter), seed=int(get("experiment.seed")),
        timing=dict(compile_s=timing["compile_s"], run_s=timing["run_s"], per_sample_s=timing["run_s"] / n),
        plant=PLANTS["evaluation"][0],
        evaluation_plant=dict(n_modes_exact=loop.n_modes, n_modes=loop.n_all, squarings=loop.squarings,
                              modal_zeta=st["modal_zeta"], aa_order=loop.aa_order, aa_cut_hz=loop.aa_cut_hz,
                              delay_steps=st["delay_steps"], sensor=st["sensor"]),
        notes=("Plant: evaluation_plant with every mode of each sample (the run's modal damping, AA filter, sensor and "
               "delay). Attenuation = 20 log10(open/closed) RMS of the sample's own open loop (sensors: worst sensor; "
               "RWA translation and base force: worst axis); stable_2x: the controller's output doubled; quantiles "
               "over stable samples."),
    )
    summary["wall_time_s"] = time.perf_counter() - t_start
    io.save_npz(out / "samples.npz", **{k: np.asarray(v) for k, v in samples.items()})
    if get("output.plots"):
        figs = plot.plot_montecarlo_histograms(samples, stats, float(np.nan_to_num(nominal_eval["min_attenuation_db"]
                                                                                    or 0.0)))
        for stem, fig in figs.items():
            plot.save(fig, out / f"{stem}.png", int(get("output.dpi")))
    summary = with_verdict("montecarlo", summary)
    write_json(out / "summary.json", summary, indent=1)
    return summary
