"""jaxplat: differentiable design optimisation of piezoelectric micro-vibration control platforms.

The numerical core, one module per stage (docs/index.md has the full layout)::

    design      Design PyTree, paper_design()          (Tables 1-2)
    frame       12-DOF beams, laminated piezo beams    (Eq. 1-20)
    constraints supports, rigid links, RWA mass        (Sec. 3.1.1)
    modal       degenerate-safe modes                  (Sec. 4.1, Table 3)
    piezo       actuator / sensor maps                 (Eq. 22-38)
    statespace  the one reduced-plant builder          (Eq. 39-47)
    discrete    ZOH, tau/Delta systems, lifting        (Eq. 48-54)
    pof         periodic output feedback design        (Eq. 55)
    disturbance white noise, reaction-wheel harmonics
    response    simulation, covariance, FRF, H2
    paper       the paper's problem and controllers
    optim       joint shape / layout / gain optimisation
    scatter, montecarlo, batching   robustness studies
    rwa         wheel-speed sweeps

``jaxplat.studies`` (what ``jaxplat run`` runs), ``jaxplat.io`` (files) and
``jaxplat.plot`` (figures) sit on top; the core imports none of them.  Names below are
imported on first use, so ``import jaxplat`` is cheap.

The library never switches float64 on; do it at your entry point::

    import jax
    jax.config.update("jax_enable_x64", True)
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "constraints": ("constrained_matrices", "fe_model"),
    "design": ("PIEZO_BEAMS", "PZT", "RWA", "Aluminium", "Damping", "Design", "Geometry", "PiezoLayout",
               "Sections", "paper_design", "validate_design"),
    "discrete": ("SampledSystem", "check_sampling", "choose_tau_N", "controllability_index", "sample", "zoh",
                 "resolve_sampling"),
    "disturbance": ("HarmonicWheel", "band_limited_white_noise", "imbalance_wheel", "ithaco_e_wheel",
                    "wheel_disturbance", "white_noise_intensity"),
    "errors": ("ConfigError", "DesignError", "SamplingError"),
    "frame": ("assemble", "element_matrices", "node_coordinates"),
    "linalg": ("dlyap", "clyap", "LyapunovInputError", "generalized_eigh", "generalized_eigh_lowest",
               "spectral_radius", "sym_eigh"),
    "modal": ("Modes", "classify_modes", "frequencies_hz", "modes"),
    "piezo": ("actuator_matrix", "sensor_matrix"),
    "pof": ("POFResult", "best_dvf_gain", "closed_loop", "design_pof", "dlqr", "pof_cost", "state_feedback_lqr"),
    "response": ("attenuation_db", "frf", "h2_norm", "h2_norm_discrete", "pof_frf", "simulate_pof",
                 "steady_state_covariance"),
    "statespace": ("Plant", "ReducedModel", "modal_plant", "reduced_plant", "projected_plant"),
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
