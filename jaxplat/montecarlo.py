"""Monte Carlo robustness studies: per-sample evaluation, statistics, time-simulation check.

The scatter model is :mod:`jaxplat.plant.scatter`; batching over samples and devices is
:func:`jaxplat.runtime.batching.run_batched`; ``jaxplat run montecarlo`` is
:mod:`jaxplat.app.studies.montecarlo`.

What is computed per sample (:func:`evaluate_design`): assembly, constraints, the
generalised eigenproblem (full, or the partial subspace solver
:func:`jaxplat.kernels.subspace.subspace_eigh`), the reduced plant
(:func:`jaxplat.plant.statespace.projected_plant`, Eq. 39-47) and the exact stationary
covariance of the POF loop under the disturbance
(:func:`jaxplat.control.response.steady_state_covariance`; ``jaxplat run montecarlo`` uses the
paper run's band-limited force, the Butterworth shaping filter ``filt``, so a nominal
sample reproduces ``jaxplat run paper`` exactly), open loop and closed loop with POF
gains ``K``: sensor attenuation (dB), RWA-centroid translation attenuation,
closed-loop spectral radius and stability.  The controller is fixed (robustness of a
given design: ``tau``, ``N`` and ``K`` of the nominal design) or re-designed for every
sample (``controller="redesign"``, :func:`jaxplat.control.pof.design_pof` on the sample's
plant; expensive).

On the realistic evaluation plant (``MonteCarloStudy.plant = "evaluation"``,
:func:`evaluate_realistic`) the same POF gains, delayed by the computation delay, are
judged on every mode of the sample (the first ``loop.n_modes`` exactly, the rest by their
static correction), modal damping, the AA filter per sensor
(:func:`jaxplat.realistic.realistic_response`): stability at 1x and 2x the gains, the
attenuation of the sensors, of the RWA translation and of the base force (each against
the sample's own open loop on the same plant) and the 3-sigma voltage.

Covariance statistics do not depend on a disturbance seed.  Seeds enter only through
the optional short time simulation of the first few samples
(:func:`time_simulation_check`), which compares the simulated attenuation of a
white-noise realisation (seed ``fold_in(fold_in(PRNGKey(disturbance_seed), i), 1)``)
with the covariance value.  Nothing here enables float64.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats as sst

from .control.compensator import Compensator
from .control.controllers import pof_compensator
from .control.pof import design_pof
from .control.response import attenuation_db, simulate_pof, steady_state_covariance
from .control.sampling import lifted_noise_covariance, sample
from .design import Design
from .errors import ConfigError
from .plant.disturbance import band_limited_white_noise, shaped_output, shaped_plant
from .plant.evalplant import z_slices
from .plant.scatter import Scatter, sample_design, sample_key
from .plant.statespace import projected_plant
from .realistic import RealisticLoop, realistic_response
from .runtime.batching import run_batched

__all__ = [
    "evaluate_design",
    "evaluate_realistic",
    "make_sample_fn",
    "make_realistic_sample_fn",
    "statistics",
    "realistic_statistics",
    "PLANTS",
    "MonteCarloStudy",
    "run_study",
    "time_simulation_check",
]


def evaluate_design(design: Design, K, tau, W, n_modes: int = 6, eigensolver: str = "full",
                    controller: str = "fixed", Q=None, R=None, redesign_steps: int = 100,
                    redesign_lbfgs_steps: int = 50, filt=None) -> dict:
    """Open- vs closed-loop stationary statistics of one design (pure JAX).

    Args:
        design: the platform (may be traced).
        K: (N, m, p) POF gains of the fixed controller (also the shape/N of a re-design).
        tau: output period, s.  W: (3, 3) disturbance intensity, N^2 s (of the white
            noise that drives ``filt`` when a filter is given).
        filt: optional :class:`~jaxplat.plant.disturbance.ShapingFilter` (the paper run's
            band limit, :func:`~jaxplat.plant.disturbance.band_limit_filter`); ``None``: the
            force at node 1 is white with intensity ``W``.
        controller: ``"fixed"`` (use K) or ``"redesign"`` (design_pof on this plant with
            Q, R, the lifted disturbance covariance as X0; needs Q and R).

    Returns:
        dict of arrays: ``attenuation_db`` (8,), ``min_attenuation_db``,
        ``rwa_attenuation_db`` (3,: x, y, z translation of the RWA centroid),
        ``stable``, ``spectral_radius``, ``frequencies_hz`` (n_modes,),
        ``sensor_rms_open``/``sensor_rms_closed`` (8,), ``actuator_peak_v`` (8,).
        ``valid``: the sample's model could be computed (finite positive frequencies, a
        finite open-loop response and closed-loop spectral radius); an invalid sample
        is never counted as stable.  Unstable closed loops give ``-inf`` attenuation.
    """
    red = projected_plant(design, n_modes, eigensolver)
    plant, omega, Cz = red.plant, red.omega, red.Cz_rwa
    if filt is not None:  # band-limited disturbance: state [x, x_f], as paper.PaperProblem.shaped
        plant, Cz = shaped_plant(plant, filt), shaped_output(Cz, filt)
    if controller == "redesign":
        sys_ = sample(plant, tau, K.shape[0])
        K = design_pof(sys_, plant.C, Q, R, X0=lifted_noise_covariance(sys_, W), steps=redesign_steps,
                       lbfgs_steps=redesign_lbfgs_steps, check=False).K
    elif controller != "fixed":
        raise ConfigError(f"controller must be 'fixed' or 'redesign', got {controller!r}")
    Cz3 = Cz[:3]
    op = steady_state_covariance(plant, jnp.zeros_like(K), tau, W, Cz3)
    cl = steady_state_covariance(plant, K, tau, W, Cz3)
    att = attenuation_db(op.sensor_rms, cl.sensor_rms)
    # a sample whose model could not be computed (a failed factorisation: NaN modes, or an
    # open loop without a stationary response) is invalid, not "unstable"
    valid = (jnp.all(jnp.isfinite(omega)) & jnp.all(omega > 0) & jnp.all(jnp.isfinite(op.sensor_rms))
             & jnp.isfinite(cl.spectral_radius))
    return dict(
        attenuation_db=att,
        min_attenuation_db=jnp.min(att),
        rwa_attenuation_db=attenuation_db(op.output_rms, cl.output_rms),
        stable=cl.stable & valid,
        valid=valid,
        spectral_radius=cl.spectral_radius,
        frequencies_hz=omega / (2 * jnp.pi),
        sensor_rms_open=op.sensor_rms,
        sensor_rms_closed=cl.sensor_rms,
        actuator_peak_v=cl.actuator_peak,
    )


#: What a study judges its samples on (``MonteCarloStudy.plant``): the label and a description.
PLANTS = {
    "design": ("design_model", "the controller's 6-mode design model (the paper's Rayleigh damping, no AA "
                               "filter, zero latency)"),
    "evaluation": ("evaluation_plant", "the realistic evaluation plant: every mode of the sample (the lowest "
                                       "exactly, the rest statically corrected), modal damping, an AA filter "
                                       "per sensor and the computation delay (docs/realistic_loop.md)"),
}


def evaluate_realistic(design: Design, K, loop: RealisticLoop) -> dict:
    """The POF gains ``K`` (N, m, p), or any undelayed :class:`~jaxplat.control.compensator.Compensator`,
    on ``design``'s realistic plant (pure JAX, vmappable).

    ``design`` carries the damping to evaluate with (modal, :func:`jaxplat.plant.evalplant.realistic_design`);
    the gains act at period ``loop.tau`` after ``loop.delay_steps`` fast steps of delay.

    Returns:
        dict of arrays with the keys of :func:`evaluate_design` that :func:`statistics`
        reads (``attenuation_db`` (p,) of the sensors, ``rwa_attenuation_db`` (3,),
        ``stable``, ``valid``, ``spectral_radius``, ``frequencies_hz`` (6,),
        ``actuator_peak_v`` (m,)) plus ``stable_2x``, ``spectral_radius_2x``,
        ``base_attenuation_db`` (3,), the worst axes ``rwa_attenuation_db_min`` and
        ``base_attenuation_db_min``, ``voltage_3sigma_v`` and the open/closed ``z`` RMS.
        Unstable loops give ``-inf`` attenuation and ``inf`` voltage.
    """
    comp = K if isinstance(K, Compensator) else pof_compensator(jnp.asarray(K), loop.tau)
    rr = realistic_response(design, comp, loop, with_open=True)
    cl, op = rr.closed, rr.open
    p = rr.ev.plant.C.shape[0]
    att = attenuation_db(op.z_rms, cl.z_rms)
    omega = rr.full.omega
    rho2 = jnp.exp(-jnp.min(rr.decay_2x) * loop.tau)
    valid = (jnp.all(jnp.isfinite(omega)) & jnp.all(omega > 0) & jnp.all(jnp.isfinite(op.z_rms))
             & op.stable & jnp.isfinite(cl.spectral_radius))
    zs = z_slices(p)
    return dict(
        attenuation_db=att[zs.sensors],
        min_attenuation_db=jnp.min(att[zs.sensors]),
        rwa_attenuation_db=att[zs.rwa],
        rwa_attenuation_db_min=jnp.min(att[zs.rwa]),
        base_attenuation_db=att[zs.base],
        base_attenuation_db_min=jnp.min(att[zs.base]),
        stable=cl.stable & valid,
        stable_2x=(rho2 < 1.0) & cl.stable & valid,
        valid=valid,
        spectral_radius=cl.spectral_radius,
        spectral_radius_2x=rho2,
        frequencies_hz=omega[:6] / (2 * jnp.pi),
        actuator_peak_v=cl.u_peak,
        voltage_3sigma_v=jnp.max(cl.u_peak),
        z_rms_open=op.z_rms,
        z_rms_closed=cl.z_rms,
    )


def make_sample_fn(nominal: Design, K, tau, W, scatter: Scatter, seed: int = 0, **kw):
    """``fn(i) -> evaluate_design(sample_design(nominal, sample_key(seed, i), scatter), ...)``."""
    K = jnp.asarray(K)
    W = jnp.asarray(W)

    def fn(i):
        d = sample_design(nominal, sample_key(seed, i), scatter)
        return evaluate_design(d, K, tau, W, **kw)

    return fn


def make_realistic_sample_fn(nominal: Design, K, loop: RealisticLoop, scatter: Scatter, seed: int = 0):
    """``fn(i) -> evaluate_realistic(sample_design(nominal, sample_key(seed, i), scatter), K, loop)``
    (``K``: POF gains or an undelayed compensator)."""
    K = K if isinstance(K, Compensator) else jnp.asarray(K)

    def fn(i):
        return evaluate_realistic(sample_design(nominal, sample_key(seed, i), scatter), K, loop)

    return fn


def _q(x, qs=(5, 50, 95)):
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        return {f"p{q}": None for q in qs}
    return {f"p{q}": float(np.percentile(x, q)) for q in qs}


def statistics(out: dict) -> dict:
    """Summary statistics of per-sample results (NumPy, deterministic).

    Attenuation quantiles are over the *stable* samples (an unstable closed loop has no
    stationary RMS); ``stable_fraction`` counts all samples, with a 95 % Clopper-Pearson
    interval.
    """
    stable = np.asarray(out["stable"], dtype=bool)
    valid = np.asarray(out.get("valid", np.ones_like(stable)), dtype=bool)
    stable = stable & valid
    n = int(stable.size)
    ns = int(stable.sum())
    att = np.asarray(out["attenuation_db"], dtype=np.float64)
    amin = np.min(att, axis=1)
    a_st = amin[stable]
    lo = float(sst.beta.ppf(0.025, ns, n - ns + 1)) if ns > 0 else 0.0
    hi = float(sst.beta.ppf(0.975, ns + 1, n - ns)) if ns < n else 1.0
    per_sensor = [_q(att[stable, j]) for j in range(att.shape[1])]
    worst = None
    if ns:
        iw = int(np.flatnonzero(stable)[np.argmin(a_st)])
        worst = dict(sample=iw, min_attenuation_db=float(amin[iw]),
                     attenuation_db=att[iw].tolist(),
                     spectral_radius=float(out["spectral_radius"][iw]),
                     frequencies_hz=np.asarray(out["frequencies_hz"][iw]).tolist())
    # radius and frequencies over the valid samples (an invalid one has none)
    rho = np.asarray(out["spectral_radius"], dtype=np.float64)[valid]
    freqs = np.asarray(out["frequencies_hz"], dtype=np.float64)[valid]
    return dict(
        samples=n,
        stable_fraction=ns / n,
        stable_fraction_ci95=[lo, hi],
        n_unstable=int(np.sum(valid & ~stable)),
        n_invalid=int(np.sum(~valid)),
        invalid_fraction=float(np.mean(~valid)),
        attenuation_db_quantiles=_q(a_st),
        attenuation_db_mean=float(np.mean(a_st)) if ns else None,
        attenuation_db_min=float(np.min(a_st)) if ns else None,
        attenuation_db_per_sensor=per_sensor,
        rwa_attenuation_db_quantiles=[_q(np.asarray(out["rwa_attenuation_db"])[stable, j]) for j in range(3)],
        spectral_radius_max=float(np.max(rho)) if rho.size else None,
        spectral_radius_quantiles=_q(rho, (50, 95, 99)),
        frequencies_hz_quantiles=[_q(freqs[:, j]) for j in range(freqs.shape[1])],
        worst_case=worst,
    )


def realistic_statistics(out: dict) -> dict:
    """Statistics of :func:`evaluate_realistic` samples beyond :func:`statistics` (NumPy).

    Fractions over all samples (95 % Clopper-Pearson intervals); attenuation and voltage
    quantiles over the stable samples, spectral radii over the valid ones.
    """
    valid = np.asarray(out["valid"], dtype=bool)
    st = np.asarray(out["stable"], dtype=bool) & valid
    st2 = np.asarray(out["stable_2x"], dtype=bool) & valid
    n = int(st.size)

    def frac(mask):
        k = int(mask.sum())
        lo = float(sst.beta.ppf(0.025, k, n - k + 1)) if k > 0 else 0.0
        hi = float(sst.beta.ppf(0.975, k + 1, n - k)) if k < n else 1.0
        return k / n, [lo, hi]

    f1, ci1 = frac(st)
    f2, ci2 = frac(st2)
    rho = np.asarray(out["spectral_radius"], dtype=np.float64)[valid]
    rho2 = np.asarray(out["spectral_radius_2x"], dtype=np.float64)[valid]
    return dict(
        samples=n,
        stable_fraction=f1,
        stable_fraction_ci95=ci1,
        stable_2x_fraction=f2,
        stable_2x_fraction_ci95=ci2,
        sensor_attenuation_db_quantiles=_q(np.asarray(out["min_attenuation_db"])[st]),
        rwa_attenuation_db_quantiles=_q(np.asarray(out["rwa_attenuation_db_min"])[st]),
        base_attenuation_db_quantiles=_q(np.asarray(out["base_attenuation_db_min"])[st]),
        voltage_3sigma_v_quantiles=_q(np.asarray(out["voltage_3sigma_v"])[st]),
        spectral_radius_quantiles=_q(rho, (5, 50, 95)),
        spectral_radius_2x_quantiles=_q(rho2, (5, 50, 95)),
        spectral_radius_min=float(np.min(rho)) if rho.size else None,
    )


# --------------------------------------------------------------------------- study


@dataclasses.dataclass(frozen=True)
class MonteCarloStudy:
    """A robustness study: nominal design, fixed controller and scatter.

    ``plant``: ``"design"`` (:func:`evaluate_design` on the ``n_modes`` design model) or
    ``"evaluation"`` (:func:`evaluate_realistic` with the settings ``loop``; ``nominal``
    then carries the evaluation damping, :func:`jaxplat.plant.evalplant.realistic_design`).

    ``W`` is the (3, 3) disturbance intensity (N^2 s); ``K`` (N, m, p) POF gains at
    period ``tau`` or, on the evaluation plant, any undelayed compensator (``jaxplat run
    montecarlo --from RUN``).  ``Q``, ``R`` are needed only with ``controller="redesign"``.
    """

    nominal: Design
    K: jax.Array
    tau: float
    W: jax.Array
    scatter: Scatter = Scatter()
    seed: int = 0
    filt: object = None  # ShapingFilter of the disturbance (None: white force, intensity W)
    n_modes: int = 6
    eigensolver: str = "full"
    controller: str = "fixed"
    Q: jax.Array | None = None
    R: jax.Array | None = None
    redesign_steps: int = 100
    redesign_lbfgs_steps: int = 50
    plant: str = "design"
    loop: RealisticLoop | None = None

    def sample_fn(self):
        if self.plant == "evaluation":
            if self.controller != "fixed" or self.loop is None:
                raise ConfigError("plant='evaluation' needs controller='fixed' and the RealisticLoop settings (loop)")
            return make_realistic_sample_fn(self.nominal, self.K, self.loop, self.scatter, self.seed)
        if self.plant != "design":
            raise ConfigError(f"plant must be one of {tuple(PLANTS)}, got {self.plant!r}")
        kw = dict(n_modes=self.n_modes, eigensolver=self.eigensolver, controller=self.controller, filt=self.filt)
        if self.controller == "redesign":
            kw.update(Q=self.Q, R=self.R, redesign_steps=self.redesign_steps,
                      redesign_lbfgs_steps=self.redesign_lbfgs_steps)
        return make_sample_fn(self.nominal, self.K, self.tau, self.W, self.scatter, self.seed, **kw)

    def design(self, i: int) -> Design:
        """The design of sample ``i`` (concrete)."""
        return sample_design(self.nominal, sample_key(self.seed, int(i)), self.scatter)


def run_study(study: MonteCarloStudy, n: int, **kw):
    """Run ``n`` samples (keywords: :func:`run_batched`).

    Returns:
        ``(out, stats, timing)``; ``stats`` from :func:`statistics` plus ``devices`` and
        ``throughput_samples_per_s`` (after compilation).
    """
    out, timing = run_batched(study.sample_fn(), n, **kw)
    stats = statistics(out)
    if study.plant == "evaluation":
        stats["realistic"] = realistic_statistics(out)
    stats["devices"] = timing["devices"]
    stats["throughput_samples_per_s"] = n / timing["run_s"] if timing["run_s"] > 0 else None
    return out, stats, timing


def time_simulation_check(study: MonteCarloStudy, samples, seconds: float = 0.5,
                          disturbance_seed: int = 0, transient_s: float = 0.5) -> dict:
    """Time-simulated vs covariance attenuation for a few samples (fixed controller).

    Sample ``i``'s white-noise realisation uses the key
    ``fold_in(fold_in(PRNGKey(disturbance_seed), i), 1)``; ``seconds`` of simulation
    after ``transient_s`` (0.5 s: the open loop's slowest mode, 46 Hz at 1.8 % damping,
    decays at 8.4 1/s, so its variance transient is down to e^-8 by then).  Returns per-sample attenuations (dB) and the largest
    difference; with 0.5 s it is a statistical check (a few tenths of a dB).
    """
    K = jnp.asarray(study.K)
    N = K.shape[0]
    tau = float(study.tau)
    n_per = int(round(seconds / tau))
    n_skip = int(round(transient_s / tau))
    nsteps = (n_per + n_skip) * N
    delta = tau / N
    W = jnp.asarray(study.W)

    @jax.jit
    def one(i):
        d = sample_design(study.nominal, sample_key(study.seed, i), study.scatter)
        plant = projected_plant(d, study.n_modes, study.eigensolver).plant
        if study.filt is not None:  # the filter's white input xi drives the augmented plant
            plant = shaped_plant(plant, study.filt)
        key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(disturbance_seed), i), 1)
        w = band_limited_white_noise(key, nsteps, delta, jnp.diag(W))
        ro = simulate_pof(plant, jnp.zeros_like(K), tau, w, store_states=False).y[n_skip * N:]
        rc = simulate_pof(plant, K, tau, w, store_states=False).y[n_skip * N:]
        sim = attenuation_db(jnp.sqrt(jnp.mean(ro**2, 0)), jnp.sqrt(jnp.mean(rc**2, 0)))
        cov = attenuation_db(steady_state_covariance(plant, jnp.zeros_like(K), tau, W).sensor_rms,
                             steady_state_covariance(plant, K, tau, W).sensor_rms)
        return sim, cov

    rows = []
    for i in samples:
        s, c = one(jnp.int32(i))
        rows.append(dict(sample=int(i), simulated_db=np.asarray(s).tolist(), covariance_db=np.asarray(c).tolist()))
    diffs = [abs(a - b) for r in rows for a, b in zip(r["simulated_db"], r["covariance_db"], strict=True)]
    return dict(seconds=seconds, transient_s=transient_s, disturbance_seed=disturbance_seed, samples=rows,
                max_abs_difference_db=float(max(diffs)) if diffs else None)
