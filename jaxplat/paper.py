"""The paper's Section 4-5 problem: plant, sampling, POF designs and their evaluation.

:func:`paper_problem` builds everything the experiment needs from a design (the
6-mode design model, the higher-order spillover plant, the sampling rule, the
weights and the band-limited disturbance); the other functions design and evaluate
controllers on it.  ``jaxplat run paper`` (:mod:`jaxplat.app.studies.paper`) wires them
into the reproduction report.  The library never enables float64: call
``jax.config.update("jax_enable_x64", True)`` first.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .control.pof import closed_loop, design_pof
from .control.response import attenuation_db, simulate_pof, steady_state_covariance
from .control.sampling import lifted_noise_covariance, sample
from .control.sampling_rule import resolve_sampling
from .design import Design
from .kernels.linalg import spectral_radius
from .plant.disturbance import (
    band_limit_filter,
    band_limited_white_noise,
    shaped_plant,
    white_noise_intensity,
)
from .plant.statespace import Plant, ReducedModel, reduced_plant

__all__ = ["PaperProblem", "paper_problem", "evaluate_controller", "paper_pof_design",
           "voltage_limited_design", "full_order_problem", "spillover_aware_design",
           "simulate_shaped", "time_vs_covariance", "FULL_ORDER_HZ"]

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
        sys: :class:`~jaxplat.control.sampling.SampledSystem` of the reduced plant.
        W: (3, 3) disturbance intensity (N^2 s).
        X0: (n, n) the state covariance the disturbance injects per output period
            (the POF cost's initial-state weight).
        Q: (n, n) state weight.
        R: (m, m) input weight.
        filt: the band-limiting shaping filter of the disturbance.

    The controller is designed on the reduced plant driven by white noise of
    intensity W (the design model); every evaluation (covariances, time
    simulations, attenuation, voltages) uses the plant with the disturbance
    band-limited by ``filt`` (:func:`jaxplat.plant.disturbance.band_limit_filter`), so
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
        self.X0 = lifted_noise_covariance(s, W)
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
    band), ``N = max(controllability index, 4)`` (:func:`jaxplat.control.sampling_rule.choose_tau_N`).
    """
    red = reduced_plant(design, n_modes=n_modes)
    full = reduced_plant(design, f_max_hz=FULL_ORDER_HZ)
    tau, N = resolve_sampling(red.plant, tau, N, samples_per_period)
    n, m = red.plant.n_states, red.plant.n_inputs
    W = jnp.eye(3) * white_noise_intensity(rms, f_max)
    return PaperProblem(design, red, full, tau, N, W, Q * jnp.eye(n), R * jnp.eye(m), f_max)


def evaluate_controller(prob: PaperProblem, K, plant: Plant | None = None) -> dict:
    """Open- vs closed-loop stationary statistics of POF gains K on a plant.

    Returns:
        dict with ``attenuation_db`` (p,), ``sensor_rms_open``/``_closed`` (V),
        ``actuator_rms`` and ``actuator_peak_3sigma`` (V), ``spectral_radius``, ``stable``.
    """
    plant = prob.shaped(plant)
    zero = jnp.zeros_like(K)
    op = steady_state_covariance(plant, zero, prob.tau, prob.W)
    cl = steady_state_covariance(plant, K, prob.tau, prob.W)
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


def paper_pof_design(prob: PaperProblem, R_scale: float = 1.0, steps=300, learning_rate=0.02):
    """The paper's POF design (Eq. 48-55) on the reduced plant, with ``R`` scaled by ``R_scale``."""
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
        res = paper_pof_design(prob, 10.0**mid, steps, learning_rate)
        peak = float(jnp.max(steady_state_covariance(prob.shaped(), res.K, prob.tau, prob.W).actuator_peak))
        if bool(res.stable) and peak <= v_limit:
            best = (res, 10.0**mid)
            hi = mid
        else:
            lo = mid
    if best is None:
        res = paper_pof_design(prob, 10.0**hi, steps, learning_rate)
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
    of the full-order plant is minimised by :func:`jaxplat.control.pof.design_pof`, whose
    steps never leave the stable region.  The state weight is output-weighted,
    ``Q = q_y C^T C + 1e-6 ||q_y C^T C|| I`` with ``q_y ||C||^2 = Q_paper``: a uniform
    weight on all 28 modal states would favour the stiff residual modes, whose
    velocity states are 10x faster, over what the sensors see.

    Returns:
        ``(POFResult on the full-order plant, s, full-order PaperProblem)``.
    """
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


def simulate_shaped(prob: PaperProblem, plant: Plant, K, xi):
    """Time simulation of ``plant`` under the band-limited disturbance driven by white ``xi``.

    Returns ``(SimResult, w)`` with the disturbance forces ``w = Cf x_f`` (T, 3).
    """
    shaped = prob.shaped(plant)
    r = simulate_pof(shaped, K, prob.tau, xi, store_states=True)
    n = plant.n_states
    w = r.x[:, n:] @ prob.filt.Cf.T
    return r, w


def time_vs_covariance(prob: PaperProblem, K, key, n_runs=8, seconds=8.0):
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
        rms_cov = np.asarray(steady_state_covariance(plant, Kx, prob.tau, prob.W).sensor_rms)
        out[name] = (20 * np.log10(rms_sim / rms_cov)).tolist()
    out["simulated_seconds"] = n_runs * seconds
    out["max_abs_db"] = float(np.max(np.abs(np.concatenate([out["open"], out["closed"]]))))
    return out
