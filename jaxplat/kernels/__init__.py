"""Numerical kernels with no knowledge of the platform.

* :mod:`~jaxplat.kernels.linalg` -- degenerate-safe ``sym_eigh``, generalised eigh,
  ``dlyap``/``clyap`` with adjoint VJPs, small ``expm``;
* :mod:`~jaxplat.kernels.subspace` -- partial eigensolver (subspace iteration) with an implicit VJP;
* :mod:`~jaxplat.kernels.numerics` -- smooth max/min, decay rates, step rejection.

Layer 0 of the numerical core: imports nothing else of jaxplat.
"""
