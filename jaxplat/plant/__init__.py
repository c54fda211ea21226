"""Plants built from a structure: state space, evaluation plant, disturbances, scatter.

* :mod:`~jaxplat.plant.statespace` -- ``Plant``, ``ReducedModel``, the one reduced-plant builder;
* :mod:`~jaxplat.plant.evalplant` -- the evaluation plant (all modes, modal damping, AA filter);
* :mod:`~jaxplat.plant.disturbance` -- white noise, shaping filter, reaction-wheel harmonics;
* :mod:`~jaxplat.plant.scatter` -- the Monte Carlo scatter model of a design.

Imports no :mod:`jaxplat.control` (tests/test_structure.py).
"""
