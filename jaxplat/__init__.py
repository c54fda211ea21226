"""jaxplat: differentiable design optimisation of piezoelectric micro-vibration control platforms.

The pipeline, one module per stage (see docs/index.md)::

    design      Design PyTree, paper_design()          (Tables 1-2)
    frame       12-DOF beams, laminated piezo beams    (Eq. 1-20)
    constraints supports, rigid links, RWA mass        (Sec. 3.1.1)
    modal       degenerate-safe modes                  (Sec. 4.1, Table 3)
    piezo       actuator / sensor maps                 (Eq. 22-38)
    statespace  reduced modal plant                    (Eq. 39-47)
    discrete    ZOH, tau/Delta systems, lifting        (Eq. 48-54)
    pof         periodic output feedback design        (Eq. 55)
    disturbance white noise, reaction-wheel harmonics
    response    simulation, covariance, FRF, H2
    pipeline    the paper experiment end to end

The library never switches float64 on; do it at your entry point::

    import jax
    jax.config.update("jax_enable_x64", True)
"""

from .constraints import constrained_matrices
from .design import (
    PIEZO_BEAMS,
    PZT,
    RWA,
    Aluminium,
    Damping,
    Design,
    Geometry,
    PiezoLayout,
    Sections,
    paper_design,
    validate_design,
)
from .discrete import (
    SampledSystem,
    check_sampling,
    choose_tau_N,
    controllability_index,
    sample,
    zoh,
)
from .disturbance import (
    HarmonicWheel,
    band_limited_white_noise,
    imbalance_wheel,
    ithaco_e_wheel,
    wheel_disturbance,
    white_noise_intensity,
)
from .frame import assemble, element_matrices, node_coordinates
from .linalg import dlyap, generalized_eigh, generalized_eigh_lowest, spectral_radius, sym_eigh
from .modal import Modes, classify_modes, frequencies_hz, modes
from .piezo import actuator_matrix, sensor_matrix
from .pof import (
    POFResult,
    best_dvf_gain,
    closed_loop,
    design_pof,
    dlqr,
    pof_cost,
    state_feedback_lqr,
)
from .response import (
    attenuation_db,
    frf,
    h2_norm,
    h2_norm_discrete,
    pof_frf,
    simulate_pof,
    steady_state_covariance,
)
from .statespace import Plant, ReducedModel, modal_plant, reduced_plant

__version__ = "0.1.0"


def to_control(plant):
    """A :class:`control.StateSpace` (inputs ``[u, w]``) of a Plant; needs python-control."""
    from .io import to_control as _tc

    return _tc(plant)


__all__ = [
    "Aluminium", "PZT", "Geometry", "Sections", "PiezoLayout", "RWA", "Damping", "Design",
    "PIEZO_BEAMS", "paper_design", "validate_design",
    "assemble", "element_matrices", "node_coordinates", "constrained_matrices",
    "sym_eigh", "generalized_eigh", "generalized_eigh_lowest", "dlyap", "spectral_radius",
    "Modes", "modes", "frequencies_hz", "classify_modes",
    "actuator_matrix", "sensor_matrix",
    "Plant", "ReducedModel", "modal_plant", "reduced_plant",
    "SampledSystem", "sample", "zoh", "controllability_index", "check_sampling", "choose_tau_N",
    "POFResult", "design_pof", "pof_cost", "closed_loop", "dlqr", "state_feedback_lqr", "best_dvf_gain",
    "white_noise_intensity", "band_limited_white_noise", "HarmonicWheel", "ithaco_e_wheel",
    "imbalance_wheel", "wheel_disturbance",
    "simulate_pof", "steady_state_covariance", "attenuation_db", "frf", "pof_frf", "h2_norm",
    "h2_norm_discrete", "to_control",
]
