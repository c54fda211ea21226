"""The Monte Carlo model of manufacturing and material scatter.

Sample ``i`` of a study with seed ``s`` draws its parameters from the key
``fold_in(PRNGKey(s), i)`` (:func:`sample_key`), so sample ``i`` is the same
whatever the number of samples, the chunk size or the number of devices.  The
scatter model (:class:`Scatter`, all draws independent):

* multiplicative, ``x * exp(sigma z)`` with ``z ~ N(0, 1)`` (log-normal, relative
  standard deviation ~ ``sigma``): aluminium E (G follows with the same factor: the
  Poisson ratio is kept) and density; PZT E (and G), density and d31; the Rayleigh
  damping coefficients (one common factor); the RWA mass and each of its three
  inertias; the damping factor multiplies the Rayleigh coefficients and the modal
  damping ratio alike (whichever ``design.damping.model`` uses);
* additive, uniform on ``[-tol, +tol]`` (manufacturing tolerance bands): the
  aluminium thickness and width of each of the 20 beams, the PZT layer thickness
  of each of the 8 pairs, and every vertical (4 x 3) and horizontal (4 x 2)
  segment length.

The default sigmas and tolerances are engineering assumptions (docs/montecarlo.md),
not measured data.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from ..design import Design

__all__ = ["Scatter", "sample_key", "sample_design"]



@dataclasses.dataclass(frozen=True)
class Scatter:
    """Independent parameter scatter (module docstring).

    Relative (log-normal) sigmas: ``aluminium_E``, ``aluminium_rho``, ``pzt_E``,
    ``pzt_rho``, ``pzt_d31``, ``damping``, ``rwa_mass``, ``rwa_inertia``.
    Absolute uniform tolerances (m, half-width of the band): ``thickness_tol``
    and ``width_tol`` (aluminium, each of the 20 beams), ``pzt_thickness_tol``
    (each of the 8 pairs), ``length_tol`` (each vertical and horizontal segment).
    """

    aluminium_E: float = 0.01
    aluminium_rho: float = 0.005
    pzt_E: float = 0.05
    pzt_rho: float = 0.02
    pzt_d31: float = 0.10
    thickness_tol: float = 5e-5
    width_tol: float = 5e-5
    pzt_thickness_tol: float = 2.5e-5
    length_tol: float = 1e-4
    damping: float = 0.20
    rwa_mass: float = 0.02
    rwa_inertia: float = 0.05

    def scaled(self, factor: float) -> Scatter:
        """Every sigma and tolerance times ``factor`` (0 gives the nominal design)."""
        return Scatter(**{f.name: getattr(self, f.name) * float(factor) for f in dataclasses.fields(self)})


def sample_key(seed: int, i):
    """Key of sample ``i`` (int or traced int32) of a study with ``seed``."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), i)


def sample_design(nominal: Design, key, scatter: Scatter) -> Design:
    """One random design around ``nominal`` (pure JAX: works under jit/vmap/lax.map).

    Every variate is drawn even when its sigma is 0, so changing one sigma does not
    change the others' draws.
    """
    ks = jax.random.split(key, 12)
    dt = nominal.aluminium.E.dtype

    def ln(k, s, shape=()):
        return jnp.exp(s * jax.random.normal(k, shape, dtype=dt))

    def un(k, tol, x):
        return x + tol * jax.random.uniform(k, jnp.shape(x), dtype=dt, minval=-1.0, maxval=1.0)

    al, pz = nominal.aluminium, nominal.pzt
    fa = ln(ks[0], scatter.aluminium_E)
    fp = ln(ks[2], scatter.pzt_E)
    aluminium = dataclasses.replace(al, E=al.E * fa, G=al.G * fa, rho=al.rho * ln(ks[1], scatter.aluminium_rho))
    pzt = dataclasses.replace(pz, E=pz.E * fp, G=pz.G * fp, rho=pz.rho * ln(ks[3], scatter.pzt_rho),
                              d31=pz.d31 * ln(ks[4], scatter.pzt_d31))
    g = nominal.geometry
    kl = jax.random.split(ks[5])
    geometry = dataclasses.replace(g, vertical_lengths=un(kl[0], scatter.length_tol, g.vertical_lengths),
                                   horizontal_lengths=un(kl[1], scatter.length_tol, g.horizontal_lengths))
    s = nominal.sections
    sections = dataclasses.replace(s, thickness=un(ks[6], scatter.thickness_tol, s.thickness),
                                   width=un(ks[7], scatter.width_tol, s.width))
    piezo = dataclasses.replace(nominal.piezo,
                                thickness=un(ks[8], scatter.pzt_thickness_tol, nominal.piezo.thickness))
    fd = ln(ks[9], scatter.damping)
    damping = dataclasses.replace(nominal.damping, stiffness_coef=nominal.damping.stiffness_coef * fd,
                                  mass_coef=nominal.damping.mass_coef * fd,
                                  modal_zeta=nominal.damping.modal_zeta * fd)
    r = nominal.rwa
    rwa = dataclasses.replace(r, mass=r.mass * ln(ks[10], scatter.rwa_mass),
                              inertia=r.inertia * ln(ks[11], scatter.rwa_inertia, (3,)))
    return dataclasses.replace(nominal, aluminium=aluminium, pzt=pzt, geometry=geometry,
                               sections=sections, piezo=piezo, damping=damping, rwa=rwa)

