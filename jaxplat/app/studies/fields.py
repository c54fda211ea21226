"""The configuration keys of each study's own section, as values.

Plain data (no study code is imported), so that :mod:`jaxplat.app.config` can build the
schema of any experiment kind without importing the studies:
``schema_for(kind) = BASE | FIELDS[kind]``.  Each study module re-exports its entry
as ``FIELDS``.
"""

from __future__ import annotations

from ..schema import Field

# Choice lists of the library (literal here, so that reading a configuration imports no
# numerical code; tests/test_structure.py checks they equal the library's constants).
STRATEGIES = ("map", "vmap", "loop")  # jaxplat.runtime.batching.STRATEGIES
PARETO_BATCHING = ("vmap", "lax_map", "loop")  # jaxplat.optim.PARETO_BATCHING
EIGENSOLVERS = ("full", "subspace")  # jaxplat.plant.statespace.EIGENSOLVERS
#: (default, doc) of every jaxplat.plant.scatter.Scatter field (checked against Scatter too).
SCATTER_DEFAULTS = {
    "aluminium_E": (0.01, "relative (log-normal) sigma of the aluminium E and G"),
    "aluminium_rho": (0.005, "relative sigma of the aluminium density"),
    "pzt_E": (0.05, "relative sigma of the PZT E and G"),
    "pzt_rho": (0.02, "relative sigma of the PZT density"),
    "pzt_d31": (0.10, "relative sigma of d31"),
    "thickness_tol": (5e-5, "aluminium thickness tolerance, each beam (uniform +-)"),
    "width_tol": (5e-5, "beam width tolerance, each beam (uniform +-)"),
    "pzt_thickness_tol": (2.5e-5, "PZT layer thickness tolerance, each pair (uniform +-)"),
    "length_tol": (1e-4, "segment length tolerance, each segment (uniform +-)"),
    "damping": (0.20, "relative sigma of the Rayleigh coefficients (one factor)"),
    "rwa_mass": (0.02, "relative sigma of the RWA mass"),
    "rwa_inertia": (0.05, "relative sigma of each RWA inertia"),
}

__all__ = ["FIELDS", "ALIASES", "PAPER", "OPTIMIZE", "MONTECARLO", "RWA", "CONTROLLERS", "ROBUST"]

#: The paper run has no section of its own (the base sections only).
PAPER: dict[str, Field] = {}

OPTIMIZE: dict[str, Field] = {
    "optimize.mode": Field("choice", "symmetric", choices=("symmetric", "free"),
                           doc="symmetric: one value per beam class shared by the 4 folded beams; "
                               "free: every design entry independent"),
    "optimize.objective": Field("choice", "base", choices=("sensors", "rwa", "base"),
                                doc="closed-loop RMS to minimise: the 8 sensors, the RWA centroid "
                                    "translation, or the force transmitted to the base"),
    "optimize.n_modes": Field("int", 14, lo=1, hi=60,
                              doc="modes of the design model (14 = every mode below 2 kHz of the paper design)"),
    "optimize.stability_modes": Field("int", 18, lo=6, hi=60,
                                      doc="decay-rate constraint on the truncations 6, 10, 14, ... up to this "
                                          "many modes (robustness to spillover)"),
    "optimize.steps": Field("int", 900, lo=0, doc="Adam steps in total (split over the outer iterations)"),
    "optimize.outer": Field("int", 6, lo=1, hi=1000, doc="augmented-Lagrangian outer iterations (each runs at "
                                                          "least one step)"),
    "optimize.learning_rate": Field("float", 0.05, lo=0.0, lo_open=True,
                                    doc="peak Adam learning rate (unconstrained parameters, cosine decay)"),
    "optimize.lbfgs_steps": Field("int", 0, lo=0, doc="L-BFGS polishing steps on the final merit (0: off)"),
    "optimize.mu0": Field("float", 10.0, lo=0.0, lo_open=True, doc="initial penalty of the augmented Lagrangian"),
    "optimize.mu_max": Field("float", 1e4, lo=0.0, lo_open=True, doc="largest penalty"),
    "optimize.field_limit": Field("float", 0.3e6, lo=0.0, lo_open=True, unit="V/m",
                                  doc="PZT field limit V/h_p (0.3 kV/mm reverse-field depoling, unverified)"),
    "optimize.load_factor": Field("float", 20.0, lo=0.0, lo_open=True, unit="g",
                                  doc="quasi-static launch load factor on the RWA mass"),
    "optimize.allowable_stress": Field("float", 276e6, lo=0.0, lo_open=True, unit="Pa",
                                       doc="allowable von Mises stress (2024-T3 yield 345 MPa / 1.25)"),
    "optimize.deflection_limit": Field("float", 1.0e-3, lo=0.0, lo_open=True, unit="m",
                                       doc="RWA centroid deflection limit under the launch load"),
    "optimize.mass_ratio": Field("float", 1.10, lo=0.0, lo_open=True,
                                 doc="platform mass limit as a multiple of the paper design's"),
    "optimize.f1_min": Field("float", 40.0, lo=0.0, lo_open=True, unit="Hz",
                             doc="minimum first natural frequency (> 0: the constraint is 1 - f1 / f1_min; a "
                                 "small value relaxes it)"),
    "optimize.decay_rate_min": Field("float", 5.0, lo=0.0, lo_open=True, unit="1/s",
                                     doc="minimum closed-loop decay rate, rho <= exp(-sigma_min tau) (> 0: the "
                                         "constraint is 1 - sigma / sigma_min)"),
    "optimize.pzt_stress_limit": Field("float", 50e6, lo=0.0, lo_open=True, unit="Pa",
                                       doc="PZT layer stress reported (not enforced) against this limit"),
    "optimize.gradient_check": Field("bool", True, doc="central-difference check of the final gradient"),
    "optimize.progress": Field("bool", True, doc="progress bar on stderr"),
    "optimize.pareto": Field("bool", False, doc="run the Pareto study (attenuation vs voltage and vs mass)"),
    "optimize.pareto_steps": Field("int", 60, lo=1, doc="Adam steps per Pareto point (warm start)"),
    "optimize.pareto_voltages": Field("array", [12.5, 25.0, 50.0, 100.0, 200.0], shape=(5,), lo=0.0,
                                      lo_open=True, unit="V", doc="voltage limits of the Pareto study"),
    "optimize.pareto_mass_ratios": Field("array", [0.7, 0.85, 1.0, 1.1, 1.3], shape=(5,), lo=0.0,
                                         lo_open=True, doc="mass limits (x paper) of the Pareto study"),
    "optimize.pareto_scale_field": Field("bool", True,
                                         doc="voltage Pareto: scale the PZT field limit with the voltage limit"),
    "optimize.pareto_batch": Field("choice", "vmap", choices=PARETO_BATCHING,
                                   doc="how Pareto points are batched (see docs/optimize.md for timings)"),
    "optimize.initial_gain": Field("float", 30.0, lo=0.0, lo_open=True, unit="V/V",
                                   doc="start gains: direct velocity feedback K_l = -g I"),
    "optimize.gain_lr": Field("float", 3.0, lo=0.0, lo_open=True,
                              doc="step of the (normalised) gains relative to the design variables"),
    "optimize.frozen": Field("bool", False, doc="gains-only optimisation (the design is not changed)"),
    "optimize.paper_reference": Field("bool", True,
                                      doc="also evaluate the paper design with its 50 V POF (jaxplat.paper)"),
    "optimize.baseline": Field("bool", False, doc="also run the SciPy finite-difference baseline"),
    "optimize.baseline_seconds": Field("float", 240.0, lo=0.0, lo_open=True, unit="s",
                                       doc="time budget of the SciPy baseline"),
}


def _evaluation_plant_fields(section: str, note: str = "") -> dict[str, Field]:
    """The evaluation plant's keys of a study's section (modal damping, AA filter, delay):
    one definition for the Monte Carlo and the controllers study."""
    return {
        f"{section}.modal_zeta": Field("float", 0.005, lo=0.0, lo_open=True, hi=1.0, hi_open=True,
                                       doc="modal damping ratio of the evaluation plant" + note),
        f"{section}.aa_order": Field("int", 2, lo=0, hi=8, doc="anti-aliasing filter order per sensor (0 = none)"),
        f"{section}.aa_cut_hz": Field("float", 2000.0, lo=0.0, lo_open=True, hi=1e6, unit="Hz",
                                      doc="anti-aliasing filter cut-off"),
        f"{section}.delay_steps": Field("int", 1, lo=0, hi=64, doc="computation delay in fast steps (1 = one Delta)"),
    }


MONTECARLO: dict[str, Field] = {
    "montecarlo.samples": Field("int", 256, lo=1, hi=10_000_000, doc="number of samples (CLI: --samples N)"),
    "montecarlo.from_run": Field("str", "", doc="a finished 'jaxplat run controllers' or 'robust' directory: its design and "
                                               "controller.npz, on its evaluation plant with every mode "
                                               "(CLI: --from RUN; empty: the paper's POF)"),
    "montecarlo.chunk": Field("int", 64, lo=1, hi=65536, doc="samples per device per chunk (memory bound)"),
    "montecarlo.batch_size": Field("int", 1, lo=1, hi=65536, doc="lax.map batch size per device (strategy map)"),
    "montecarlo.strategy": Field("choice", "vmap", choices=STRATEGIES,
                                 doc="batching: lax.map | vmap | loop of jitted calls (docs/batching.md)"),
    "montecarlo.controller": Field("choice", "fixed", choices=("fixed", "redesign"),
                                   doc="nominal POF gains, or re-designed per sample"),
    "montecarlo.eigensolver": Field("choice", "full", choices=EIGENSOLVERS,
                                    doc="full eigh or subspace iteration for the lowest modes"),
    "montecarlo.scale": Field("float", 1.0, lo=0.0, hi=100.0, doc="factor on every sigma/tolerance (0 = nominal)"),
    "montecarlo.sim_samples": Field("int", 2, lo=0, hi=1000, doc="samples re-checked by time simulation"),
    "montecarlo.sim_seconds": Field("float", 8.0, lo=0.0, lo_open=True, hi=600.0, unit="s",
                                    doc="simulated time of that check"),
    "montecarlo.progress": Field("bool", True, doc="progress bar on stderr"),
    "montecarlo.watchdog_s": Field("float", 120.0, lo=0.0, unit="s", doc="warn when a chunk runs longer (0 = off)"),
    "montecarlo.timeout_s": Field("float", 1800.0, lo=0.0, unit="s",
                                  doc="dump tracebacks and exit 124 past this per chunk (0 = off)"),
    "montecarlo.redesign_steps": Field("int", 100, lo=0, hi=100_000, doc="Adam steps of a per-sample re-design"),
    "montecarlo.redesign_lbfgs_steps": Field("int", 50, lo=0, hi=100_000, doc="L-BFGS steps of a re-design"),
    "montecarlo.blas_threads": Field("int", 1, lo=0, hi=1024, doc="OpenBLAS threads during the run (0 = leave)"),
    "montecarlo.plant": Field("choice", "evaluation", choices=("evaluation", "design"),
                              doc="judge the samples on the realistic evaluation plant or on the 6-mode design "
                                  "model (docs/montecarlo.md)"),
    **_evaluation_plant_fields("montecarlo", " (plant = evaluation)"),
    "montecarlo.eval_f_max_hz": Field("float", 8000.0, lo=0.0, lo_open=True, unit="Hz",
                                      doc="evaluation plant: modes below this kept exactly (whole clusters), "
                                          "the others statically corrected"),
}
for _name, (_default, _doc) in SCATTER_DEFAULTS.items():
    MONTECARLO[f"montecarlo.scatter.{_name}"] = Field(
        "float", _default, lo=0.0, unit="m" if _name.endswith("_tol") else "", doc=_doc)

RWA: dict[str, Field] = {
    "rwa.from_run": Field("str", "", doc="a finished 'jaxplat run controllers' or 'robust' directory: sweep its design "
                                        "and controller.npz on its every-mode evaluation plant (CLI: --from RUN; "
                                        "empty: the paper's POF on the design model)"),
    "rwa.rpm_min": Field("float", 0.0, lo=0.0, hi=100_000.0, unit="rpm", doc="lowest wheel speed of the sweep"),
    "rwa.rpm_max": Field("float", 6000.0, lo=0.0, lo_open=True, hi=100_000.0, unit="rpm", doc="highest wheel speed"),
    "rwa.n_rpm": Field("int", 601, lo=2, hi=100_000, doc="speeds in the sweep"),
    "rwa.wheel": Field("choice", "ithaco_e", choices=("ithaco_e", "imbalance", "harmonics"),
                       doc="harmonic table of the Ithaco E-wheel, static/dynamic imbalance only, or your own "
                           "harmonics (rwa.harmonics.*)"),
    "rwa.harmonics.ratio": Field("list", [1.0], lo=0.0, lo_open=True,
                                 doc="harmonic numbers: multiples of the wheel speed (wheel = harmonics)"),
    "rwa.harmonics.radial_force_n": Field("list", [0.0], lo=0.0, unit="N",
                                          doc="radial force amplitude of each harmonic at the reference speed"),
    "rwa.harmonics.axial_force_n": Field("list", [0.0], lo=0.0, unit="N",
                                         doc="axial force amplitude of each harmonic at the reference speed"),
    "rwa.harmonics.radial_torque_nm": Field("list", [0.0], lo=0.0, unit="N m",
                                            doc="radial torque amplitude of each harmonic at the reference speed"),
    "rwa.harmonics.reference_rpm": Field("float", 3000.0, lo=0.0, lo_open=True, hi=100_000.0, unit="rpm",
                                         doc="speed of those amplitudes (they scale with the speed squared)"),
    "rwa.Us_gcm": Field("float", 4.8, lo=0.0, unit="g cm", doc="static imbalance (wheel = imbalance)"),
    "rwa.Ud_gcm2": Field("float", 15.4, lo=0.0, unit="g cm^2", doc="dynamic imbalance (wheel = imbalance)"),
    "rwa.plant": Field("choice", "reduced", choices=("reduced", "full"),
                       doc="evaluate on the 6-mode plant or on every mode below 2 kHz"),
    "rwa.check_rpm": Field("float", 3000.0, lo=0.0, lo_open=True, hi=100_000.0, unit="rpm",
                           doc="speed of the time-simulation check"),
    "rwa.check_seconds": Field("float", 0.1, lo=0.0, hi=60.0, unit="s", doc="simulated time of the check (0 = off)"),
    "rwa.f_max_plot": Field("float", 700.0, lo=0.0, lo_open=True, unit="Hz", doc="waterfall frequency axis"),
    "rwa.blas_threads": Field("int", 1, lo=0, hi=1024, doc="OpenBLAS threads during the run (0 = leave)"),
}
CONTROLLERS: dict[str, Field] = {
    "controllers.layout": Field("choice", "bimorph_differential",
                                choices=("opposite_face", "same_face_split", "bimorph_differential"),
                                doc="transducer layout of the study (docs/realistic_loop.md)"),
    **_evaluation_plant_fields("controllers"),
    "controllers.h2_steps": Field("int", 40, lo=0, hi=100_000, doc="gradient steps of the H2-refined compensator"),
    "controllers.synthesis": Field("bool", True, doc="model-based rows (LQG, robust H2 and its reduced order) and "
                                                     "the full-state LQR bound (docs/synthesis.md)"),
    "controllers.reduced_order": Field("int", 40, lo=1, hi=10_000,
                                       doc="order of the reduced robust H2 compensator (balanced truncation)"),
    "controllers.sensor": Field("choice", "current", choices=("current", "charge"),
                                doc="sensor amplifier: current (the paper's rate signal) or charge (strain signal)"),
    # the structured multi-model synthesis (jaxplat.control.structured; defaults = StructuredSettings')
    "controllers.structured": Field("bool", True, doc="the row 'structured robust': a fixed-order compensator "
                                                      "refined by L-BFGS on a multi-model H2 cost (docs/synthesis.md)"),
    "controllers.structured_order": Field("int", 48, lo=1, hi=10_000,
                                          doc="states of the structured compensator as it runs, its delay included "
                                              "(started from the robust H2 reduced to this minus the register)"),
    "controllers.structured_form": Field("choice", "proper", choices=("proper", "register"),
                                         doc="design variables: proper: every state of the running (strictly "
                                             "proper) compensator free, the delay line included; register: an "
                                             "undelayed compensator before a fixed delay register"),
    "controllers.structured_barrier_decay": Field("float", 8.0, lo=1.5, lo_open=True, unit="1/s",
                                                  doc="decay rate below which the log barrier acts on every "
                                                      "model's loop (the hard floor is 1.5 1/s)"),
    "controllers.structured_smooth_max_p": Field("float", 1.0, lo=1.0, hi=64.0,
                                                 doc="exponent of the smooth worst axis of the cost, "
                                                     "(sum r^p)^(1/p) (1: the sum over the axes)"),
    "controllers.structured_steps": Field("int", 1000, lo=0, hi=100_000, doc="most L-BFGS iterations"),
    "controllers.structured_seconds": Field("float", 900.0, lo=0.0, lo_open=True, unit="s",
                                            doc="wall-time budget of the synthesis (compilation included)"),
    "controllers.structured_modes": Field("int", 0, lo=0, hi=10_000,
                                          doc="modes of the design model (0: every mode; else the most significant "
                                              "by Hankel measure, AA and shaping filter kept); the result is judged "
                                              "on every mode"),
    "controllers.structured_scales": Field("array", [0.5, 0.71, 1.41, 2.0], shape=(4,), lo=0.0, lo_open=True,
                                           doc="off-nominal gain scales of the model set (1x is always in)"),
    "controllers.structured_extra_delay": Field("int", 1, lo=0, hi=64,
                                                doc="extra fast steps of delay of the delay model (0 = none)"),
    "controllers.structured_model_weight": Field("float", 0.03, lo=0.0,
                                                 doc="weight of each off-nominal model's normalised H2 cost"),
    "controllers.structured_platforms": Field("int", 0, lo=0, hi=64,
                                              doc="scattered platforms (montecarlo.scatter defaults) added to the "
                                                  "model set, each at every scale and the extra delay"),
    "controllers.structured_seed": Field("int", 7, lo=0, doc="seed of those platforms"),
    "controllers.charge_gain": Field("float", 1.0e6, lo=0.0, lo_open=True, unit="V/C",
                                     doc="charge-amplifier gain 1 / C_f (sensor = charge)"),
}

def _f(default, doc, unit="", lo=0.0, lo_open=True, hi=None):
    return Field("float", default, lo=lo, lo_open=lo_open, hi=hi, unit=unit, doc=doc)


ROBUST: dict[str, Field] = {
    "robust.layout": Field("choice", "bimorph_differential",
                           choices=("opposite_face", "same_face_split", "bimorph_differential"),
                           doc="transducer layout (its electrode split fraction is a design variable)"),
    "robust.modal_zeta": _f(0.005, "modal damping ratio of the realistic plant", hi=1.0),
    "robust.aa_order": Field("int", 2, lo=0, hi=8, doc="anti-aliasing filter order per sensor (0 = none)"),
    "robust.aa_cut_hz": _f(2000.0, "anti-aliasing filter cut-off", "Hz", hi=1e6),
    "robust.delay_steps": Field("int", 1, lo=0, hi=64, doc="computation delay in fast steps"),
    "robust.sensor": Field("choice", "current", choices=("current", "charge"),
                           doc="sensor amplifier: current (the paper's rate signal) or charge (strain signal)"),
    "robust.charge_gain": _f(1.0e6, "charge-amplifier gain 1 / C_f (sensor = charge)", "V/C"),
    "robust.f_obj_hz": _f(8000.0, "modes kept exactly in the objective's plant (the rest: static correction)",
                          "Hz", hi=1e7),
    "robust.samples": Field("int", 16, lo=1, hi=4096, doc="Monte Carlo samples per optimiser step (resampled)"),
    "robust.risk": Field("choice", "cvar", choices=("cvar", "mean"), doc="statistic of the objective over samples"),
    "robust.alpha": Field("float", 0.9, lo=0.0, hi=1.0, hi_open=True, doc="CVaR level (mean of the worst 1 - alpha)"),
    "robust.objective": Field("choice", "base", choices=("base", "rwa"),
                              doc="closed-loop RMS to minimise: force into the base or RWA translation"),
    "robust.mode": Field("choice", "symmetric", choices=("symmetric", "free"), doc="as optimize.mode"),
    "robust.groups": Field("choice", "pairs", choices=("pairs", "each"),
                           doc="PPF parameters per group: pairs 1-4 / 5-8, or every channel"),
    "robust.controller": Field("choice", "ppf", choices=("ppf", "h2"),
                               doc="controller optimised with the platform: the PPF bank, or the H2/LQG "
                                   "synthesis of the nominal platform (its weights are design variables)"),
    "robust.h2_r": _f(3e-3, "initial H2 voltage weight (controller = h2)", "1/V^2"),
    "robust.h2_noise": _f(3.0, "initial H2 sensor noise / open-loop sensor RMS (controller = h2)"),
    "robust.h2_input_noise": _f(3.0, "initial H2 fictitious input noise (controller = h2)", "V^2"),
    "robust.h2_rolloff_hz": _f(250.0, "initial H2 roll-off frequency (controller = h2)", "Hz"),
    "robust.ppf_gain": _f(1.0e4, "initial PPF gain (V per V s)"),
    "robust.ppf_f_hz": _f(200.0, "initial PPF filter frequency", "Hz"),
    "robust.ppf_zeta": _f(0.7, "initial PPF filter damping"),
    "robust.steps": Field("int", 120, lo=0, doc="most Adam steps (split over at most robust.outer subproblems)"),
    "robust.outer": Field("int", 6, lo=1, hi=1000, doc="most augmented-Lagrangian outer iterations"),
    "robust.stop_tol_db": _f(0.1, "stop when a feasible subproblem gains less than this", "dB", lo=0.0,
                             lo_open=False),
    "robust.learning_rate": _f(0.05, "Adam learning rate (unconstrained parameters)"),
    "robust.gain_lr": _f(1.0, "learning-rate factor of the controller parameters"),
    "robust.mu0": _f(10.0, "initial penalty"),
    "robust.mu_max": _f(1e4, "largest penalty"),
    "robust.load_factor": _f(20.0, "quasi-static launch load on the RWA", "g"),
    "robust.field_limit": _f(0.3e6, "PZT field limit", "V/m"),
    "robust.deflection_limit": _f(1.0e-3, "RWA deflection under the launch load", "m"),
    "robust.allowable_stress": _f(276e6, "aluminium von Mises stress at launch", "Pa"),
    "robust.pzt_stress_limit": _f(50e6, "PZT layer stress at launch (enforced)", "Pa"),
    "robust.mass_ratio": _f(1.10, "platform mass limit / the paper design's"),
    "robust.f1_min": _f(40.0, "first natural frequency (> 0: the constraint is 1 - f1 / f1_min)", "Hz"),
    "robust.clearance_min": _f(2e-3, "beam-to-beam clearance (> 0: the constraint is 1 - c / c_min)", "m"),
    "robust.decay_rate_min": _f(0.5, "closed-loop decay rate", "1/s"),
    "robust.decay_rate_2x_min": _f(1.5, "closed-loop decay rate at 2x the gains", "1/s"),
    "robust.full_plant_guard": Field("bool", False,
                                     doc="also constrain the nominal design's decay at 1x and 2x on the plant with "
                                         "every mode (the spill-over guard; slower, see docs/robust.md)"),
    "robust.validation_samples": Field("int", 1024, lo=1, hi=1_000_000,
                                       doc="fresh Monte Carlo samples of the final design (objective's plant)"),
    "robust.full_plant_samples": Field("int", 32, lo=0, hi=1_000_000,
                                       doc="of them, evaluated on the plant with every mode"),
    "robust.convergence_samples": Field("int", 64, lo=1, hi=100_000,
                                        doc="fixed samples of the convergence check (another 25 % of steps)"),
    "robust.convergence_check": Field("bool", True, doc="run the convergence check (false: summary's convergence "
                                                        "and objective_initial/final are null)"),
    "robust.authority_report": Field("bool", True, doc="margins and the LQR bound of the initial and final designs "
                                                       "on every mode (false: summary's authority is null)"),
    "robust.gradient_check": Field("bool", True, doc="finite-difference check of the final gradient"),
    "robust.gradient_check_samples": Field("int", 2, lo=1, hi=64, doc="samples in the gradient check"),
    "robust.pareto": Field("bool", False, doc="Pareto fronts: attenuation vs voltage and vs mass limit"),
    "robust.pareto_voltages": Field("array", [12.5, 25.0, 50.0, 100.0], shape=(4,), lo=0.0, lo_open=True, unit="V",
                                    doc="voltage limits of the Pareto front"),
    "robust.pareto_mass_ratios": Field("array", [0.85, 1.0, 1.1, 1.3], shape=(4,), lo=0.0, lo_open=True,
                                       doc="mass limits of the Pareto front (x the paper design's)"),
    "robust.pareto_steps": Field("int", 20, lo=1, doc="Adam steps per Pareto point (warm start)"),
    "robust.pareto_samples": Field("int", 4, lo=1, hi=1024, doc="samples per step on the Pareto front"),
    "robust.pareto_validation_samples": Field("int", 64, lo=1, hi=100_000, doc="fresh samples per Pareto point"),
    "robust.chunk": Field("int", 64, lo=1, hi=100_000, doc="validation samples per batch"),
    "robust.progress": Field("bool", True, doc="progress bar on stderr"),
}

# the robust study samples the Monte Carlo study's scatter model (same keys, same defaults)
ROBUST.update({k: f for k, f in MONTECARLO.items() if k.startswith("montecarlo.scatter.") or k == "montecarlo.scale"})


#: Each kind's own section (the paper run has none beyond the base sections).
FIELDS: dict[str, dict[str, Field]] = {"paper": PAPER, "optimize": OPTIMIZE, "montecarlo": MONTECARLO, "rwa": RWA,
                                        "controllers": CONTROLLERS, "robust": ROBUST}

#: Old spellings still accepted (kind -> {old key: new key}); docs/getting_started.md lists them.
ALIASES: dict[str, dict[str, str]] = {"optimize": {"optimize.voltage_limit": "controller.voltage_limit"}}


#: Most output samples of one time simulation (``seconds / controller.tau``): the paper run's
#: default is 7.9e3 (1 s at tau = 1.27e-4 s); 1e7 samples (tau = 1e-7 s) ran out of memory.
MAX_SIM_SAMPLES = 1_000_000


def _simulation_check(get, seconds_key: str):
    """A message when an explicit ``controller.tau`` makes the time simulation of
    ``seconds_key`` longer than :data:`MAX_SIM_SAMPLES` (the study checks ``tau = "auto"``)."""
    tau, secs = get("controller.tau"), get(seconds_key)
    if tau == "auto" or not secs:
        return None
    n = secs / tau
    if n > MAX_SIM_SAMPLES:
        return (f"controller.tau = {tau:g} s: the time simulation of {seconds_key} = {secs:g} s would take "
                f"{n:.3g} output samples (at most {MAX_SIM_SAMPLES:.0e}): choose a longer tau or a shorter "
                "simulation")
    return None


def _as_list(v) -> list:
    return list(v) if isinstance(v, (list, tuple)) else [v]


def _rwa_checks(get):
    if get("rwa.rpm_min") >= get("rwa.rpm_max"):
        return f"rwa.rpm_min = {get('rwa.rpm_min'):g} must be below rwa.rpm_max = {get('rwa.rpm_max'):g}"
    if get("rwa.wheel") == "harmonics":
        n = len(_as_list(get("rwa.harmonics.ratio")))
        if n == 0:
            return "rwa.harmonics.ratio = []: give at least one harmonic number"
        amps = {k: _as_list(get(f"rwa.harmonics.{k}")) for k in ("radial_force_n", "axial_force_n", "radial_torque_nm")}
        for k, a in amps.items():
            if len(a) not in (1, n):
                return (f"rwa.harmonics.{k} has {len(a)} entries and rwa.harmonics.ratio {n}: give one amplitude "
                        "per harmonic (or one for all)")
        if not any(x > 0 for a in amps.values() for x in a):
            return ("rwa.wheel = \"harmonics\" with every amplitude zero: the wheel exerts no force; give "
                    "rwa.harmonics.radial_force_n, axial_force_n or radial_torque_nm")
    if get("rwa.wheel") == "imbalance" and get("rwa.Us_gcm") == 0 and get("rwa.Ud_gcm2") == 0:
        return ("rwa.wheel = \"imbalance\" with rwa.Us_gcm = rwa.Ud_gcm2 = 0: the wheel exerts no force, every "
                "attenuation would be 0/0; give an imbalance")
    return _simulation_check(get, "rwa.check_seconds")



def _montecarlo_checks(get):
    return _simulation_check(get, "montecarlo.sim_seconds") if get("montecarlo.sim_samples") else None


#: Checks across keys of one kind: ``check(get) -> message | None`` (``get(key)`` reads a value).
CROSS_CHECKS = {"rwa": _rwa_checks, "paper": lambda get: _simulation_check(get, "disturbance.duration"),
                "montecarlo": _montecarlo_checks}
