"""The robust joint problem: shape, transducer layout and controller, over sampled platforms.

One evaluation of the robust objective (:meth:`RobustProblem.evaluate_params`)::

    Params --to_design--> nominal design --sample_design (S keys, vmap)--> S platforms
    each platform:
        projected_plant (every mode, modal damping, projected form: exact derivatives
            through repeated pairs) --> evaluation plant: the modes below ``f_obj``,
            the static correction of the others, the AA filter per sensor
        --> sample_fast (exact ZOH, exact band-limited noise, fixed squarings)
        --> PPF bank (per channel group: gain, filter frequency, damping) with the
            computation delay --> periodic stationary covariance (loop_response)
        --> base-force (or RWA) RMS / the paper design's open-loop RMS on the same plant
        --> constraints: 3-sigma voltage, PZT field, launch deflection, beam stress,
            PZT layer stress (enforced), mass, first frequency, beam clearance, decay
            rate of the closed loop at 1x and at ``gain_margin`` x the gains
    objective = mean or CVaR_alpha over the S platforms of ``mean((rms / ref)^2)``
    g_c = KS maximum over the S platforms of each normalised constraint
    + with ``full_plant_guard``, the nominal platform's decay rates at 1x and 2x on the
      plant with *every* mode (:func:`full_plant_margins`: the spill-over guard; off by
      default, its two entries of ``g`` are then a constant -1)

The objective's plant carries the truncated modes' static correction into the loop,
also for the rate sensor (through the AA filter, :func:`jaxplat.evalplant.
evaluation_plant_from_model`): without it the collocated quasi-static compliance of the
local beam modes, about half of the PPF's low-frequency loop gain, is missing, and a
design 2x-stable on the objective's plant is not on the plant with every mode.

The samples are drawn from ``fold_in(key, step)`` (:meth:`RobustProblem.at_step`), so
each optimiser step sees fresh platforms.  With ``scatter`` all zero and ``S = 1`` the
objective is the nominal objective on the same plant (tested).  The realistic plant of
the objective keeps the modes below ``f_obj_hz`` (default 16 kHz, above the fast-rate
Nyquist frequency of 15.7 kHz) exactly and the rest through their static correction; the
final design is also judged on the plant with every mode (jaxplat.studies.robust).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..clearance import beam_clearance
from ..compensator import Compensator
from ..controllers import ppf_compensator
from ..design import Design, paper_design
from ..numerics import ks_max, soft_min
from ..realistic import (
    RealisticLoop,
    n_dof,
    realistic_design,
    realistic_loop,
    realistic_margins,
    realistic_response,
)
from ..scatter import Scatter, sample_design
from .model import STANDARD_GRAVITY, platform_mass, static_response
from .params import Params, to_design
from .problem import check_limits

__all__ = ["ROBUST_CONSTRAINTS", "RobustLimits", "RobustProblem", "make_robust_problem", "ppf_theta",
           "controller_of", "sample_evaluate", "robust_evaluate", "full_plant_margins", "cvar", "realistic_design", "n_dof"]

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
    "decay_rate_full",
    "decay_rate_2x_full",
)

#: Reference values of the PPF parametrisation: theta = 0 is g = 1e4, f = 200 Hz, zeta = 0.7
#: (the best structure on the paper geometry, docs/realistic_loop.md).
PPF_REF = (1.0e4, 200.0, 0.7)


def _static(default=None):
    return dataclasses.field(default=default, metadata=dict(static=True))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RobustLimits:
    """Constraint levels of the robust problem (traced leaves: Pareto batches over them).

    Attributes:
        voltage: 3-sigma actuator voltage, V.  field: PZT field, V/m.
        deflection: RWA deflection under the launch load, m.  stress: aluminium von Mises, Pa.
        pzt_stress: PZT layer stress at launch, Pa.  mass: platform mass, kg.
        f1_min: first natural frequency, Hz.  clearance: beam-to-beam clearance, m.
        decay_min: closed-loop decay rate, 1/s.  decay_2x_min: the same at ``gain_margin`` x gains.
    """

    voltage: jax.Array
    field: jax.Array
    deflection: jax.Array
    stress: jax.Array
    pzt_stress: jax.Array
    mass: jax.Array
    f1_min: jax.Array
    clearance: jax.Array
    decay_min: jax.Array
    decay_2x_min: jax.Array

    def replace(self, **kw) -> RobustLimits:
        return dataclasses.replace(self, **kw)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RobustProblem:
    """The fixed data of the robust problem, a PyTree (module docstring).

    Leaves: ``base`` (materials, RWA, damping, layout of every design), ``W`` (3, 3)
    disturbance intensity (N^2 s), ``ref`` (dict of the paper design's open-loop RMS on
    the objective's plant: ``sensors`` (8,), ``rwa`` (3,), ``base`` (3,)), ``load`` (N),
    ``key`` (PRNG key of the samples).  Static: sampling (``tau``, ``N``,
    ``squarings``), the plant (``n_all`` modes computed, ``n_modes`` kept exactly,
    ``aa_order``, ``aa_cut_hz``, ``delay_steps``, ``f_band``), the statistics
    (``samples`` S, ``risk`` "mean" | "cvar", ``alpha``), ``objective`` "base" | "rwa",
    the scatter, the PPF channel groups, the smoothing constants.
    """

    base: Design
    W: jax.Array
    ref: dict
    load: jax.Array
    key: jax.Array
    tau: float = _static(1e-4)
    N: int = _static(4)
    squarings: int = _static(8)
    squarings_full: int = _static(10)
    n_all: int = _static(102)
    n_modes: int = _static(38)
    aa_order: int = _static(2)
    aa_cut_hz: float = _static(2000.0)
    delay_steps: int = _static(1)
    f_band: float = _static(1000.0)
    samples: int = _static(16)
    risk: str = _static("cvar")
    alpha: float = _static(0.9)
    objective: str = _static("base")
    scatter: Scatter = _static(Scatter())
    groups: tuple = _static((0, 0, 0, 0, 1, 1, 1, 1))
    gain_margin: float = _static(2.0)
    full_plant_guard: bool = _static(False)
    f_leak_hz: float = _static(1.0)
    ks: float = _static(100.0)
    f_soft: float = _static(0.5)
    decay_soft: float = _static(0.2)

    constraint_names = ROBUST_CONSTRAINTS

    def at_step(self, count) -> RobustProblem:
        """The problem of optimiser step ``count``: fresh samples, ``fold_in(key, count)``."""
        return dataclasses.replace(self, key=jax.random.fold_in(self.key, count))

    def evaluate_params(self, params: Params, limits: RobustLimits):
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
    """The undelayed PPF bank of ``theta`` (:func:`jaxplat.controllers.ppf_compensator`)."""
    g, f, z = ppf_values(theta, prob.groups)
    return ppf_compensator(g, f, z, prob.tau, prob.N, f_leak_hz=prob.f_leak_hz)


# ----------------------------------------------------------------------------- one platform
def loop_of(prob: RobustProblem) -> RealisticLoop:
    """The :class:`~jaxplat.realistic.RealisticLoop` settings of the problem's plant."""
    return RealisticLoop(W=prob.W, tau=prob.tau, N=prob.N, n_all=prob.n_all, n_modes=prob.n_modes,
                         squarings=prob.squarings, aa_order=prob.aa_order, aa_cut_hz=prob.aa_cut_hz,
                         delay_steps=prob.delay_steps, f_band=prob.f_band, gain_margin=prob.gain_margin)


def sample_evaluate(design: Design, theta, prob: RobustProblem, limits: RobustLimits, with_open: bool = False):
    """Objective term, normalised constraints and raw values of one platform (pure, vmappable).

    Returns:
        ``(J_i, g_i (10,), aux)``; ``J_i = inf`` when the loop is not stable.  With
        ``with_open`` the open-loop RMS of the same plant is in ``aux["open_z_rms"]``.
    """
    rr = realistic_response(design, controller_of(theta, prob), loop_of(prob), with_open=with_open)
    full, ev, res = rr.full, rr.ev, rr.closed
    p = ev.plant.C.shape[0]
    z = res.z_rms
    if prob.objective == "base":
        ratio = z[p + 3:p + 6] / prob.ref["base"]
    elif prob.objective == "rwa":
        ratio = z[p:p + 3] / prob.ref["rwa"]
    else:
        raise ValueError(f"objective must be 'base' or 'rwa', got {prob.objective!r}")
    J = jnp.mean(ratio**2)
    dr1, dr2 = rr.decay, rr.decay_2x
    sig1, sig2 = soft_min(dr1, prob.decay_soft), soft_min(dr2, prob.decay_soft)
    ks = prob.ks
    hp = design.piezo.thickness
    v3 = res.u_peak
    st = static_response(design, prob.load, full)
    mass = platform_mass(design, full.fe.data)
    f_hz = jnp.sqrt(jnp.maximum(full.omega2[:6], 0.0)) / (2 * jnp.pi)
    f1 = soft_min(f_hz, prob.f_soft)
    clr = beam_clearance(design)
    g = jnp.stack([
        ks_max(v3 / limits.voltage, ks) - 1.0,
        ks_max(v3 / hp / limits.field, ks) - 1.0,
        ks_max(st["deflection"] / limits.deflection, ks) - 1.0,
        ks_max(st["stress"] / limits.stress, ks) - 1.0,
        ks_max(st["pzt_stress"] / limits.pzt_stress, ks) - 1.0,
        mass / limits.mass - 1.0,
        1.0 - f1 / limits.f1_min,
        1.0 - clr / limits.clearance,
        1.0 - sig1 / limits.decay_min,
        1.0 - sig2 / limits.decay_2x_min,
    ])
    d1, d2 = jnp.min(dr1), jnp.min(dr2)
    aux = dict(z_rms=z, u_peak=v3, field=v3 / hp, deflection=st["deflection"], stress=jnp.max(st["stress"]),
               pzt_stress=jnp.max(st["pzt_stress"]), mass=mass, f_hz=f_hz, clearance=clr, decay=d1,
               decay_2x=d2, spectral_radius=res.spectral_radius, stable=res.stable,
               spectral_radius_2x=jnp.exp(-d2 * prob.tau))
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


def robust_evaluate(params: Params, prob: RobustProblem, limits: RobustLimits):
    """Robust objective, KS-aggregated constraints and per-sample raw values (module docstring).

    Returns:
        ``(J, g (10,), aux)`` with ``aux`` holding per-sample arrays (leading axis S),
        ``J_samples`` and ``g_samples``.
    """
    design = to_design(params, prob.base)
    if params.frozen:
        # stop_gradient: controller-only optimisation, the design leaves get no update
        design = jax.lax.stop_gradient(design)
    keys = jax.random.split(prob.key, prob.samples)

    def one(k):
        return sample_evaluate(sample_design(design, k, prob.scatter), params.gains, prob, limits)

    Js, gs, aux = jax.vmap(one)(keys)
    J = jnp.mean(Js) if prob.risk == "mean" else cvar(Js, prob.alpha)
    g = jax.vmap(lambda c: ks_max(c, prob.ks), in_axes=1)(gs)
    extra = {"J_samples": Js, "g_samples": gs}
    if prob.full_plant_guard:
        sig_f, sig2_f, dmin = full_plant_margins(design, params.gains, prob)
        g_full = jnp.stack([1.0 - sig_f / limits.decay_min, 1.0 - sig2_f / limits.decay_2x_min])
        extra.update(decay_full=dmin[0], decay_2x_full=dmin[1])
    else:
        # the guard is off: its two entries are constant and inactive (same g layout)
        g_full = -jnp.ones(2, dtype=g.dtype)
    return J, jnp.concatenate([g, g_full]), {**aux, **extra}


def full_plant_margins(design: Design, theta, prob: RobustProblem):
    """Decay rates (1/s) of the nominal design's loop on the plant with *every* mode.

    The samples are judged on the objective's plant (modes below ``f_obj_hz`` exactly,
    the rest statically), which cannot show a spill-over instability of the modes it
    corrects statically; this guard, on the nominal platform only, can: every mode, the
    AA filter and the delay, without the noise (:func:`jaxplat.realistic.realistic_margins`),
    at 1x and ``gain_margin`` x the gains.

    Returns:
        ``(soft-min decay at 1x, soft-min at 2x, exact minima (2,))``.
    """
    lp = dataclasses.replace(loop_of(prob), n_modes=prob.n_all, squarings=prob.squarings_full)
    d1, d2 = realistic_margins(design, controller_of(theta, prob), lp)
    return soft_min(d1, prob.decay_soft), soft_min(d2, prob.decay_soft), jnp.stack([jnp.min(d1), jnp.min(d2)])


# ----------------------------------------------------------------------------- set-up
def make_robust_problem(base: Design, *, tau: float, N: int, W, layout: str = "bimorph_differential",
                        modal_zeta: float = 0.005, f_obj_hz: float = 8000.0, aa_order: int = 2,
                        aa_cut_hz: float = 2000.0, delay_steps: int = 1, f_band: float = 1000.0,
                        samples: int = 16, risk: str = "cvar", alpha: float = 0.9, objective: str = "base",
                        scatter: Scatter | None = None, seed: int = 0, groups=(0, 0, 0, 0, 1, 1, 1, 1),
                        gain_margin: float = 2.0, full_plant_guard: bool = False, load_factor: float = 20.0,
                        voltage_limit: float = 50.0,
                        field_limit: float = 0.3e6, deflection_limit: float = 1.0e-3,
                        allowable_stress: float = 276e6, pzt_stress_limit: float = 50e6, mass_ratio: float = 1.10,
                        f1_min: float = 40.0, clearance_min: float = 2e-3, decay_rate_min: float = 0.5,
                        decay_rate_2x_min: float = 1.5) -> tuple[RobustProblem, RobustLimits]:
    """Build the :class:`RobustProblem` and its :class:`RobustLimits` (concrete set-up).

    ``base`` supplies the non-design leaves; its damping becomes modal (``modal_zeta``)
    and its layout ``layout``.  The objective's plant keeps the modes below ``f_obj_hz``
    of the paper design (rounded up to whole clusters), the squarings are chosen on the
    paper design's plant with two to spare (scatter and shape changes move the highest
    mode), and the reference RMS is the paper design's open loop on that plant, with
    the same layout, damping and loop.  Limits in SI units; ``mass_ratio`` multiplies
    the paper design's platform mass.
    """
    if risk not in ("mean", "cvar"):
        raise ValueError(f"risk must be 'mean' or 'cvar', got {risk!r}")
    if not 0.0 <= alpha < 1.0:
        raise ValueError(f"alpha must be in [0, 1), got {alpha!r}")
    if int(samples) < 1:
        raise ValueError(f"samples must be >= 1, got {samples!r}")
    check_limits(voltage_limit=voltage_limit, field_limit=field_limit, deflection_limit=deflection_limit,
                 allowable_stress=allowable_stress, pzt_stress_limit=pzt_stress_limit, mass_ratio=mass_ratio,
                 f1_min=f1_min, clearance_min=clearance_min, decay_rate_min=decay_rate_min,
                 decay_rate_2x_min=decay_rate_2x_min)
    base = realistic_design(base, modal_zeta, layout)
    dt = base.geometry.radius.dtype
    paper = realistic_design(paper_design(base.n_sub, dtype=dt, beam_theory=base.beam_theory), modal_zeta, layout)
    lp = realistic_loop(paper, tau=tau, N=N, W=W, f_max_hz=f_obj_hz, aa_order=aa_order, aa_cut_hz=aa_cut_hz,
                        delay_steps=delay_steps, f_band=f_band, gain_margin=gain_margin)
    a = lambda x: jnp.asarray(x, dtype=dt)  # noqa: E731
    load = float(np.asarray(base.rwa.mass)) * float(load_factor) * STANDARD_GRAVITY
    prob = RobustProblem(base=base, W=jnp.asarray(W, dtype=dt), ref={}, load=a(load),
                         key=jax.random.PRNGKey(int(seed)), tau=float(tau), N=int(N), squarings=lp.squarings,
                         squarings_full=realistic_loop(paper, tau=tau, N=N, W=W, f_max_hz=np.inf, aa_order=aa_order,
                                                       aa_cut_hz=aa_cut_hz, delay_steps=delay_steps).squarings,
                         n_all=lp.n_all, n_modes=lp.n_modes, aa_order=int(aa_order), aa_cut_hz=float(aa_cut_hz),
                         delay_steps=int(delay_steps), f_band=float(f_band), samples=int(samples), risk=str(risk),
                         alpha=float(alpha), objective=str(objective), scatter=scatter or Scatter(),
                         groups=tuple(int(x) for x in groups), gain_margin=float(gain_margin),
                         full_plant_guard=bool(full_plant_guard))
    # the paper design's open loop on the same plant (the PPF bank at zero gain)
    rr = realistic_response(paper, controller_of(ppf_theta(n_groups=max(prob.groups) + 1, dtype=dt), prob),
                            loop_of(prob), with_open=True)
    z, p = rr.open.z_rms, rr.ev.plant.C.shape[0]
    prob = dataclasses.replace(prob, ref=dict(sensors=z[:p], rwa=z[p:p + 3], base=z[p + 3:p + 6]))
    mass = float(platform_mass(paper))
    limits = RobustLimits(voltage=a(voltage_limit), field=a(field_limit), deflection=a(deflection_limit),
                          stress=a(allowable_stress), pzt_stress=a(pzt_stress_limit), mass=a(mass_ratio * mass),
                          f1_min=a(f1_min), clearance=a(clearance_min), decay_min=a(decay_rate_min),
                          decay_2x_min=a(decay_rate_2x_min))
    return prob, limits
