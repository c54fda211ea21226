"""The finite-element structure of the platform (Eq. 1-38 of the paper).

* :mod:`~jaxplat.structure.frame` -- 12-DOF beams, laminated piezo beams, rotation, assembly;
* :mod:`~jaxplat.structure.constraints` -- supports, rigid links, RWA mass, ``fe_model``;
* :mod:`~jaxplat.structure.modal` -- degenerate-safe modes, mode kinds, truncation;
* :mod:`~jaxplat.structure.piezo` -- actuator influence ``h`` and sensor map ``P``;
* :mod:`~jaxplat.structure.clearance` -- beam-to-beam clearance of the folded beams.

Imports only :mod:`jaxplat.design`, :mod:`jaxplat.errors` and :mod:`jaxplat.kernels`.
"""
