"""Joint gradient-based design optimisation of the platform (shape, piezo layout, POF gains).

* :mod:`~jaxplat.optim.params` -- the box, the unconstrained :class:`Params`, the map to a Design;
* :mod:`~jaxplat.optim.model` -- the design model (FE model, Rayleigh-Ritz plant, static response);
* :mod:`~jaxplat.optim.problem` -- :class:`Problem`, :class:`Limits`, objective and constraints;
* :mod:`~jaxplat.optim.solver` -- the augmented-Lagrangian solver and the Pareto study;
* :mod:`~jaxplat.optim.gradcheck` -- the finite-difference check of the whole gradient.

``jaxplat run optimize`` is :mod:`jaxplat.app.studies.optimize`; docs/optimize.md explains
the problem.  The library never enables float64; the optimisation is validated in
float64 only.
"""

from .gradcheck import gradient_check
from .model import (
    STANDARD_GRAVITY,
    design_model,
    design_model_jit,
    platform_mass,
    shaped_covariance,
    static_response,
    truncate,
)
from .params import Bounds, Params, default_bounds, gains_of, init_params, to_design
from .problem import (
    CONSTRAINT_NAMES,
    Limits,
    Problem,
    constraint_report,
    control_part,
    design_part,
    evaluate,
    evaluate_jit,
    exact_values,
    launch_load,
    make_problem,
    paper_sampling,
)
from .solver import PARETO_BATCHING, OptResult, merit, optimize, pareto, run_al, stack_limits

__all__ = [
    "Bounds", "Params", "default_bounds", "gains_of", "init_params", "to_design",
    "design_model", "design_model_jit", "platform_mass", "shaped_covariance",
    "static_response", "truncate", "STANDARD_GRAVITY",
    "CONSTRAINT_NAMES", "Limits", "Problem", "constraint_report", "control_part", "design_part",
    "evaluate", "evaluate_jit", "exact_values", "launch_load", "make_problem", "paper_sampling",
    "OptResult", "merit", "optimize", "pareto", "run_al", "stack_limits", "PARETO_BATCHING",
    "gradient_check",
]
