"""The robust joint problem: shape, transducer layout and controller, over sampled platforms.

One evaluation of the robust objective (:meth:`RobustProblem.evaluate_params`)::

    Params --to_design--> nominal design --sample_design (S keys, vmap)--> S platforms
    each platform:
        projected_plant (every mode, modal damping, projected form: exact derivatives
            through repeated pairs) --> evaluation plant: the modes below ``f_obj``,
            the static correction of the others, the AA filter per sensor
        --> sample_fast (exact ZOH, exact band-limited noise, fixed squarings)
        --> the controller with the computation delay: a PPF bank (per channel group:
            gain, filter frequency, damping) or the H2/LQG compensator synthesised on the
            *nominal* platform's plant from the design-variable weights (one controller
            for every sample, as a flight unit carries) --> periodic stationary
            covariance (loop_response)
        --> base-force (or RWA) RMS / the paper design's open-loop RMS on the same plant
        --> constraints: 3-sigma voltage, PZT field, launch deflection, beam stress,
            PZT layer stress (enforced), mass, first frequency, beam clearance, decay
            rate of the closed loop at 1x, at ``gain_margin`` x and at 0.5x the gains, and
            with one extra fast step of computation delay
    objective = mean or CVaR_alpha over the S platforms of ``mean((rms / ref)^2)``
    g_c = KS maximum over the S platforms of each normalised constraint
    + with ``full_plant_guard``, the nominal platform's decay rates at 1x and 2x on the
      plant with *every* mode (:func:`full_plant_margins`: the spill-over guard; off by
      default, its two entries of ``g`` are then a constant -1)

The objective's plant carries the truncated modes' static correction into the loop,
also for the rate sensor (through the AA filter, :func:`jaxplat.plant.evalplant.
evaluation_plant_from_model`): without it the collocated quasi-static compliance of the
local beam modes, about half of the PPF's low-frequency loop gain, is missing, and a
design 2x-stable on the objective's plant is not on the plant with every mode.

The samples are drawn from ``fold_in(key, step)`` (:meth:`RobustProblem.at_step`), so
each optimiser step sees fresh platforms.  With ``scatter`` all zero and ``S = 1`` the
objective is the nominal objective on the same plant (tested).  The realistic plant of
the objective keeps the modes below ``f_obj_hz`` (``robust.f_obj_hz``, default 8 kHz; the
fast-rate Nyquist frequency of the paper run's sampling is 15.7 kHz) exactly and the rest
through their static correction; the final design is also judged on the plant with every
mode (jaxplat.app.studies.robust).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..control.compensator import Compensator
from ..control.controllers import ppf_compensator
from ..control.synthesis import H2Weights, lqg_compensator
from ..design import Design, paper_design, static_field
from ..errors import ConfigError
from ..kernels.numerics import ks_max, soft_min
from ..plant.evalplant import realistic_design, z_reference, z_slices
from ..plant.scatter import Scatter, sample_design
from ..realistic import (
    RealisticLoop,
    n_dof,
    realistic_loop,
    realistic_margins,
    realistic_plant,
    realistic_response,
    wide_margin_decays,
)
from .model import platform_mass
from .params import Params, design_of
from .problem import Limits, check_limits, design_constraints, launch_load

__all__ = ["ROBUST_CONSTRAINTS", "RobustProblem", "make_robust_problem", "ppf_theta",
           "controller_of", "compensator_of", "h2_theta", "h2_values", "h2_weights", "h2_compensator", "CONTROLLERS",
           "H2_REF", "sample_evaluate", "robust_evaluate", "full_plant_margins", "cvar", "n_dof"]

#: Constraint order of the robust ``g`` vector (``g <= 0`` feasible, normalised by the limit).
ROBUST_CONSTRAINTS = (
    "actuator_voltage_3sigma",
    "pzt_field",
    "static_deflection",
    "beam_stress",
    "pzt_layer_stress",
    "platform_mass",
    "first_frequency",
    "beam_clearance",
    "decay_rate",
    "decay_rate_2x",
    "decay_rate_half",
    "decay_rate_extra_delay",
    "decay_rate_full",
    "decay_rate_2x_full",
)

#: Reference values of the PPF parametrisation: theta = 0 is g = 1e4, f = 200 Hz, zeta = 0.7
#: (the best structure on the paper geometry, docs/realistic_loop.md).
PPF_REF = (1.0e4, 200.0, 0.7)

#: Controllers the robust problem optimises through (``robust.controller``): the PPF bank
#: (its gains, filter frequencies and dampings are design variables) or the H2 synthesis
#: (its weights are design variables; the compensator is the LQG of the nominal platform).
CONTROLLERS = ("ppf", "h2")

#: Reference values of the H2 parametrisation (:func:`h2_theta`): theta = 0 is the robust
#: synthesis family's centre (:data:`jaxplat.control.synthesis.ROBUST_FAMILY`: voltage weight
#: r = 3e-3 per V^2, sensor noise 3x the open-loop RMS, input noise 3 V^2, 250 Hz roll-off).
H2_REF = dict(r=3e-3, noise=3.0, input_noise=3.0, rolloff_hz=250.0)

#: Weights of the base-force and RWA rows in the synthesis (normalised by the paper design's
#: open-loop variances), as in the controllers study's robust H2 rows, and the relative
#: weight of the commanded voltages.  ``r_command = 1`` (the controllers study: 1e-3): with
#: 1e-3 the control Riccati equation is so badly conditioned (the command, one delay step
#: before the applied voltage, almost free) that its solution carries ~1e-8 relative noise
#: and the gradient of the objective through it was 1.8e-4 off the finite differences;
#: with 1 it is 2.7e-6 (measured on the nominal paper design, 3 kHz objective plant).
H2_Z_WEIGHTS = dict(base=1.0, rwa=1.0, r_command=1.0)




@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RobustProblem:
    """The fixed data of the robust problem, a PyTree (module docstring).

    The objective's plant and its sampling are one :class:`~jaxplat.realistic.RealisticLoop`
    (``loop``: ``W`` (3, 3) disturbance intensity, N^2 s, its leaf; ``tau``, ``N``,
    ``squarings``, ``n_all`` modes computed, ``n_modes`` kept exactly, the AA filter,
    ``delay_steps``, ``f_band``, ``gain_margin``, the sensor amplifier), the same
    settings the Monte Carlo study evaluates with.  ``controller`` (static): ``"ppf"``
    (``Params.gains`` are the PPF parameters of :func:`ppf_theta`) or ``"h2"`` (the H2
    weights of :func:`h2_theta`; the compensator is synthesised on the nominal platform at
    every evaluation, :func:`h2_compensator`).

    Leaves: ``base`` (materials, RWA, damping, layout of every design), ``ref`` (dict of
    the paper design's open-loop RMS on the objective's plant: ``sensors`` (8,), ``rwa``
    (3,), ``base`` (3,), ``y`` (8,): the filtered sensor signal), ``load`` (N), ``key`` (PRNG key of the samples), ``loop.W``.
    Static: ``squarings_full`` (the plant with every mode, the spill-over guard), the
    statistics (``samples`` S, ``risk`` "mean" | "cvar", ``alpha``), ``objective``
    "base" | "rwa", the scatter, the PPF channel groups, ``full_plant_guard``, and the
    smoothing constants (library constants, no configuration key).  Built by
    :func:`make_robust_problem`; the settings' defaults are the configuration schema's
    (``jaxplat.app.studies.robust.robust_problem_from_config``).
    """

    base: Design
    ref: dict
    load: jax.Array
    key: jax.Array
    loop: RealisticLoop
    squarings_full: int = static_field()
    samples: int = static_field()
    risk: str = static_field()
    alpha: float = static_field()
    objective: str = static_field()
    scatter: Scatter = static_field()
    groups: tuple = static_field()
    full_plant_guard: bool = static_field()
    controller: str = static_field("ppf")
    f_leak_hz: float = static_field(1.0)
    ks: float = static_field(100.0)
    f_soft: float = static_field(0.5)
    decay_soft: float = static_field(0.2)

    constraint_names = ROBUST_CONSTRAINTS

    def at_step(self, count) -> RobustProblem:
        """The problem of optimiser step ``count``: fresh samples, ``fold_in(key, count)``."""
        return dataclasses.replace(self, key=jax.random.fold_in(self.key, count))

    def evaluate_params(self, params: Params, limits: Limits):
        """``(J, g, aux)`` of :func:`robust_evaluate` (the solver's hook)."""
        return robust_evaluate(params, self, limits)


# ----------------------------------------------------------------------------- controller
def ppf_theta(g=PPF_REF[0], f_hz=PPF_REF[1], zeta=PPF_REF[2], n_groups: int = 2, dtype=jnp.float64):
    """Unconstrained PPF parameters (n_groups, 3): ``log(g / g_ref), log(f / f_ref), log(zeta / zeta_ref)``."""
    ref = np.asarray(PPF_REF, dtype=np.float64)
    v = np.log(np.asarray([g, f_hz, zeta], dtype=np.float64) / ref)
    return jnp.asarray(np.broadcast_to(v, (n_groups, 3)), dtype=dtype)


def ppf_values(theta, groups):
    """Per-channel ``(g, f_hz, zeta)`` (each (8,)) of the PPF parameters ``theta`` (n_groups, 3)."""
    ref = jnp.asarray(PPF_REF, dtype=theta.dtype)
    v = ref * jnp.exp(theta)  # (n_groups, 3)
    idx = np.asarray(groups)
    return v[idx, 0], v[idx, 1], v[idx, 2]


def controller_of(theta, prob: RobustProblem) -> Compensator:
    """The undelayed PPF bank of ``theta`` (:func:`jaxplat.control.controllers.ppf_compensator`)."""
    g, f, z = ppf_values(theta, prob.groups)
    return ppf_compensator(g, f, z, prob.loop.tau, prob.loop.N, f_leak_hz=prob.f_leak_hz)


def h2_theta(r=H2_REF["r"], noise=H2_REF["noise"], input_noise=H2_REF["input_noise"],
             rolloff_hz=H2_REF["rolloff_hz"], dtype=jnp.float64):
    """Unconstrained H2 parameters (4,): the logs of ``r, noise, input_noise, rolloff_hz`` over :data:`H2_REF`."""
    ref = np.asarray([H2_REF[k] for k in ("r", "noise", "input_noise", "rolloff_hz")], dtype=np.float64)
    return jnp.asarray(np.log(np.asarray([r, noise, input_noise, rolloff_hz], dtype=np.float64) / ref), dtype=dtype)


def h2_values(theta) -> dict:
    """``{r, noise, input_noise, rolloff_hz}`` of the H2 parameters ``theta`` (4,)."""
    v = jnp.asarray([H2_REF[k] for k in ("r", "noise", "input_noise", "rolloff_hz")], dtype=theta.dtype)
    v = v * jnp.exp(theta)
    return dict(r=v[0], noise=v[1], input_noise=v[2], rolloff_hz=v[3])


def h2_weights(theta) -> H2Weights:
    """The :class:`~jaxplat.control.synthesis.H2Weights` of ``theta`` (:data:`H2_Z_WEIGHTS` on the outputs)."""
    return H2Weights(**H2_Z_WEIGHTS, sensors=0.0, **h2_values(theta))


def h2_compensator(theta, design: Design, prob: RobustProblem) -> Compensator:
    """The undelayed LQG of ``design``'s objective plant with the weights of ``theta``.

    :func:`jaxplat.control.synthesis.lqg_compensator` on the plant of
    :func:`jaxplat.realistic.realistic_plant` (the loop's modes exactly, the rest
    statically, the AA filter, the band-limited disturbance), with the computation delay
    designed in.  The outputs are normalised, and the sensor noise scaled, by the paper
    design's open loop on the same plant (``prob.ref``): fixed hardware numbers, so the
    synthesis depends on the design only through its plant.  Differentiable in ``design``
    and ``theta`` through the two Riccati solutions (implicit derivatives,
    :mod:`jaxplat.control.riccati`).  One compensator for every platform: a flight unit
    carries one controller, designed on the nominal plant.
    """
    fs = realistic_plant(design, prob.loop).fs
    z_open = jnp.concatenate([prob.ref["sensors"], prob.ref["rwa"], prob.ref["base"]])
    return lqg_compensator(fs, h2_weights(theta), z_open, prob.ref["y"], N=prob.loop.N, delay=prob.loop.delay_steps)


def compensator_of(theta, design: Design, prob: RobustProblem) -> Compensator:
    """The undelayed compensator of the controller parameters ``theta`` for the nominal ``design``.

    ``prob.controller == "ppf"``: :func:`controller_of` (``design`` unused); ``"h2"``:
    :func:`h2_compensator` of the nominal design.
    """
    if prob.controller == "ppf":
        return controller_of(theta, prob)
    if prob.controller == "h2":
        return h2_compensator(theta, design, prob)
    raise ConfigError(f"controller must be one of {CONTROLLERS}, got {prob.controller!r}")


# ----------------------------------------------------------------------------- one platform

def sample_evaluate(design: Design, comp: Compensator, prob: RobustProblem, limits: Limits,
                    with_open: bool = False):
    """Objective term, normalised constraints and raw values of one platform (pure, vmappable).

    Args:
        design: the (scattered) platform.
        comp: the undelayed compensator (:func:`compensator_of` of the nominal design).

    Returns:
        ``(J_i, g_i (12,), aux)``; ``J_i = inf`` when the loop is not stable.  With
        ``with_open`` the open-loop RMS of the same plant is in ``aux["open_z_rms"]``.
    """
    rr = realistic_response(design, comp, prob.loop, with_open=with_open)
    full, ev, res = rr.full, rr.ev, rr.closed
    p = ev.plant.C.shape[0]
    z = res.z_rms
    if prob.objective in ("base", "rwa"):
        ratio = z[getattr(z_slices(p), prob.objective)] / prob.ref[prob.objective]
    else:
        raise ConfigError(f"objective must be 'base' or 'rwa', got {prob.objective!r}")
    J = jnp.mean(ratio**2)
    dr1, dr2 = rr.decay, rr.decay_2x
    dr_half, dr_late = wide_margin_decays(rr.fs, comp, prob.loop)
    sig1, sig2 = soft_min(dr1, prob.decay_soft), soft_min(dr2, prob.decay_soft)
    sig_h, sig_l = soft_min(dr_half, prob.decay_soft), soft_min(dr_late, prob.decay_soft)
    ks = prob.ks
    hp = design.piezo.thickness
    v3 = res.u_peak
    gd, ad = design_constraints(design, prob.load, full, limits, ks=ks, f_soft=prob.f_soft)
    gc = dict(actuator_voltage_3sigma=ks_max(v3 / limits.voltage, ks) - 1.0,
              pzt_field=ks_max(v3 / hp / limits.field, ks) - 1.0,
              decay_rate=1.0 - sig1 / limits.decay_min, decay_rate_2x=1.0 - sig2 / limits.decay_2x_min,
              decay_rate_half=1.0 - sig_h / limits.decay_2x_min, decay_rate_extra_delay=1.0 - sig_l / limits.decay_2x_min)
    g = jnp.stack([{**gd, **gc}[k] for k in ROBUST_CONSTRAINTS[:12]])
    d1, d2 = jnp.min(dr1), jnp.min(dr2)
    aux = dict(z_rms=z, u_peak=v3, field=v3 / hp, deflection=ad["deflection"], stress=jnp.max(ad["stress"]),
               pzt_stress=jnp.max(ad["pzt_stress"]), mass=ad["mass"], f_hz=ad["f_hz"], clearance=ad["clearance"],
               decay=d1, decay_2x=d2, decay_half=jnp.min(dr_half), decay_extra_delay=jnp.min(dr_late),
               spectral_radius=res.spectral_radius, stable=res.stable,
               spectral_radius_2x=jnp.exp(-d2 * prob.loop.tau))
    if with_open:
        aux["open_z_rms"] = rr.open.z_rms
    return J, g, aux


def cvar(x, alpha: float):
    """Conditional value at risk: the mean of the worst ``1 - alpha`` fraction of ``x`` (S,).

    With ``m = (1 - alpha) S`` not an integer, the ``ceil(m)``-th largest value enters
    with weight ``m - floor(m)`` (Rockafellar-Uryasev on the empirical distribution).
    ``alpha = 0`` is the mean.  Differentiable through the sort.
    """
    s = x.shape[0]
    m = max((1.0 - float(alpha)) * s, 1e-12)
    xs = jnp.sort(x)[::-1]
    w = np.clip(m - np.arange(s), 0.0, 1.0)
    return jnp.sum(jnp.asarray(w, dtype=x.dtype) * xs) / m


def robust_evaluate(params: Params, prob: RobustProblem, limits: Limits):
    """Robust objective, KS-aggregated constraints and per-sample raw values (module docstring).

    Returns:
        ``(J, g (14,), aux)`` with ``aux`` holding per-sample arrays (leading axis S),
        ``J_samples`` and ``g_samples``.
    """
    design = design_of(params, prob.base)
    keys = jax.random.split(prob.key, prob.samples)
    comp = compensator_of(params.gains, design, prob)  # one controller, of the nominal platform

    def one(k):
        return sample_evaluate(sample_design(design, k, prob.scatter), comp, prob, limits)

    Js, gs, aux = jax.vmap(one)(keys)
    J = jnp.mean(Js) if prob.risk == "mean" else cvar(Js, prob.alpha)
    g = jax.vmap(lambda c: ks_max(c, prob.ks), in_axes=1)(gs)
    extra = {"J_samples": Js, "g_samples": gs}
    if prob.full_plant_guard:
        sig_f, sig2_f, dmin = full_plant_margins(design, comp, prob)
        g_full = jnp.stack([1.0 - sig_f / limits.decay_min, 1.0 - sig2_f / limits.decay_2x_min])
        extra.update(decay_full=dmin[0], decay_2x_full=dmin[1])
    else:
        # the guard is off: its two entries are constant and inactive (same g layout)
        g_full = -jnp.ones(2, dtype=g.dtype)
    return J, jnp.concatenate([g, g_full]), {**aux, **extra}


def full_plant_margins(design: Design, comp: Compensator, prob: RobustProblem):
    """Decay rates (1/s) of the nominal design's loop on the plant with *every* mode.

    The samples are judged on the objective's plant (modes below ``f_obj_hz`` exactly,
    the rest statically), which cannot show a spill-over instability of the modes it
    corrects statically; this guard, on the nominal platform only, can: every mode, the
    AA filter and the delay, without the noise (:func:`jaxplat.realistic.realistic_margins`),
    at 1x and ``gain_margin`` x the gains.

    Returns:
        ``(soft-min decay at 1x, soft-min at 2x, exact minima (2,))``.
    """
    lp = dataclasses.replace(prob.loop, n_modes=prob.loop.n_all, squarings=prob.squarings_full)
    d1, d2 = realistic_margins(design, comp, lp)
    return soft_min(d1, prob.decay_soft), soft_min(d2, prob.decay_soft), jnp.stack([jnp.min(d1), jnp.min(d2)])


# ----------------------------------------------------------------------------- set-up
def make_robust_problem(base: Design, *, tau: float, N: int, W, layout: str, modal_zeta: float, f_obj_hz: float,
                        aa_order: int, aa_cut_hz: float, delay_steps: int, f_band: float, sensor: str,
                        charge_gain: float, samples: int, risk: str, alpha: float, objective: str,
                        scatter: Scatter, seed: int, groups, full_plant_guard: bool, load_factor: float,
                        launch_lock: bool, voltage_limit: float, field_limit: float, deflection_limit: float, allowable_stress: float,
                        pzt_stress_limit: float, mass_ratio: float, f1_min: float, clearance_min: float,
                        decay_rate_min: float, decay_rate_2x_min: float, controller: str,
                        gain_margin: float = 2.0) -> tuple[RobustProblem, Limits]:
    """Build the :class:`RobustProblem` and its :class:`Limits` (concrete set-up).

    Every setting is a required keyword: their defaults live once, in the configuration
    schema (``[robust]``), and ``jaxplat.app.studies.robust.robust_problem_from_config``
    is the one mapping from a configuration (``**overrides`` for a variation).

    ``base`` supplies the non-design leaves; its damping becomes modal (``modal_zeta``)
    and its layout ``layout``.  The objective's plant (:func:`jaxplat.realistic.realistic_loop`)
    keeps the modes below ``f_obj_hz`` of the paper design (rounded up to whole clusters),
    the squarings are chosen on the paper design's plant with two to spare (scatter and
    shape changes move the highest mode), the sensor amplifier is ``sensor``
    ("current" | "charge", ``charge_gain`` V/C), and the reference RMS is the paper
    design's open loop on that plant, with the same layout, damping and loop.  Limits in
    SI units; ``mass_ratio`` multiplies the paper design's platform mass; the launch load
    (``load_factor`` g on the RWA) is carried by the flexures unless ``launch_lock``
    (:func:`jaxplat.optim.problem.launch_load`).
    """
    if controller not in CONTROLLERS:
        raise ConfigError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
    if risk not in ("mean", "cvar"):
        raise ConfigError(f"risk must be 'mean' or 'cvar', got {risk!r}")
    if not 0.0 <= alpha < 1.0:
        raise ConfigError(f"alpha must be in [0, 1), got {alpha!r}")
    if int(samples) < 1:
        raise ConfigError(f"samples must be >= 1, got {samples!r}")
    check_limits(voltage_limit=voltage_limit, field_limit=field_limit, deflection_limit=deflection_limit,
                 allowable_stress=allowable_stress, pzt_stress_limit=pzt_stress_limit, mass_ratio=mass_ratio,
                 f1_min=f1_min, clearance_min=clearance_min, decay_rate_min=decay_rate_min,
                 decay_rate_2x_min=decay_rate_2x_min)
    base = realistic_design(base, modal_zeta, layout)
    dt = base.geometry.radius.dtype
    paper = realistic_design(paper_design(base.n_sub, dtype=dt, beam_theory=base.beam_theory), modal_zeta, layout)
    plant = dict(tau=tau, N=N, W=jnp.asarray(W, dtype=dt), aa_order=aa_order, aa_cut_hz=aa_cut_hz,
                 delay_steps=delay_steps, f_band=f_band, gain_margin=gain_margin, sensor=sensor,
                 charge_gain=charge_gain)
    loop = realistic_loop(paper, f_max_hz=f_obj_hz, **plant)
    a = lambda x: jnp.asarray(x, dtype=dt)  # noqa: E731
    load = launch_load(base.rwa.mass, load_factor, launch_lock)
    prob = RobustProblem(base=base, ref={}, load=a(load), key=jax.random.PRNGKey(int(seed)), loop=loop,
                         squarings_full=realistic_loop(paper, f_max_hz=np.inf, **plant).squarings,
                         samples=int(samples), risk=str(risk), alpha=float(alpha), objective=str(objective),
                         scatter=scatter, groups=tuple(int(x) for x in groups),
                         full_plant_guard=bool(full_plant_guard), controller=str(controller))
    # the paper design's open loop on the same plant (the PPF bank at zero gain)
    rr = realistic_response(paper, controller_of(ppf_theta(n_groups=max(prob.groups) + 1, dtype=dt), prob),
                            loop, with_open=True)
    # ``y``: the filtered sensor signal's open-loop RMS (the H2 synthesis' sensor-noise scale)
    ref = dict(z_reference(rr.open.z_rms, rr.ev.plant.C.shape[0]), y=rr.open.y_rms)
    prob = dataclasses.replace(prob, ref=ref)
    mass = float(platform_mass(paper))
    limits = Limits(voltage=a(voltage_limit), field=a(field_limit), deflection=a(deflection_limit),
                          stress=a(allowable_stress), pzt_stress=a(pzt_stress_limit), mass=a(mass_ratio * mass),
                          f1_min=a(f1_min), clearance=a(clearance_min), decay_min=a(decay_rate_min),
                          decay_2x_min=a(decay_rate_2x_min))
    return prob, limits
