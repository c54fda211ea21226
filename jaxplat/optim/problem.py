"""The optimisation problem: constraint levels, the fixed problem data, objective and constraints.

Everything numerical here is a pure JAX function of the design, the gains, the
:class:`Problem` (a PyTree) and the constraint levels :class:`Limits`, so the whole
optimisation is jit-compiled and can be batched over constraint levels (Pareto).

One evaluation::

    Design --projected_plant--> plant (2r states), K, M (102 DOF)
       +--> static solve K q = m n g (launch load) --> deflection, stress
       +--> mass, first natural frequency
    plant, K --steady_state_covariance--> sensor / RWA / base-force RMS, 3-sigma voltages
    closed-loop eigenvalues --> decay rate (spectral radius per second)
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from ..control.pof import closed_loop
from ..control.sampling import sample
from ..control.sampling_rule import resolve_sampling
from ..design import Design, paper_design, static_field
from ..errors import ConfigError
from ..kernels.numerics import decay_rates, ks_max, soft_min
from ..plant.disturbance import ShapingFilter, band_limit_filter, white_noise_intensity
from ..plant.statespace import ReducedModel, reduced_plant
from ..structure.clearance import beam_clearance
from .model import (
    STANDARD_GRAVITY,
    design_model,
    platform_mass,
    shaped_covariance,
    static_response,
    truncate,
)
from .params import Params, design_of, gains_of

__all__ = ["CONSTRAINT_NAMES", "Limits", "OptimisationProblem", "Problem", "design_constraints", "design_part", "control_part", "evaluate", "evaluate_jit",
           "check_limits",
           "constraint_report", "exact_values", "paper_sampling", "make_problem", "launch_load", "decay_rates"]

#: Constraint order in every vector ``g`` (``g <= 0`` is feasible; each normalised by its limit).
CONSTRAINT_NAMES = (
    "actuator_voltage_3sigma",
    "pzt_field",
    "static_deflection",
    "beam_stress",
    "platform_mass",
    "first_frequency",
    "decay_rate",
)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Limits:
    """Constraint levels of both problems (traced leaves, so an optimisation can be batched over them).

    The nominal :class:`Problem` uses the first seven; the robust problem
    (:class:`jaxplat.optim.robust.RobustProblem`) all ten.  A level that is None is no
    constraint of the problem (:func:`design_constraints` leaves it out).

    Attributes:
        voltage: 3-sigma actuator voltage limit, V.
        field: PZT field limit ``V / h_p``, V/m.
        deflection: RWA centroid deflection under the launch load, m.
        stress: allowable von Mises stress of the aluminium beams, Pa.
        mass: platform mass limit, kg.
        f1_min: minimum first natural frequency, Hz.
        decay_min: minimum closed-loop decay rate sigma (1/s): ``rho(A_cl) <= exp(-sigma tau)``.
        pzt_stress: PZT layer stress at launch, Pa (robust problem).
        clearance: beam-to-beam clearance, m (robust problem).
        decay_2x_min: decay rate at ``gain_margin`` x the gains, 1/s (robust problem).
    """

    voltage: jax.Array
    field: jax.Array
    deflection: jax.Array
    stress: jax.Array
    mass: jax.Array
    f1_min: jax.Array
    decay_min: jax.Array
    pzt_stress: jax.Array | None = None
    clearance: jax.Array | None = None
    decay_2x_min: jax.Array | None = None

    def replace(self, **kw) -> Limits:
        return dataclasses.replace(self, **kw)



@runtime_checkable
class OptimisationProblem(Protocol):
    """What the solver (:mod:`jaxplat.optim.solver`) needs of a problem.

    :class:`Problem` (nominal) and :class:`jaxplat.optim.robust.RobustProblem` implement it.

    Attributes:
        base: the design that supplies the leaves that are not design variables.
        constraint_names: names of the entries of ``g``, in order.
    """

    base: Design
    constraint_names: tuple

    def evaluate_params(self, params: Params, limits: Limits) -> tuple:
        """``(J, g, aux)``: objective, normalised constraints (``<= 0`` feasible), raw values."""
        ...

    def at_step(self, count) -> OptimisationProblem:
        """The problem that optimiser step ``count`` sees (a stochastic problem draws fresh samples)."""
        ...


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Problem:
    """The fixed part of an optimisation problem, a PyTree.

    Array leaves (passed to ``jit`` as arguments, so a new problem of the same
    structure does not recompile): ``base``, ``paper``, ``W``, ``filt``, ``ref``,
    ``mass_paper``, ``load``.  Static metadata (hashable, set at construction, never
    traced): ``tau``, ``N``, ``n_modes``, ``stab_orders``, ``objective``, ``ks``,
    ``f_soft``, ``decay_soft``.

    Attributes:
        base: design supplying the fixed leaves (materials, RWA, damping, rwa_height).
        paper: the paper design (reference of every normalisation).
        tau, N: POF sampling (fixed during the optimisation: the paper run's 0.127 ms, 4).
        W: (3, 3) disturbance intensity, N^2 s (1 N RMS over 0-1 kHz per axis).
        filt: the band-limiting shaping filter of the paper run (None: held white noise).
        n_modes: modes of the design model (objective and voltages).
        stab_orders: truncations (numbers of modes) of the design model on which the
            closed loop must meet the decay-rate constraint (robustness to the modes
            left out of the objective's model: spillover).
        objective: "sensors" | "rwa" | "base".
        ref: open-loop RMS of the paper design on the design model: ``sensors`` (8,) V,
            ``rwa`` (3,) m, ``base`` (3,) N.
        mass_paper: platform mass of the paper design, kg.
        load: quasi-static launch force on the RWA, N (mass * load factor * g).
        ks: sharpness of the KS aggregate of normalised constraint values (max over
            actuators, load cases, elements): over-estimates the max by <= ln(n)/ks.
        f_soft: softness (Hz) of the soft minimum over the lowest 6 frequencies.
        decay_soft: softness (1/s) of the soft minimum over closed-loop decay rates.
    """

    base: Design
    paper: Design
    W: jax.Array
    filt: ShapingFilter | None = None
    ref: dict = dataclasses.field(default_factory=dict)
    mass_paper: jax.Array = 0.0
    load: jax.Array = 0.0
    tau: float = static_field(1e-4)
    N: int = static_field(4)
    n_modes: int = static_field(14)
    stab_orders: tuple = static_field((6, 10, 14, 18))
    objective: str = static_field("rwa")
    ks: float = static_field(100.0)
    f_soft: float = static_field(0.5)
    decay_soft: float = static_field(0.5)

    constraint_names = CONSTRAINT_NAMES

    def evaluate_params(self, params: Params, limits: Limits):
        """``(J, g, aux)`` of :func:`evaluate` at the design and gains of ``params``."""
        return evaluate(design_of(params, self.base), gains_of(params), self, limits)

    def at_step(self, count) -> Problem:
        """The same problem at every step (deterministic)."""
        return self


def design_constraints(design: Design, load, model, limits: Limits, *, ks: float, f_soft: float):
    """The design-only constraints of both problems: launch load, mass, first frequency, clearance.

    The one implementation for :class:`Problem` and :class:`jaxplat.optim.robust.RobustProblem`.

    Args:
        design: the platform.  load: quasi-static launch force on the RWA, N.
        model: its :class:`~jaxplat.plant.statespace.ReducedModel` (``fe``, ``omega2``).
        limits: :class:`Limits`; ``pzt_stress`` / ``clearance`` None leave those out.
        ks: KS sharpness of the maxima over elements and load cases.
        f_soft: softness (Hz) of the soft minimum over the lowest 6 frequencies.

    Returns:
        ``(g, aux)``: ``g`` maps constraint names (``static_deflection``, ``beam_stress``,
        ``pzt_layer_stress``, ``platform_mass``, ``first_frequency``, ``beam_clearance``)
        to normalised values (``<= 0`` feasible); ``aux`` the raw values (SI): ``deflection``,
        ``displacement``, ``stress``, ``pzt_stress``, ``mass``, ``f_hz``, ``f1_soft``, ``clearance``.
    """
    st = static_response(design, load, model)
    mass = platform_mass(design, model.fe.data)
    f_hz = jnp.sqrt(jnp.maximum(model.omega2[:6], 0.0)) / (2 * jnp.pi)
    f1 = soft_min(f_hz, f_soft)
    g = dict(static_deflection=ks_max(st["deflection"] / limits.deflection, ks) - 1.0,
             beam_stress=ks_max(st["stress"] / limits.stress, ks) - 1.0)
    if limits.pzt_stress is not None:
        g["pzt_layer_stress"] = ks_max(st["pzt_stress"] / limits.pzt_stress, ks) - 1.0
    g.update(platform_mass=mass / limits.mass - 1.0, first_frequency=1.0 - f1 / limits.f1_min)
    aux = dict(deflection=st["deflection"], displacement=st["displacement"], stress=st["stress"],
               pzt_stress=st["pzt_stress"], mass=mass, f_hz=f_hz, f1_soft=f1)
    if limits.clearance is not None:
        aux["clearance"] = beam_clearance(design)
        g["beam_clearance"] = 1.0 - aux["clearance"] / limits.clearance
    return g, aux


def design_part(design: Design, prob: Problem, limits: Limits):
    """The design-only part of :func:`evaluate`: model and :func:`design_constraints`.

    Returns:
        ``(model, g_design, aux)`` with ``g_design`` the normalised
        ``static_deflection, beam_stress, platform_mass, first_frequency`` constraints.
    """
    model = design_model(design, max(prob.n_modes, *prob.stab_orders))
    g, aux = design_constraints(design, prob.load, model, limits, ks=prob.ks, f_soft=prob.f_soft)
    names = ("static_deflection", "beam_stress", "platform_mass", "first_frequency")
    return model, jnp.stack([g[k] for k in names]), aux


def control_part(model: ReducedModel, design: Design, K, prob: Problem, limits: Limits):
    """The closed-loop part of :func:`evaluate` on a given model.

    Returns:
        ``(J, g_control, aux)`` with ``g_control`` the normalised
        ``actuator_voltage_3sigma, pzt_field, decay_rate`` constraints.
    """
    plant, cz_rwa, cz_base = truncate(model, prob.n_modes)
    cz = cz_rwa if prob.objective == "rwa" else cz_base if prob.objective == "base" else \
        jnp.concatenate([cz_rwa, cz_base], axis=0)
    cov = shaped_covariance(plant, K, prob.tau, prob.W, cz, prob.filt)
    if prob.objective == "sensors":
        ratio = cov.sensor_rms / prob.ref["sensors"]
    elif prob.objective == "rwa":
        ratio = cov.output_rms / prob.ref["rwa"]
    else:
        ratio = cov.output_rms / prob.ref["base"]
    J = jnp.mean(ratio**2)
    hp = design.piezo.thickness
    v3 = cov.actuator_peak
    # 3 sigma on every sub-interval (N, m): the KS over both keeps the derivative when
    # sub-intervals tie (equal gains, e.g. the direct-velocity-feedback start), where the
    # max over sub-intervals inside actuator_peak has a kink
    v3_l = 3.0 * cov.actuator_rms_per_sub
    ks = prob.ks
    g_v = ks_max(v3_l / limits.voltage, ks) - 1.0
    g_e = ks_max(v3_l / hp[None, :] / limits.field, ks) - 1.0
    sig_list = []
    for r in prob.stab_orders:
        p_r = truncate(model, r)[0]
        sys = sample(p_r, prob.tau, prob.N)
        sig_list.append(decay_rates(closed_loop(sys, K, p_r.C), prob.tau))
    sigma = jnp.concatenate(sig_list)
    sig_soft = soft_min(sigma, prob.decay_soft)
    g_r = 1.0 - sig_soft / limits.decay_min
    aux = dict(sensor_rms=cov.sensor_rms, output_rms=cov.output_rms, actuator_peak=v3,
               actuator_rms=cov.actuator_rms, field=v3 / hp, decay=sigma, decay_soft=sig_soft,
               decay_by_order=jnp.stack([jnp.min(x) for x in sig_list]),
               stable=cov.stable, spectral_radius=cov.spectral_radius)
    return J, jnp.stack([g_v, g_e, g_r]), aux


def evaluate(design: Design, K, prob: Problem, limits: Limits):
    """Objective, normalised constraints and the physical quantities behind them.

    Returns:
        ``(J, g, aux)``: ``J`` the objective, the mean over the chosen outputs of
        ``(closed-loop RMS / paper design's open-loop RMS)^2`` (``inf`` if the loop is
        unstable); ``g`` (7,) normalised smooth constraints in :data:`CONSTRAINT_NAMES`
        order, feasible when ``<= 0``; ``aux`` a dict of raw values (RMS, voltages,
        stresses, ... in SI units) for reporting.
    """
    model, gd, aux_d = design_part(design, prob, limits)
    J, gc, aux_c = control_part(model, design, K, prob, limits)
    g = jnp.stack([gc[0], gc[1], gd[0], gd[1], gd[2], gd[3], gc[2]])
    return J, g, {**aux_d, **aux_c}


#: :func:`evaluate` jit-compiled (the :class:`Problem` is a PyTree argument: only its
#: static metadata keys the compilation cache).
evaluate_jit = jax.jit(evaluate)


def exact_values(aux) -> dict:
    """Exact (non-smoothed) values of the constraint quantities, NumPy."""
    a = {k: np.asarray(v) for k, v in aux.items()}
    return dict(
        actuator_voltage_3sigma=float(np.max(a["actuator_peak"])),
        pzt_field=float(np.max(a["field"])),
        static_deflection=float(np.max(a["deflection"])),
        beam_stress=float(np.max(a["stress"])),
        platform_mass=float(a["mass"]),
        first_frequency=float(np.min(a["f_hz"])),
        decay_rate=float(np.min(a["decay"])),
    )


def constraint_report(aux, limits: Limits, tau: float, pzt_stress_limit: float | None = None,
                      orders=None) -> dict:
    """``name -> {value, limit, unit, satisfied, kind}`` from the exact (not smoothed) values.

    ``decay_rate`` is also given as the equivalent spectral radius per tau (and, with
    ``orders`` = ``Problem.stab_orders``, per truncation of the design model).
    """
    ex = exact_values(aux)
    fields = ("voltage", "field", "deflection", "stress", "mass", "f1_min", "decay_min")
    lim = {k: float(np.asarray(getattr(limits, f))) for k, f in zip(CONSTRAINT_NAMES, fields, strict=True)}
    units = dict(actuator_voltage_3sigma="V", pzt_field="V/m", static_deflection="m", beam_stress="Pa",
                 platform_mass="kg", first_frequency="Hz", decay_rate="1/s")
    lower = {"first_frequency", "decay_rate"}
    out = {}
    for k in CONSTRAINT_NAMES:
        v, L_ = ex[k], lim[k]
        sat = bool(v >= L_) if k in lower else bool(v <= L_)
        out[k] = dict(value=v, limit=L_, unit=units[k], kind="min" if k in lower else "max",
                      satisfied=sat, enforced=True)
    rho = float(np.max(np.exp(-np.asarray(aux["decay"]) * tau)))
    out["decay_rate"]["spectral_radius"] = rho
    if "decay_by_order" in aux and orders is not None:
        out["decay_rate"]["by_truncation"] = {str(r): float(v) for r, v in
                                              zip(orders, np.asarray(aux["decay_by_order"]), strict=True)}
    out["decay_rate"]["spectral_radius_limit"] = float(np.exp(-lim["decay_rate"] * tau))
    out["closed_loop_stable"] = dict(value=float(np.asarray(aux["spectral_radius"])), limit=1.0, unit="",
                                     kind="max", satisfied=bool(np.asarray(aux["stable"])), enforced=True)
    if pzt_stress_limit is not None:
        v = float(np.max(np.asarray(aux["pzt_stress"])))
        out["pzt_layer_stress"] = dict(value=v, limit=float(pzt_stress_limit), unit="Pa", kind="max",
                                       satisfied=bool(v <= pzt_stress_limit), enforced=False)
    return out


# ----------------------------------------------------------------------------- set-up
@functools.partial(jax.jit, static_argnums=(1, 2, 3))
def _open_loop_reference(paper: Design, n_modes: int, tau: float, N: int, W, filt):
    model = design_model(paper, n_modes)
    K0 = jnp.zeros((N, model.plant.n_inputs, model.plant.n_outputs), dtype=model.plant.A.dtype)
    cz = jnp.concatenate([model.Cz_rwa[:3], model.Cz_base], axis=0)
    cov = shaped_covariance(model.plant, K0, tau, W, cz, filt)
    return cov.sensor_rms, cov.output_rms[:3], cov.output_rms[3:], platform_mass(paper, model.fe.data)


def paper_sampling(paper: Design, *, tau="auto", N="auto", n_modes: int = 6, samples_per_period: float = 40.0,
                   rms: float = 1.0, f_max: float = 1000.0):
    """``(tau, N, W)`` of the paper run for ``paper``: :func:`jaxplat.control.sampling_rule.resolve_sampling`
    on its ``n_modes`` reduced plant, and the disturbance intensity (3, 3) of ``rms`` N RMS
    white noise over ``f_max`` Hz per axis."""
    red = reduced_plant(paper, n_modes=n_modes)
    tau, N = resolve_sampling(red.plant, tau, N, samples_per_period)
    dt = paper.geometry.radius.dtype
    W = np.eye(3) * float(white_noise_intensity(rms, f_max))
    return tau, N, jnp.asarray(W, dtype=dt)


def check_limits(**limits) -> None:
    """Every limit must be a finite number > 0: each normalised constraint divides by its
    limit (``1 - f1 / f1_min``, ``v / voltage_limit - 1``, ...), so 0 would give an infinite
    constraint that freezes the optimiser.  (A limit cannot be "turned off" by 0; a small
    lower bound, or a large upper one, relaxes it.)

    Raises:
        ConfigError: naming the first bad limit and its value.
    """
    for name, v in limits.items():
        try:
            ok = bool(np.all(np.isfinite(v)) and np.all(np.asarray(v, dtype=np.float64) > 0))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ConfigError(f"{name} = {v!r}: must be a finite number > 0 (the constraint is normalised by it)")


def launch_load(rwa_mass, load_factor: float, lock: bool) -> float:
    """The quasi-static launch force the flexures carry, N: ``rwa_mass * load_factor * g``,
    or 0 with a launch lock (the lock clamps the load board to the base, so the load goes
    through it and the folded beams and their PZT layers see none of it; docs/robust.md,
    "Launch").  The one rule of both problems."""
    return 0.0 if bool(lock) else float(np.asarray(rwa_mass)) * float(load_factor) * STANDARD_GRAVITY


def make_problem(base: Design, *, objective: str, n_modes: int, stability_modes: int, tau, N, sampling_modes: int,
                 samples_per_period: float, rms: float, f_max: float, load_factor: float, launch_lock: bool,
                 voltage_limit: float,
                 field_limit: float, deflection_limit: float, allowable_stress: float, mass_ratio: float,
                 f1_min: float, decay_rate_min: float) -> tuple[Problem, Limits]:
    """Build the :class:`Problem` and the :class:`Limits`.

    Every setting is a required keyword: the defaults live once, in the configuration
    schema (``[optimize]``, ``[controller]``, ``[disturbance]``), and
    ``jaxplat.app.studies.optimize.problem_from_config`` is the one mapping from a
    configuration (``**overrides`` for a variation).

    The sampling is fixed to the paper run's (``tau`` "auto" -> 0.127 ms, ``N`` 4: the rule
    of :func:`jaxplat.control.sampling_rule.resolve_sampling` on the paper design's ``sampling_modes``
    plant), the disturbance to ``rms`` N RMS over ``f_max`` Hz per axis, band-limited by
    the paper run's shaping filter.  Limits in SI units; ``mass_ratio`` multiplies the
    paper design's platform mass; ``load_factor`` (g) the RWA mass, carried by the flexures
    unless ``launch_lock`` (:func:`launch_load`).
    """
    check_limits(voltage_limit=voltage_limit, field_limit=field_limit, deflection_limit=deflection_limit,
                 allowable_stress=allowable_stress, mass_ratio=mass_ratio, f1_min=f1_min,
                 decay_rate_min=decay_rate_min)
    paper = paper_design(base.n_sub, dtype=base.geometry.radius.dtype, beam_theory=base.beam_theory)
    tau, N, W = paper_sampling(paper, tau=tau, N=N, n_modes=sampling_modes,
                               samples_per_period=samples_per_period, rms=rms, f_max=f_max)
    n_modes = int(n_modes)
    filt = band_limit_filter(f_max, q=W.shape[0])  # as paper.PaperProblem
    s_rms, r_rms, b_rms, mass = _open_loop_reference(paper, n_modes, tau, N, W, filt)
    dt = base.geometry.radius.dtype
    a = lambda x: jnp.asarray(x, dtype=dt)  # noqa: E731
    load = launch_load(base.rwa.mass, load_factor, launch_lock)
    n_stab = int(stability_modes)
    orders = tuple(sorted({r for r in range(6, n_stab + 1, 4)} | {n_stab}))
    prob = Problem(base=base, paper=paper, tau=float(tau), N=int(N), W=W, filt=filt, n_modes=n_modes,
                   stab_orders=orders, objective=str(objective),
                   ref=dict(sensors=s_rms, rwa=r_rms, base=b_rms), mass_paper=a(mass), load=a(load))
    limits = Limits(voltage=a(voltage_limit), field=a(field_limit), deflection=a(deflection_limit),
                    stress=a(allowable_stress), mass=a(mass_ratio * float(mass)), f1_min=a(f1_min),
                    decay_min=a(decay_rate_min))
    return prob, limits
