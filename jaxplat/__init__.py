"""jaxplat: differentiable design optimisation of piezoelectric micro-vibration control platforms."""

__version__ = "0.1.0"
