"""Modal analysis of the constrained platform (paper Sec. 4.1, Table 3).

The generalised eigenproblem ``K phi = omega^2 M phi`` is reduced with a
Cholesky factor of the (constrained, positive-definite) K -- the inverse
problem, so that the lowest modes keep full relative accuracy however stiff
the short segments are (:func:`jaxplat.kernels.linalg.generalized_eigh_lowest`;
``jax.numpy.linalg.eigh`` has no ``b=``) -- and solved by
:func:`jaxplat.kernels.linalg.sym_eigh`, whose derivative stays finite at the exactly
repeated rock and horizontal pairs (docs/model.md).  Quantities that
depend only on a whole cluster's subspace have exact gradients; keep clusters
whole when truncating modes (:func:`cluster_safe_count`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..design import Design, validate_design
from ..errors import DesignError
from ..kernels.linalg import generalized_eigh_lowest
from .constraints import ConstraintMap, constrained_matrices, constraint_map
from .frame import mesh

__all__ = ["Modes", "modes", "eigenvalues", "checked_modes", "frequencies_hz", "classify_modes", "cluster_safe_count", "MODE_KINDS",
           "PAPER_TABLE3_ANSYS", "PAPER_TABLE3_EQUATION", "PAPER_MODE_KINDS"]

MODE_KINDS = ("rock", "vertical", "torsion", "horizontal")
#: Table 3 of the paper (Hz).
PAPER_TABLE3_ANSYS = (45.93, 45.93, 76.34, 123.81, 197.82, 197.82)
PAPER_TABLE3_EQUATION = (46.01, 46.01, 76.28, 123.29, 197.90, 197.90)
PAPER_MODE_KINDS = ("rock", "rock", "vertical", "torsion", "horizontal", "horizontal")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Modes:
    """Result of :func:`modes`.

    Attributes:
        omega2: (n,) eigenvalues omega^2, (rad/s)^2, ascending.
        phi: (n_red, n) mass-normalised mode shapes in the reduced DOF.
        K, M: constrained stiffness and mass (n_red, n_red).
        T: (n_full, n_red) constraint transformation, ``q_full = T q_red``.
        cmap: static DOF bookkeeping.
    """

    omega2: jax.Array
    phi: jax.Array
    K: jax.Array
    M: jax.Array
    T: jax.Array
    cmap: ConstraintMap = dataclasses.field(metadata=dict(static=True))

    @property
    def omega(self):
        """Natural frequencies, rad/s (NaN-safe at omega2 <= 0 via double where)."""
        pos = self.omega2 > 0
        return jnp.where(pos, jnp.sqrt(jnp.where(pos, self.omega2, 1.0)), 0.0)

    @property
    def frequencies_hz(self):
        return self.omega / (2 * jnp.pi)

    def full_shapes(self):
        """Mode shapes on all DOF of the unconstrained model (n_full, n)."""
        return self.T @ self.phi


@jax.jit
def _modes_core(design: Design):
    K, M, T, _ = constrained_matrices(design)
    lam, phi = generalized_eigh_lowest(K, M)
    return lam, phi, K, M, T


def modes(design: Design, n_modes: int | None = None, check: bool = True) -> Modes:
    """Modes of the constrained platform.

    Args:
        design: the platform.
        n_modes: keep the lowest ``n_modes`` (static); all if None.
        check: when the design is concrete, raise ``ValueError`` if the structure
            keeps rigid-body or mechanism modes (a stiffness that is not positive
            definite, or a lowest natural frequency below 1 mHz).

    Returns:
        :class:`Modes`.
    """
    validate_design(design)
    lam, phi, K, M, T = _modes_core(design)
    cmap = constraint_map(mesh(design.n_sub))
    if check and not isinstance(lam, jax.core.Tracer):
        lam_np = np.asarray(lam)
        if not np.all(np.isfinite(np.asarray(phi[:, :1]))) or not np.isfinite(lam_np[0]):
            raise DesignError("the modal analysis gave non-finite frequencies or mode shapes: the stiffness or "
                              "mass matrix cannot be factorised at this design (check E, G, rho and the section "
                              f"sizes; lowest omega^2 = {lam_np[0]:.3e})")
        if lam_np[0] <= (2 * np.pi * 1e-3) ** 2:
            raise DesignError(
                f"structure has rigid-body/mechanism modes: lowest omega^2 = {lam_np[0]:.3e} "
                "(stiffness not positive definite; check supports and connectivity)"
            )
    if n_modes is not None:
        lam, phi = lam[:n_modes], phi[:, :n_modes]
    return Modes(omega2=lam, phi=phi, K=K, M=M, T=T, cmap=cmap)


def eigenvalues(design: Design):
    """Every eigenvalue omega^2 of the constrained model, (rad/s)^2, ascending (no checks)."""
    validate_design(design)
    return _modes_core(design)[0]


def checked_modes(design: Design, n_modes: int) -> Modes:
    """:func:`modes` for reporting: ``n_modes`` within ``1 .. n_dof`` and every value finite.

    Raises:
        DesignError: ``n_modes`` out of range, or a non-finite frequency or shape (a design
            whose stiffness or mass cannot be factorised, e.g. ``E = 1e308``).
    """
    validate_design(design)
    n_dof = constraint_map(mesh(design.n_sub)).n_dof
    if isinstance(n_modes, bool) or int(n_modes) != n_modes or not 1 <= int(n_modes) <= n_dof:
        raise DesignError(f"n_modes = {n_modes!r}: must be an integer in 1..{n_dof} (the constrained model's DOF)")
    m = modes(design, int(n_modes))
    if not (np.all(np.isfinite(np.asarray(m.omega2))) and np.all(np.isfinite(np.asarray(m.phi)))):
        raise DesignError("the modal analysis gave non-finite frequencies or mode shapes: the stiffness or mass "
                          "matrix cannot be factorised at this design (check E, G, rho and the section sizes)")
    return m


def frequencies_hz(design: Design, n_modes: int = 6):
    """The lowest ``n_modes`` natural frequencies in Hz (n_modes,)."""
    return modes(design, n_modes).frequencies_hz


def node1_participation(m: Modes, design: Design):
    """Kinetic-energy shares of node 1's rigid-body motions per mode.

    Returns:
        (n, 6) array of ``m_d * phi_d^2`` for d = ux, uy, uz (mass) and rx, ry, rz
        (inertias) at the RWA node, normalised per mode to sum 1.
    """
    idx = np.array([m.cmap.reduced_index(6 * m.cmap.master_node + d) for d in range(6)])
    shp = m.phi[idx, :].T  # (n, 6)
    w = jnp.concatenate([jnp.full((3,), 1.0, dtype=shp.dtype) * design.rwa.mass, design.rwa.inertia])
    e = w * shp**2
    return e / jnp.sum(e, axis=1, keepdims=True)


def classify_modes(m: Modes, design: Design) -> tuple:
    """Name each mode ``rock``, ``vertical``, ``torsion`` or ``horizontal``.

    From the kinetic energy of the RWA (node 1) in the mode: vertical if uz
    dominates, torsion if rz dominates, else rock if the rocking rotations
    (rx, ry) hold more energy than the horizontal translations, else horizontal.
    Concrete (NumPy) output; not differentiable.
    """
    e = np.asarray(node1_participation(m, design))
    kinds = []
    for row in e:
        groups = {"horizontal": row[0] + row[1], "vertical": row[2], "rock": row[3] + row[4], "torsion": row[5]}
        kinds.append(max(groups, key=groups.get))
    return tuple(kinds)


def cluster_safe_count(omega2, n: int, rtol: float = 1e-6) -> int:
    """Smallest count >= n that does not split a cluster of repeated eigenvalues."""
    w = np.asarray(omega2)
    while n < len(w) and abs(w[n] - w[n - 1]) <= rtol * abs(w[n]):
        n += 1
    return n
