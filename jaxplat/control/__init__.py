"""Sampled-data control of a plant: sampling, compensators, controllers, closed loops.

* :mod:`~jaxplat.control.sampling` -- ZOH, tau/Delta systems, lifting, the sampling rule;
* :mod:`~jaxplat.control.compensator` -- the one periodic compensator form at the fast rate;
* :mod:`~jaxplat.control.controllers` -- POF, DVF, low-pass DVF, PPF, lag structures;
* :mod:`~jaxplat.control.pof` -- periodic output feedback design (Eq. 55);
* :mod:`~jaxplat.control.lqr` -- discrete LQR, full-state LQR baseline;
* :mod:`~jaxplat.control.loop` -- the realistic sampled loop and its statistics;
* :mod:`~jaxplat.control.response` -- simulation, covariance, FRF, H2 norms;
* :mod:`~jaxplat.control.riccati` -- discrete and continuous Riccati equations (doubling, implicit derivatives);
* :mod:`~jaxplat.control.synthesis` -- the full-state LQR bound, fast-rate LQG with the delay, robust
  tuning, balanced truncation.

Imports no :mod:`jaxplat.optim` and nothing of the analyses above it (tests/test_structure.py).
"""
