"""End-to-end experiments behind ``jaxplat run`` (the paper reproduction and friends).

Each runner takes a validated config dict (:mod:`jaxplat.config`) and an output
directory and returns the summary it wrote.  The numerical work is done by the
pipeline modules; this file only wires them together, records results and
draws the figures.  The CLI enables float64 before calling a runner; call
``jax.config.update("jax_enable_x64", True)`` yourself when using these from Python.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from . import config as cfgmod
from .design import Design
from .discrete import check_sampling, choose_tau_N, sample
from .disturbance import (
    band_limit_filter,
    band_limited_white_noise,
    shaped_plant,
    white_noise_intensity,
)
from .io import json_safe
from .modal import (
    PAPER_MODE_KINDS,
    PAPER_TABLE3_ANSYS,
    PAPER_TABLE3_EQUATION,
    classify_modes,
    modes,
)
from .pof import best_dvf_gain, design_pof, state_feedback_lqr
from .response import attenuation_db, pof_frf, simulate_pof, steady_state_covariance
from .statespace import Plant, ReducedModel, reduced_plant

__all__ = ["PaperProblem", "paper_problem", "evaluate_controller", "voltage_limited_design",
           "run_paper", "RUNNERS"]

log = logging.getLogger("jaxplat")

#: Modes of the higher-order plant used to check spillover: every mode below this (Hz).
FULL_ORDER_HZ = 2000.0


class PaperProblem:
    """Everything the Section 5 experiment needs, built once from a design.

    Attributes:
        design: the design.
        reduced: the reduced plant (6 modes, 12 states).
        full: the higher-order plant (every mode below 2 kHz).
        tau: output-sampling period (s).
        N: sub-intervals per tau.
        sys: :class:`~jaxplat.discrete.SampledSystem` of the reduced plant.
        W: (3, 3) disturbance intensity (N^2 s).
        X0: (n, n) the state covariance the disturbance injects per output period
            (the POF cost's initial-state weight).
        Q: (n, n) state weight.
        R: (m, m) input weight.
        filt: the band-limiting shaping filter of the disturbance.

    The controller is designed on the reduced plant driven by white noise of
    intensity W (the design model); every evaluation (covariances, time
    simulations, attenuation, voltages) uses the plant with the disturbance
    band-limited by ``filt`` (:func:`jaxplat.disturbance.band_limit_filter`), so
    the residual modes above 1 kHz are not excited by noise outside the band.
    """

    def __init__(self, design: Design, reduced: ReducedModel, full: ReducedModel, tau: float, N: int,
                 W, Q, R, f_max: float = 1000.0):
        self.design, self.reduced, self.full = design, reduced, full
        self.tau, self.N = float(tau), int(N)
        self.sys = sample(reduced.plant, self.tau, self.N)
        self.W = W
        self.f_max = float(f_max)
        self.filt = band_limit_filter(self.f_max, q=W.shape[0])
        s = self.sys
        self.X0 = s.Gamma_w_lift @ jnp.kron(jnp.eye(self.N), W / s.delta) @ s.Gamma_w_lift.T
        self.Q, self.R = Q, R

    @property
    def plant(self) -> Plant:
        return self.reduced.plant

    def shaped(self, plant: Plant | None = None) -> Plant:
        """``plant`` (default: the design plant) with the band-limited disturbance input."""
        return shaped_plant(self.plant if plant is None else plant, self.filt)


def paper_problem(design: Design, *, n_modes=6, tau="auto", N="auto", samples_per_period=40.0,
                  Q=1e12, R=0.5, rms=1.0, f_max=1000.0) -> PaperProblem:
    """Build the Section 5 problem.

    Sampling rule (when ``tau``/``N`` are "auto"): ``tau`` gives the fastest retained
    mode ``samples_per_period`` output samples per period (default 40, i.e. the
    output Nyquist frequency, 3.9 kHz for the paper design, lies above every mode of
    the 2 kHz spillover plant, so no residual mode aliases onto the controlled
    band), ``N = max(controllability index, 4)`` (:func:`jaxplat.discrete.choose_tau_N`).
    """
    red = reduced_plant(design, n_modes=n_modes)
    full = reduced_plant(design, f_max_hz=FULL_ORDER_HZ)
    if tau == "auto" or N == "auto":
        t_auto, n_auto = choose_tau_N(red.plant, samples_per_period=samples_per_period)
        tau = t_auto if tau == "auto" else float(tau)
        N = n_auto if N == "auto" else int(N)
    check_sampling(red.plant, tau, N)
    n, m = red.plant.n_states, red.plant.n_inputs
    W = jnp.eye(3) * white_noise_intensity(rms, f_max)
    return PaperProblem(design, red, full, tau, N, W, Q * jnp.eye(n), R * jnp.eye(m), f_max)


def _cov(plant: Plant, K, tau, W, Cz=None):
    return steady_state_covariance(plant, K, tau, W, Cz)


def evaluate_controller(prob: PaperProblem, K, plant: Plant | None = None) -> dict:
    """Open- vs closed-loop stationary statistics of POF gains K on a plant.

    Returns:
        dict with ``attenuation_db`` (p,), ``sensor_rms_open``/``_closed`` (V),
        ``actuator_rms`` and ``actuator_peak_3sigma`` (V), ``spectral_radius``, ``stable``.
    """
    plant = prob.shaped(plant)
    zero = jnp.zeros_like(K)
    op = _cov(plant, zero, prob.tau, prob.W)
    cl = _cov(plant, K, prob.tau, prob.W)
    att = attenuation_db(op.sensor_rms, cl.sensor_rms)
    return dict(
        attenuation_db=np.asarray(att).tolist(),
        sensor_rms_open=np.asarray(op.sensor_rms).tolist(),
        sensor_rms_closed=np.asarray(cl.sensor_rms).tolist(),
        actuator_rms=np.asarray(cl.actuator_rms).tolist(),
        actuator_peak_3sigma=np.asarray(cl.actuator_peak).tolist(),
        spectral_radius=float(cl.spectral_radius),
        stable=bool(cl.stable),
    )


def _design(prob: PaperProblem, R_scale: float = 1.0, steps=300, learning_rate=0.02):
    return design_pof(prob.sys, prob.plant.C, prob.Q, prob.R * R_scale, X0=prob.X0,
                      steps=steps, learning_rate=learning_rate)


def voltage_limited_design(prob: PaperProblem, v_limit=50.0, steps=300, learning_rate=0.02, iters=14):
    """POF gains whose worst actuator 3-sigma voltage equals ``v_limit`` (V).

    Bisection on the scale of R (log space): the paper's weights give voltages that
    depend on the disturbance level, which the paper does not state; this finds the
    most aggressive POF design of the same cost family that respects the limit.

    Returns:
        ``(POFResult, R_scale)``.
    """
    lo, hi = -6.0, 8.0  # log10 of the R scale
    best = None
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        res = _design(prob, 10.0**mid, steps, learning_rate)
        peak = float(jnp.max(_cov(prob.shaped(), res.K, prob.tau, prob.W).actuator_peak))
        if bool(res.stable) and peak <= v_limit:
            best = (res, 10.0**mid)
            hi = mid
        else:
            lo = mid
    if best is None:
        res = _design(prob, 10.0**hi, steps, learning_rate)
        best = (res, 10.0**hi)
    return best


def full_order_problem(prob: PaperProblem) -> PaperProblem:
    """The same experiment on the higher-order plant (every mode below 2 kHz)."""
    n = prob.full.plant.n_states
    q = float(prob.Q[0, 0])
    return PaperProblem(prob.design, prob.full, prob.full, prob.tau, prob.N, prob.W,
                        q * jnp.eye(n), prob.R, prob.f_max)


def spillover_aware_design(prob: PaperProblem, K_reduced, steps=300, learning_rate=0.02,
                           rho_target=0.9999, R_scale=1.0):
    """Re-design POF gains on the higher-order plant, starting from a reduced-model design.

    A design on the 6-mode model can destabilise the residual modes (the piezo
    beams' own bending modes near 1.0 and 1.6 kHz are far more controllable and
    observable than the platform modes).  The reduced-model gains are scaled
    by the largest ``s`` in (0, 1] (bisection) that keeps the *full-order*
    closed loop's spectral radius below ``rho_target``; from there the Eq. 55 cost
    of the full-order plant is minimised by :func:`jaxplat.pof.design_pof`, whose
    steps never leave the stable region.  The state weight is output-weighted,
    ``Q = q_y C^T C + 1e-6 ||q_y C^T C|| I`` with ``q_y ||C||^2 = Q_paper``: a uniform
    weight on all 28 modal states would favour the stiff residual modes, whose
    velocity states are 10x faster, over what the sensors see.

    Returns:
        ``(POFResult on the full-order plant, s, full-order PaperProblem)``.
    """
    from .linalg import spectral_radius
    from .pof import closed_loop

    pf = full_order_problem(prob)

    def rho(s):
        return float(spectral_radius(closed_loop(pf.sys, s * K_reduced, pf.plant.C)))

    if rho(1.0) < rho_target:
        s = 1.0
    else:
        lo, hi = 0.0, 1.0
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if rho(mid) < rho_target else (lo, mid)
        s = lo
    C = pf.plant.C
    q = float(prob.Q[0, 0])
    Qy = q / float(jnp.linalg.norm(C, 2)) ** 2 * (C.T @ C)
    Qy = Qy + 1e-6 * q * jnp.eye(C.shape[1])
    res = design_pof(pf.sys, C, Qy, pf.R * R_scale, X0=pf.X0, K_init=s * K_reduced,
                     steps=steps, learning_rate=learning_rate)
    return res, s, pf


def _simulate(prob: PaperProblem, plant: Plant, K, xi):
    """Time simulation of ``plant`` under the band-limited disturbance driven by white ``xi``.

    Returns ``(SimResult, w)`` with the disturbance forces ``w = Cf x_f`` (T, 3).
    """
    shaped = prob.shaped(plant)
    r = simulate_pof(shaped, K, prob.tau, xi, store_states=True)
    n = plant.n_states
    w = r.x[:, n:] @ prob.filt.Cf.T
    return r, w


def _stat_check(prob: PaperProblem, K, key, n_runs=8, seconds=8.0):
    """Time-simulation RMS vs the covariance RMS (dB) over n_runs x seconds after a 1 s transient."""
    n_per = int(round(seconds / prob.tau))
    n_skip = int(round(1.0 / prob.tau))
    nsteps = (n_per + n_skip) * prob.N
    keys = jax.random.split(key, n_runs)
    delta = prob.tau / prob.N

    plant = prob.shaped()

    def one(k, K):
        w = band_limited_white_noise(k, nsteps, delta, jnp.diag(prob.W))
        r = simulate_pof(plant, K, prob.tau, w, store_states=False)
        y = r.y[n_skip * prob.N:]
        return jnp.mean(y**2, axis=0)

    out = {}
    for name, Kx in (("open", jnp.zeros_like(K)), ("closed", K)):
        ms = jax.lax.map(lambda k, Kx=Kx: one(k, Kx), keys)
        rms_sim = np.sqrt(np.asarray(jnp.mean(ms, axis=0)))
        rms_cov = np.asarray(_cov(plant, Kx, prob.tau, prob.W).sensor_rms)
        out[name] = (20 * np.log10(rms_sim / rms_cov)).tolist()
    out["simulated_seconds"] = n_runs * seconds
    out["max_abs_db"] = float(np.max(np.abs(np.concatenate([out["open"], out["closed"]]))))
    return out




def _savefig(fig, path, dpi):
    fig.savefig(path, dpi=dpi, bbox_inches="tight")


def _figures(out: Path, prob: PaperProblem, t, w, sim_open, sim_closed, K, dpi):
    from . import plot

    labels_s = [f"sensor {i + 1}" for i in range(8)]
    labels_a = [f"actuator {i + 1}" for i in range(8)]
    fig = plot.plot_time_histories(t, np.asarray(w), labels=["Fx", "Fy", "Fz"],
                                   title="Disturbance forces at node 1 (Fig. 7)", ylabel="force (N)")
    _savefig(fig, out / "fig7_disturbances.png", dpi)
    fig = plot.plot_time_histories(t, np.asarray(sim_open.y), labels=labels_s,
                                   title="Sensor outputs, open vs closed loop (Fig. 8)", ylabel="voltage (V)",
                                   Y2=np.asarray(sim_closed.y), legend=("open loop", "POF"))
    _savefig(fig, out / "fig8_sensors.png", dpi)
    fig = plot.plot_time_histories(t, np.asarray(sim_closed.u), labels=labels_a,
                                   title="Actuator voltages under POF (Fig. 9)", ylabel="voltage (V)")
    _savefig(fig, out / "fig9_actuators.png", dpi)
    f = np.logspace(np.log10(10.0), np.log10(0.5 / prob.tau), 400)
    H_o = np.asarray(pof_frf(prob.plant, jnp.zeros_like(K), prob.tau, f))
    H_c = np.asarray(pof_frf(prob.plant, K, prob.tau, f))
    fig = plot.plot_frf(f, H_o, H_c, labels=labels_s, input_labels=["Fx", "Fy", "Fz"],
                        title="Disturbance to sensor, open vs closed loop", ylabel="|H| (dB re 1 V/N)",
                        legend=("open loop", "POF"))
    _savefig(fig, out / "frf_closed_vs_open.png", dpi)
    fig = plot.plot_modes(prob.design, n=6)
    _savefig(fig, out / "modes.png", dpi)


def run_paper(cfg: dict, out_dir, quiet: bool = False) -> dict:
    """The paper's Section 4-5 experiment (``jaxplat run paper``).

    Writes ``summary.json``, ``plant.npz``, ``plant_full.npz``, ``controller.npz``,
    ``model.json`` and the figures to ``out_dir``.
    """
    from . import io

    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    get = lambda k: cfgmod.get(cfg, k)  # noqa: E731
    design = cfgmod.design_from_config(cfg)

    m = modes(design, 6)
    freqs = np.asarray(m.frequencies_hz)
    kinds = classify_modes(m, design)
    log.info("modes: %s Hz", np.round(freqs, 2))

    prob = paper_problem(
        design, n_modes=get("controller.n_modes"), tau=get("controller.tau"), N=get("controller.N"),
        samples_per_period=get("controller.samples_per_period"), Q=get("controller.Q"),
        R=get("controller.R"), rms=get("disturbance.rms"), f_max=get("disturbance.f_max"))
    log.info("tau = %.4g s, N = %d", prob.tau, prob.N)
    steps, lr = get("controller.steps"), get("controller.learning_rate")
    res = _design(prob, 1.0, steps, lr)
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
    op = _cov(p_state, jnp.zeros_like(K_lqr), delta, prob.W, sp.C)
    cl = _cov(p_state, K_lqr, delta, prob.W, sp.C)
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
    sim_o, w = _simulate(prob, prob.plant, jnp.zeros_like(K), xi)
    sim_c, _ = _simulate(prob, prob.plant, K, xi)
    sim_cf, _ = _simulate(prob, prob.full.plant, K, xi)
    sim_sf, _ = _simulate(prob, prob.full.plant, res_s.K, xi)
    sim_sf_o, _ = _simulate(prob, prob.full.plant, jnp.zeros_like(K), xi)
    rms = lambda y: np.sqrt(np.mean(np.asarray(y) ** 2, axis=0))  # noqa: E731
    stat = _stat_check(prob, K, k_stat)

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
    summary["wall_time_s"] = time.perf_counter() - t_start

    filt = dict(filter_A=np.asarray(prob.filt.Af), filter_B=np.asarray(prob.filt.Bf),
                filter_C=np.asarray(prob.filt.Cf))
    io.save_statespace(out / "plant.npz", prob.plant, noise_psd=np.asarray(prob.W), **filt)
    io.save_statespace(out / "plant_full.npz", prob.full.plant, noise_psd=np.asarray(prob.W), **filt)
    io.save_npz(out / "controller.npz", K=np.asarray(K), tau=np.asarray(prob.tau),
                K_voltage_limited=np.asarray(res_v.K), K_spillover_aware=np.asarray(res_s.K))
    io.export_json(design, out / "model.json")
    if get("output.plots"):
        t = np.arange(n_steps) * delta
        _figures(out, prob, t, w, sim_o, sim_c, K, get("output.dpi"))
    (out / "summary.json").write_text(json.dumps(json_safe(summary), indent=2, allow_nan=False))
    return summary


RUNNERS = {"paper": run_paper}
from .rwa import run_rwa as _run_rwa  # noqa: E402

RUNNERS["rwa"] = _run_rwa
from .montecarlo import run_montecarlo as _run_montecarlo  # noqa: E402

RUNNERS["montecarlo"] = _run_montecarlo
from .optimize import run_optimize as _run_optimize  # noqa: E402

RUNNERS["optimize"] = _run_optimize
