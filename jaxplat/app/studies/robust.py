"""``jaxplat run robust``: robust joint optimisation of shape, layout and PPF controller.

Thin driver over :mod:`jaxplat.optim.robust` (the problem), :func:`jaxplat.optim.optimize`
(the package's one augmented-Lagrangian loop, with its stopping rule) and
:mod:`jaxplat.optim.robust_check` (fresh Monte Carlo, exact constraints, gradient
check); docs/robust.md describes the problem, every output and the measured result.

Writes ``summary.json``, ``history.json``, ``design.json``, ``model.json``,
``plant_eval.npz`` (the final design's evaluation plant, every mode), ``controller.npz``
(the PPF bank or the H2 compensator as it runs: the delay inside, ``Dc = 0``), ``samples.npz`` (the validation
samples), ``history.png``, ``frf.png``, ``geometry_before_after.png`` and, with
``robust.pareto``, ``pareto.json`` and ``pareto.png``.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ... import io, plot
from ...control.compensator import delay_compensator, scale_compensator
from ...control.controllers import controller_arrays
from ...control.loop import loop_frf, sample_fast
from ...control.synthesis import MARGIN_SCALES, gain_margin_of, lqr_bound, margins
from ...design import PIEZO_BEAMS, paper_design
from ...optim import init_params, optimize, pareto, stack_limits
from ...optim.params import design_of
from ...optim.problem import paper_sampling
from ...optim.robust import (
    ROBUST_CONSTRAINTS,
    compensator_of,
    cvar,
    h2_theta,
    h2_values,
    make_robust_problem,
    ppf_theta,
    ppf_values,
)
from ...optim.robust_check import constraint_table, gradient_check, statistics, validate
from ...plant.disturbance import band_limit_filter
from ...plant.evalplant import evaluation_plant, plant_eval_arrays, realistic_design, z_slices
from ...plant.scatter import Scatter
from ...plant.statespace import reduced_plant
from ...realistic import realistic_response
from ...runtime.batching import fallback_record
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
from .fields import ROBUST as FIELDS  # the study's own section (with its defaults)
from .montecarlo import scatter_from_config
from .verdict import with_verdict

__all__ = ["FIELDS", "run", "robust_problem_from_config", "load_run"]




#: The one mapping from a configuration to :func:`jaxplat.optim.robust.make_robust_problem`:
#: its keyword argument -> the configuration key it is read from (the defaults are the
#: schema's, :data:`jaxplat.app.studies.fields.ROBUST`).  The sampling (``tau``, ``N``,
#: ``W``), the PPF ``groups`` and the ``scatter`` are derived from keys (below).
PROBLEM_KEYS = {
    "layout": "robust.layout", "modal_zeta": "robust.modal_zeta", "f_obj_hz": "robust.f_obj_hz",
    "aa_order": "robust.aa_order", "aa_cut_hz": "robust.aa_cut_hz", "delay_steps": "robust.delay_steps",
    "f_band": "disturbance.f_max", "sensor": "robust.sensor", "charge_gain": "robust.charge_gain",
    "samples": "robust.samples", "risk": "robust.risk", "alpha": "robust.alpha", "objective": "robust.objective",
    "seed": "experiment.seed", "full_plant_guard": "robust.full_plant_guard", "load_factor": "robust.load_factor",
    "voltage_limit": "controller.voltage_limit", "field_limit": "robust.field_limit",
    "deflection_limit": "robust.deflection_limit", "allowable_stress": "robust.allowable_stress",
    "pzt_stress_limit": "robust.pzt_stress_limit", "mass_ratio": "robust.mass_ratio", "f1_min": "robust.f1_min",
    "clearance_min": "robust.clearance_min", "decay_rate_min": "robust.decay_rate_min",
    "decay_rate_2x_min": "robust.decay_rate_2x_min", "controller": "robust.controller",
}


def robust_problem_from_config(cfg: dict, base=None, **overrides):
    """:func:`jaxplat.optim.robust.make_robust_problem` with every setting read from a configuration.

    The keys are :data:`PROBLEM_KEYS`; the sampling (tau, N) and the disturbance are the
    paper run's (``[controller]``, ``[disturbance]``); the scatter is
    ``[montecarlo.scatter]`` scaled by ``montecarlo.scale``.  ``overrides``: keyword
    arguments of ``make_robust_problem`` that replace what the configuration gives (e.g.
    ``samples=1`` in a test); ``cfg = {"experiment": {"kind": "robust"}}`` is every default.
    """
    get = lambda k: cfgmod.get(cfg, k)  # noqa: E731
    base = base if base is not None else cfgmod.design_from_config(cfg)
    paper = paper_design(base.n_sub, dtype=base.geometry.radius.dtype, beam_theory=base.beam_theory)
    tau, N, W = paper_sampling(paper, tau=get("controller.tau"), N=get("controller.N"),
                               n_modes=get("controller.n_modes"), samples_per_period=get("controller.samples_per_period"),
                               rms=get("disturbance.rms"), f_max=get("disturbance.f_max"))
    kw = {arg: get(key) for arg, key in PROBLEM_KEYS.items()}
    kw.update(tau=tau, N=N, W=W, scatter=scatter_from_config(cfg), launch_lock=launch_lock(cfg, auto=True),
              groups=(0, 0, 0, 0, 1, 1, 1, 1) if get("robust.groups") == "pairs" else tuple(range(8)))
    return make_robust_problem(base, **{**kw, **overrides})


def load_run(run_dir):
    """The problem, limits, final design and controller parameters of a finished ``jaxplat run robust --out RUN``.

    Reads ``config.json`` (the problem as the run built it), ``design.json`` (the final
    design, with the problem's modal damping) and ``summary.json``'s ``controller_final``
    (PPF: the gain, frequency and damping per channel, back to the parameters ``theta``
    (n_groups, 3) of :func:`jaxplat.optim.robust.ppf_theta`; H2: the synthesis weights,
    back to ``theta`` (4,) of :func:`jaxplat.optim.robust.h2_theta`).

    Returns:
        ``(prob, limits, design, theta)``.

    Raises:
        ConfigError: a file missing or not what the run writes (:mod:`jaxplat.io.runfiles`).
    """
    run = Path(run_dir)
    cfg = cfgmod.load_config(str(run / "config.json"))
    if cfgmod.get(cfg, "experiment.kind") != "robust":
        raise cfgmod.ConfigError(f"{run / 'config.json'}: a {cfgmod.get(cfg, 'experiment.kind')!r} run, not a "
                                 "'robust' one")
    if "launch" not in cfg:  # written before launch.lock existed: those runs' flexures carried the launch load
        cfg = {**cfg, "launch": {"lock": False}}
    design = realistic_design(io.load_design(run / "design.json"), float(cfgmod.get(cfg, "robust.modal_zeta")))
    summary = io.read_json(run / "summary.json")
    c = summary.get("controller_final") if isinstance(summary, dict) else None
    if not isinstance(c, dict):
        raise cfgmod.ConfigError(f"{run / 'summary.json'}: no controller_final object (not a finished robust run)")
    h2 = cfgmod.get(cfg, "robust.controller") == "h2"
    for k in ("r", "noise", "input_noise", "rolloff_hz") if h2 else ("gain", "f_hz", "zeta"):
        v = np.asarray(c.get(k), dtype=object)  # checked before the robust problem is built (the expensive part)
        size_ok = v.ndim == 0 if h2 else (v.ndim == 1 and v.size == len(PIEZO_BEAMS))
        if not size_ok or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x)
                                  for x in v.ravel()):
            raise cfgmod.ConfigError(f"{run / 'summary.json'}: controller_final.{k} = {c.get(k)!r} (expected "
                                     f"{'a finite number' if h2 else 'one finite number per channel'})")
    prob, limits = robust_problem_from_config(cfg)
    if prob.controller == "h2":
        theta = h2_theta(c["r"], c["noise"], c["input_noise"], c["rolloff_hz"], dtype=design.geometry.radius.dtype)
        return prob, limits, design, theta
    first = [prob.groups.index(k) for k in range(max(prob.groups) + 1)]  # one channel per group
    theta = jnp.stack([ppf_theta(c["gain"][i], c["f_hz"][i], c["zeta"][i], n_groups=1,
                                 dtype=design.geometry.radius.dtype)[0] for i in first])
    return prob, limits, design, theta


def _nominal(params, prob, limits, full: bool):
    """The nominal platform (no scatter) of ``params``: one :func:`validate` sample."""
    p0 = dataclasses.replace(prob, scatter=Scatter().scaled(0.0))
    s, _ = validate(params, p0, limits, 1, full=full, strategy="loop")
    z, z0 = s["z_rms"][0], s["open_z_rms"][0]
    p = 8
    with np.errstate(divide="ignore"):
        own = 20 * np.log10(z0 / z)
        rp = np.concatenate([np.asarray(prob.ref["sensors"]), np.asarray(prob.ref["rwa"]),
                             np.asarray(prob.ref["base"])])
        rep = 20 * np.log10(rp / z)
    stable = bool(s["stable"][0]) and bool(np.all(np.isfinite(z)))
    out = dict(stable=stable, stable_2x=bool(s["decay_rate_2x"][0] > 0), n_states_plant=int(s["n_states"]),
               spectral_radius=float(s["spectral_radius"][0]), spectral_radius_2x=float(s["spectral_radius_2x"][0]),
               voltage_3sigma_v=float(s["actuator_voltage_3sigma"][0]),
               constraints=constraint_table(s, limits))
    if stable:
        zs = z_slices(p)
        out.update(attenuation_db=own[zs.sensors].tolist(), rwa_attenuation_db=float(own[zs.rwa].min()),
                   base_force_attenuation_db=float(own[zs.base].min()),
                   rwa_attenuation_db_re_paper=float(rep[zs.rwa].min()),
                   base_force_attenuation_db_re_paper=float(rep[zs.base].min()),
                   base_force_attenuation_db_axes=own[zs.base].tolist())
    return out


def _objective_on(params, prob, limits, n, seed):
    """Risk measure of the objective over ``n`` fixed samples (the convergence check)."""
    s, _ = validate(params, prob, limits, n, seed=seed)
    J = jnp.asarray(s["J"])
    return float(jnp.mean(J) if prob.risk == "mean" else cvar(J, prob.alpha))


def _controller_report(theta, prob) -> dict:
    """``controller_initial`` / ``controller_final``: the PPF bank per channel, or the H2 weights."""
    if prob.controller == "h2":
        v = {k: float(x) for k, x in h2_values(jnp.asarray(theta)).items()}
        return dict(kind="h2", **v, delay_steps=prob.loop.delay_steps,
                    designed_on=f"the nominal platform's objective plant ({prob.loop.n_modes} modes exactly)")
    g, f, z = (np.asarray(x).tolist() for x in ppf_values(jnp.asarray(theta), prob.groups))
    return dict(gain=g, f_hz=f, zeta=z, f_leak_hz=prob.f_leak_hz, delay_steps=prob.loop.delay_steps)


def _theta0(prob, get):
    """Initial controller parameters of the configuration (``robust.ppf_*`` or ``robust.h2_*``)."""
    dt = prob.base.geometry.radius.dtype
    if prob.controller == "h2":
        return h2_theta(float(get("robust.h2_r")), float(get("robust.h2_noise")), float(get("robust.h2_input_noise")),
                        float(get("robust.h2_rolloff_hz")), dtype=dt)
    return ppf_theta(float(get("robust.ppf_gain")), float(get("robust.ppf_f_hz")), float(get("robust.ppf_zeta")),
                     max(prob.groups) + 1, dt)


def _authority(params, prob) -> dict:
    """Margins and the full-state LQR bound of ``params``'s nominal platform, on the plant
    with every mode (the exported ``plant_eval.npz``) at the controller's own 3-sigma voltage.

    The margins are the synthesis' (:func:`jaxplat.control.synthesis.margins`): every gain
    scale of :data:`~jaxplat.control.synthesis.MARGIN_SCALES` on all channels at once, and
    one extra fast step of delay.  The loop is :func:`jaxplat.realistic.realistic_response`'s
    (attenuation over the plant's own open loop).
    """
    design = design_of(params, prob.base)
    comp = compensator_of(params.gains, design, prob)
    lp = dataclasses.replace(prob.loop, n_modes=prob.loop.n_all, squarings=prob.squarings_full)
    rr = realistic_response(design, comp, lp, with_open=True)
    mg = margins(rr.fs, comp, lp.delay_steps, scales=MARGIN_SCALES)
    out = dict(gain_margin=gain_margin_of(mg["scales"], mg["spectral_radius"]), margins=mg)
    if not bool(rr.closed.stable):
        return out
    att = 20 * np.log10(np.asarray(rr.open.z_rms) / np.asarray(rr.closed.z_rms))
    zs = z_slices(rr.fs.C.shape[0])
    base, v = float(att[zs.base].min()), float(np.max(np.asarray(rr.closed.u_peak)))
    if np.isfinite(v) and v > 0:
        b = lqr_bound(rr.ev, lp.W, lp.f_band, v)
        out.update(voltage_3sigma_v=v, base_force_attenuation_db=base, rwa_attenuation_db=float(att[zs.rwa].min()),
                   lqr_bound_at_same_voltage=b,
                   base_force_gap_to_lqr_bound_db=float(b["base_force_attenuation_db"] - base))
    return out


def _pareto(prob, limits, res, field, levels, get, scale=1.0):
    prob_p = dataclasses.replace(prob, samples=int(get("robust.pareto_samples")))
    vals = [float(v) * scale for v in levels]
    pts_raw = pareto(prob_p, res.params, limits, field, vals, steps=int(get("robust.pareto_steps")), outer=2,
                     learning_rate=0.3 * float(get("robust.learning_rate")), gain_lr=float(get("robust.gain_lr")),
                     lam0=res.lam, mu0=res.mu, batch="vmap", quiet=True)
    pts = []
    for lvl, (v, p, _J, g) in zip(levels, pts_raw, strict=True):
        lim = jax.tree_util.tree_map(lambda x: x[0], stack_limits(limits, field, [v]))
        s, _ = validate(p, prob, lim, int(get("robust.pareto_validation_samples")))
        st = statistics(s, lim, prob.ref)
        q = st.get("quantiles", {})
        pts.append(dict(level=float(lvl), limit_si=float(v), feasible_fraction=st["all_constraints_fraction"],
                        stable_2x_fraction=st["stable_2x_fraction"],
                        base_force_attenuation_db_re_paper=q.get("base_force_attenuation_db_re_paper"),
                        voltage_3sigma_v=q.get("voltage_3sigma_v"),
                        active_constraints=[k for k, gi in zip(ROBUST_CONSTRAINTS, np.asarray(g), strict=True)
                                            if gi > -0.02]))
    return pts


def _convergence(res, prob, limits, params0, get, steps_run):
    """The convergence check: the objective on fixed samples at the start, the result and after
    more steps.  Returns ``(record, J initial, J final)``."""
    n_conv = int(get("robust.convergence_samples"))
    j_fin = _objective_on(res.params, prob, limits, n_conv, 7_000_001)
    j_more = _objective_on(res.continued["params"], prob, limits, n_conv, 7_000_001) if res.continued else None
    j_ini = _objective_on(params0, prob, limits, n_conv, 7_000_001)
    gain_more = None if j_more is None else float(10 * np.log10(j_fin / j_more))
    record = dict(
        rule=f"stop when a feasible subproblem's best improves by < {float(get('robust.stop_tol_db'))} dB",
        stopped_early=bool(res.stopped_early), outer_iterations=int(res.outer_run), steps=int(steps_run),
        check_steps=None if res.continued is None else int(res.continued["steps"]),
        check_samples=n_conv, objective_db_initial=float(10 * np.log10(j_ini)),
        objective_db_final=float(10 * np.log10(j_fin)),
        objective_db_after_more_steps=None if j_more is None else float(10 * np.log10(j_more)),
        gain_db_from_more_steps=gain_more, converged=bool(gain_more is not None and gain_more < 0.1))
    return record, j_ini, j_fin


def run(cfg: dict, out_dir, quiet: bool = False) -> dict:
    """``jaxplat run robust --out DIR`` (module docstring)."""
    t_start = time.perf_counter()
    timings = {}
    out, get, bar_quiet = study_output(cfg, out_dir, quiet, "robust")
    prob, limits = robust_problem_from_config(cfg)
    theta0 = _theta0(prob, get)
    params0 = init_params(prob.base, theta0, mode=get("robust.mode"), split=True, gain_scale=1.0)
    timings["setup_s"] = time.perf_counter() - t_start
    log.info("robust: %s controller, %d samples/step (%s), objective plant %d modes + static correction, "
             "tau = %.4g s, N = %d", prob.controller, prob.samples, prob.risk, prob.loop.n_modes, prob.loop.tau,
             prob.loop.N)

    with timed(timings, "baseline_s"):
        start = dict(objective_plant=_nominal(params0, prob, limits, False), full_plant=_nominal(params0, prob, limits, True))

    with timed(timings, "optimisation_s"):
        res = optimize(prob, limits, params0, steps=int(get("robust.steps")), outer=int(get("robust.outer")),
                       learning_rate=float(get("robust.learning_rate")), gain_lr=float(get("robust.gain_lr")),
                       mu0=float(get("robust.mu0")), mu_max=float(get("robust.mu_max")), quiet=bar_quiet,
                       stop_tol_db=float(get("robust.stop_tol_db")), continue_fraction=0.25)
    steps_run = res.outer_run * max(int(get("robust.steps")) // int(get("robust.outer")), 1)

    convergence, j_ini, j_fin = None, None, None
    if get("robust.convergence_check"):
        with timed(timings, "convergence_check_s"):
            convergence, j_ini, j_fin = _convergence(res, prob, limits, params0, get, steps_run)

    with timed(timings, "validation_s"):
        final = dict(objective_plant=_nominal(res.params, prob, limits, False),
                     full_plant=_nominal(res.params, prob, limits, True))
        n_val = int(get("robust.validation_samples"))
        samples, timing = validate(res.params, prob, limits, n_val, chunk=int(get("robust.chunk")),
                                   progress=not bar_quiet)
        mc = statistics(samples, limits, prob.ref)
        mc.update(plant=f"objective plant ({prob.loop.n_modes} modes exactly, the rest statically)",
                  batching=dict(strategy=timing["strategy"], chunk=timing["chunk"], devices=timing["devices"],
                                **fallback_record(timing)),
                  run_s=timing["run_s"], constraints=constraint_table(samples, limits))
        n_full = min(int(get("robust.full_plant_samples")), n_val)
        mc_full = None
        if n_full > 0:
            sf, _ = validate(res.params, prob, limits, n_full, full=True, chunk=int(get("robust.chunk")))
            mc_full = statistics(sf, limits, prob.ref)
            mc_full["plant"] = f"every mode ({prob.loop.n_all})"

    authority = None
    if get("robust.authority_report"):
        with timed(timings, "authority_s"):  # margins and the LQR bound of the final design
            authority = dict(initial=_authority(params0, prob), final=_authority(res.params, prob))
        a1 = authority["final"]
        log.info("robust: final design on every mode: gain margin %.2f, base %.2f dB at %.2f V; LQR bound at that "
                 "voltage %.2f dB", a1["gain_margin"], a1.get("base_force_attenuation_db", np.nan),
                 a1.get("voltage_3sigma_v", np.nan),
                 a1.get("lqr_bound_at_same_voltage", {}).get("base_force_attenuation_db", np.nan))

    grad = checked_gradient(get("robust.gradient_check"), timings, "robust gradient check", lambda: gradient_check(
        res.params, dataclasses.replace(prob, samples=int(get("robust.gradient_check_samples"))), limits))

    pareto_res = None
    if get("robust.pareto"):
        with timed(timings, "pareto_s"):
            pareto_res = dict(
                voltage=_pareto(prob, limits, res, "voltage", np.asarray(get("robust.pareto_voltages")).tolist(), get),
                mass=_pareto(prob, limits, res, "mass", np.asarray(get("robust.pareto_mass_ratios")).tolist(), get,
                             scale=float(limits.mass) / float(get("robust.mass_ratio"))))
        write_json(out / "pareto.json", pareto_res, undefined={"voltage": "unstable points", "mass": "unstable points"})

    # files
    d_eval = res.design
    ev = evaluation_plant(d_eval, aa_order=prob.loop.aa_order, aa_cut_hz=prob.loop.aa_cut_hz,
                          sensor=prob.loop.sensor, charge_gain=prob.loop.charge_gain,
                          full=reduced_plant(d_eval, f_max_hz=np.inf))
    comp = compensator_of(res.params.gains, res.design, prob)
    io.save_design(res.design, out / "design.json")
    io.export_json(res.design, out / "model.json")
    io.save_npz(out / "plant_eval.npz", **plant_eval_arrays(ev, np.asarray(prob.loop.W),
                                                            band_limit_filter(prob.loop.f_band, q=prob.loop.W.shape[0])))
    # the compensator as it runs (the controllers study's format): the computation delay
    # inside, Dc = 0, and delay_steps_inside says how many fast steps that is
    io.save_npz(out / "controller.npz", **controller_arrays(delay_compensator(comp, prob.loop.delay_steps)),
                delay_steps_inside=np.asarray(prob.loop.delay_steps), N=np.asarray(prob.loop.N))
    io.save_npz(out / "samples.npz", **{k: np.asarray(v) for k, v in samples.items()})
    write_json(out / "history.json", res.history, indent=None, undefined=history_undefined(res.history))
    if get("output.plots"):
        with timed(timings, "plots_s"):
            dpi = int(get("output.dpi"))
            h = {"objective (dB re paper open loop)": res.history["objective_db"],
                 "worst normalised constraint": res.history["worst_constraint"],
                 **{f"g: {k}": res.history[k] for k in ROBUST_CONSTRAINTS}}
            plot.save(plot.plot_history(h, title=f"Robust optimisation ({prob.risk}, S = {prob.samples})"),
                      out / "history.png", dpi)
            fsw = sample_fast(ev, prob.loop.tau, prob.loop.N, prob.loop.W, shaped=False)
            freqs = np.logspace(0, np.log10(0.45 / float(fsw.delta)), 200)
            zero = scale_compensator(delay_compensator(comp, prob.loop.delay_steps), 0.0)
            h_open = np.abs(np.asarray(loop_frf(fsw, zero, freqs)))
            closed = {f"optimised {prob.controller.upper()}": np.abs(np.asarray(loop_frf(fsw, delay_compensator(comp, prob.loop.delay_steps), freqs)))}
            plot.save(plot.plot_controller_frf(freqs, h_open, closed), out / "frf.png", dpi)
            plot.save(plot.plot_geometry_pair(res.design0, res.design), out / "geometry_before_after.png", dpi)
            if pareto_res:
                plot.save(plot.plot_robust_pareto(pareto_res), out / "pareto.png", dpi)

    b0 = start["full_plant"].get("base_force_attenuation_db")
    b1 = final["full_plant"].get("base_force_attenuation_db")
    cons = mc["constraints"]
    targets = dict(
        base_force_gain_db_full_plant_nominal=None if (b0 is None or b1 is None) else float(b1 - b0),
        beats_start_by_10db=bool(b0 is not None and b1 is not None and b1 - b0 >= 10.0),
        all_constraints_fraction=mc["all_constraints_fraction"],
        at_least_99pct_feasible_and_2x_stable=bool(mc["all_constraints_fraction"] >= 0.99
                                                   and mc["stable_2x_fraction"] >= 0.99),
        full_plant_all_constraints_fraction=None if mc_full is None else mc_full["all_constraints_fraction"],
        full_plant_stable_2x_fraction=None if mc_full is None else mc_full["stable_2x_fraction"],
        converged=None if convergence is None else convergence["converged"],
        stable_half_2x_and_delay_fraction=mc["stable_half_2x_and_delay_fraction"],
        base_force_20db_on_every_mode=bool((b1 or -np.inf) >= 20.0),
        gap_to_lqr_bound_db=None if authority is None else authority["final"].get("base_force_gap_to_lqr_bound_db"),
        within_3db_of_lqr_bound=None if authority is None else bool(
            (authority["final"].get("base_force_gap_to_lqr_bound_db") or np.inf) <= 3.0))
    if grad is not None:
        targets["gradient_within_1e-5"] = bool(grad["max_rel_error"] <= 1e-5)
    summary = dict(
        objective_name=prob.objective, risk=prob.risk, alpha=prob.alpha, samples_per_step=prob.samples,
        objective_definition=(f"{prob.risk} over the samples of mean over the axes of (closed-loop RMS / the paper "
                              "design's nominal open-loop RMS)^2, realistic plant (modal damping, AA filter, "
                              f"{prob.loop.delay_steps}-step delay, {prob.loop.n_modes} modes + static correction)"),
        objective_initial=None if j_ini is None else float(j_ini), objective_final=None if j_fin is None else float(j_fin),
        attenuation_db_initial=start["objective_plant"].get("attenuation_db"),
        attenuation_db_final=final["objective_plant"].get("attenuation_db"),
        attenuation_definition="20 log10(own open-loop RMS / closed-loop RMS), nominal platform, objective plant",
        rwa_attenuation_db=final["objective_plant"].get("rwa_attenuation_db"),
        base_force_attenuation_db=final["objective_plant"].get("base_force_attenuation_db"),
        start=start, final=final, constraints=final["objective_plant"]["constraints"],
        montecarlo=mc, montecarlo_full_plant=mc_full, convergence=convergence, gradient_check=grad,
        pareto=pareto_res, targets=targets, controller=prob.controller,
        controller_initial=_controller_report(theta0, prob), controller_final=_controller_report(res.params.gains, prob),
        authority=authority,
        split_initial=float(np.asarray(prob.base.piezo.split)), split_final=float(np.asarray(res.design.piezo.split)),
        multipliers={k: float(v) for k, v in zip(ROBUST_CONSTRAINTS, res.lam, strict=True)}, penalty=res.mu,
        layout=prob.base.piezo.layout, tau=prob.loop.tau, N=prob.loop.N, n_modes_objective_plant=prob.loop.n_modes,
        full_plant_guard=prob.full_plant_guard,
        launch=dict(lock=launch_lock(cfg, auto=True), load_factor_g=float(get("robust.load_factor")),
                    force_on_flexures_n=float(prob.load)),
        n_modes_all=prob.loop.n_all, squarings=prob.loop.squarings, constraints_worst_sample=cons, timings=timings)
    summary["wall_time_s"] = time.perf_counter() - t_start
    summary = with_verdict("robust", summary)
    unstable = ("the worst sample is unstable: its stationary voltage, field or stress does not exist (inf); the "
                "fractions beside it count it")
    write_json(out / "summary.json", summary, undefined={
        "pareto": "unstable points", "montecarlo.constraints": unstable, "montecarlo_full_plant.constraints": unstable,
        "constraints_worst_sample": unstable,
        "gradient_check": "the gradient or its finite differences are not finite at the final point"})
    return summary
