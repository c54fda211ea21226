"""jaxplat: differentiable design optimisation of piezoelectric micro-vibration control platforms.

The package in layers (``LAYERS``): a module imports only its own layer and the layers
before it (``tests/test_structure.py`` checks it; docs/index.md has the module map).

The layers, lowest first (docs/module_map.py writes this block)::

    foundation  errors; kernels/ (linalg, numerics, subspace); runtime/ (batching, cache,
                distributed, process, provenance, xla)
                -- every exception; numerical kernels; process and execution runtime
    design      design
                -- the Design PyTree and the paper's design (Tables 1-2)
    structure   structure/ (clearance, constraints, frame, modal, piezo, validity)
                -- the finite-element structure: beams, constraints, modes, piezo maps (Eq.
                   1-38)
    plant       plant/ (disturbance, evalplant, scatter, statespace)
                -- plants of a structure: state space, evaluation plant, disturbances, scatter
                   (Eq. 39-47)
    control     control/ (compensator, controllers, design_loops, loop, lqr, pof, response,
                riccati, sampling, sampling_rule, structured, synthesis)
                -- sampling, compensators, controllers and the closed loop (Eq. 48-55)
    analyses    paper; realistic; montecarlo; rwa
                -- the paper's problem, the realistic loop, Monte Carlo, wheel sweeps
    optim       optim/ (baseline, gradcheck, model, params, problem, robust, robust_check,
                solver)
                -- joint optimisation of shape, layout and controller (nominal and robust)
    files       io/ (apdl, arrays, atomic, design_json, files, model_json, opensees, runfiles);
                plot/ (base, studies)
                -- file formats and figures (outside the numerical core)
    app         app/ (cli, config, interrupts, runcmd, rundir, schema, studies); __main__
                -- the command line, configurations, run directories and studies

The numerical core (every layer before ``io``) imports none of ``io``, ``plot`` or ``app``.  Names
below are imported on first use, so ``import jaxplat`` is cheap.

Every module imports at its layered path only (``jaxplat.control.loop``,
``jaxplat.structure.frame``, ``jaxplat.app.cli``, ...): the flat paths from before the
layered packages were removed, with no alias.

The library never switches float64 on; do it at your entry point::

    import jax
    jax.config.update("jax_enable_x64", True)
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: The layers of the package, lowest first: ``(name, what, packages and modules)``.  A
#: module imports only modules of its own layer or of a layer before it
#: (tests/test_structure.py); docs/module_map.py renders the module map from this table.
LAYERS = (
    ("foundation", "every exception; numerical kernels; process and execution runtime",
     ("errors", "kernels", "runtime")),
    ("design", "the Design PyTree and the paper's design (Tables 1-2)", ("design",)),
    ("structure", "the finite-element structure: beams, constraints, modes, piezo maps (Eq. 1-38)",
     ("structure",)),
    ("plant", "plants of a structure: state space, evaluation plant, disturbances, scatter (Eq. 39-47)",
     ("plant",)),
    ("control", "sampling, compensators, controllers and the closed loop (Eq. 48-55)", ("control",)),
    ("analyses", "the paper's problem, the realistic loop, Monte Carlo, wheel sweeps",
     ("paper", "realistic", "montecarlo", "rwa")),
    ("optim", "joint optimisation of shape, layout and controller (nominal and robust)", ("optim",)),
    ("files", "file formats and figures (outside the numerical core)", ("io", "plot")),
    ("app", "the command line, configurations, run directories and studies", ("app", "__main__")),
)

_EXPORTS = {
    "design": ("PIEZO_BEAMS", "PZT", "RWA", "Aluminium", "Damping", "Design", "Geometry", "PiezoLayout",
               "Sections", "paper_design", "validate_design"),
    "errors": ("ConfigError", "DesignError", "SamplingError"),
    "kernels.linalg": ("dlyap", "clyap", "LyapunovInputError", "generalized_eigh", "generalized_eigh_lowest",
                       "spectral_radius", "sym_eigh"),
    "structure.frame": ("assemble", "element_matrices", "node_coordinates"),
    "structure.constraints": ("constrained_matrices", "fe_model"),
    "structure.modal": ("Modes", "classify_modes", "frequencies_hz", "modes"),
    "structure.piezo": ("actuator_matrix", "sensor_matrix"),
    "plant.statespace": ("Plant", "ReducedModel", "modal_plant", "reduced_plant", "projected_plant"),
    "plant.disturbance": ("HarmonicWheel", "band_limited_white_noise", "imbalance_wheel", "ithaco_e_wheel",
                          "wheel_disturbance", "white_noise_intensity"),
    "control.sampling": ("SampledSystem", "sample", "zoh"),
    "control.sampling_rule": ("check_sampling", "choose_tau_N", "controllability_index", "resolve_sampling"),
    "control.pof": ("POFResult", "best_dvf_gain", "closed_loop", "design_pof", "dlqr", "pof_cost",
                    "state_feedback_lqr"),
    "control.response": ("attenuation_db", "frf", "h2_norm", "h2_norm_discrete", "pof_frf", "simulate_pof",
                         "steady_state_covariance"),
    "io": ("to_control",),
}
_WHERE = {name: mod for mod, names in _EXPORTS.items() for name in names}

__all__ = sorted(_WHERE)


def __getattr__(name):
    mod = _WHERE.get(name)
    if mod is None:
        raise AttributeError(f"module 'jaxplat' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{mod}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_WHERE))
