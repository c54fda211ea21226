"""Supports, rigid links and lumped masses (paper Sec. 3.1.1).

* Nodes 22-25 are clamped: their 24 DOF are removed.
* Nodes 2-5 are rigidly linked to node 1 (the RWA centroid) by a master-slave
  transformation: ``u_s = u_m + theta_m x (x_s - x_m)``, ``theta_s = theta_m``.
* The RWA's mass and inertia are lumped at node 1.

150 DOF - 24 (clamped) - 24 (slaves) = **102** retained DOF.  The paper says
108: that would be 150 - 24 - 18, as if only three slave nodes were condensed,
or the slaves' rotations were kept; a rigid link of four nodes leaves 102.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..design import CLAMPED_NODES, LINKED_NODES, RWA_NODE, Design, validate_design
from ..errors import DesignError
from .frame import Mesh, assemble_elements, element_data, mesh, node_coordinates, scatter

__all__ = ["ConstraintMap", "FEModel", "constraint_map", "link_transformation", "constrain",
           "constrained_matrices", "fe_model"]


@dataclasses.dataclass(frozen=True)
class ConstraintMap:
    """Static bookkeeping of the constrained model.

    Attributes:
        free_dof_tuple: full-model DOF indices retained, in order (node 1 first), as a
            tuple so that the map is hashable static metadata (:attr:`free_dofs` is the
            (n_red,) array view).
        slave_nodes, master_node, clamped_nodes: 0-based node indices.
        n_full: DOF of the unconstrained model.
    """

    free_dof_tuple: tuple
    slave_nodes: tuple
    master_node: int
    clamped_nodes: tuple
    n_full: int

    def __post_init__(self):
        # accept any integer sequence; keep a tuple of ints (hashable, value-compared)
        object.__setattr__(self, "free_dof_tuple", tuple(int(d) for d in self.free_dof_tuple))

    @property
    def free_dofs(self) -> np.ndarray:
        """(n_red,) full-model DOF indices retained, in order (node 1 first)."""
        return np.asarray(self.free_dof_tuple, dtype=np.int64)

    @property
    def n_dof(self) -> int:
        return len(self.free_dof_tuple)

    @property
    def master_dofs(self) -> np.ndarray:
        """(6,) reduced-vector positions of the master node's (node 1, the RWA centroid)
        ``[ux, uy, uz, rx, ry, rz]``."""
        return np.array([self.reduced_index(6 * self.master_node + d) for d in range(6)])

    def reduced_index(self, full_dof: int) -> int:
        """Position of a retained full-model DOF in the reduced vector."""
        hit = np.nonzero(self.free_dofs == full_dof)[0]
        if hit.size == 0:
            raise DesignError(f"DOF {full_dof} is not retained (clamped or slave)")
        return int(hit[0])


def constraint_map(msh: Mesh, clamped=CLAMPED_NODES, slaves=LINKED_NODES, master=RWA_NODE) -> ConstraintMap:
    """Build the DOF bookkeeping; node numbers are the paper's 1-based ones.

    Raises:
        ValueError: no supports (the structure would keep 6 rigid-body modes), or a
            node that does not exist.
    """
    clamped = tuple(clamped)
    if len(clamped) == 0:
        raise DesignError("supports: no clamped node given; the platform would keep 6 rigid-body modes")
    for name, nodes in (("supports", clamped), ("rigid_links.slaves", tuple(slaves)), ("rigid_links.master", (master,))):
        for n in nodes:
            if not (1 <= int(n) <= msh.n_nodes):
                raise DesignError(f"{name}: node {n} does not exist (1..{msh.n_nodes})")
    if master in slaves:
        raise DesignError(f"rigid_links: master node {master} is also a slave")
    removed = {int(n) - 1 for n in clamped} | {int(n) - 1 for n in slaves}
    free_nodes = [n for n in range(msh.n_nodes) if n not in removed]
    free = np.array([6 * n + d for n in free_nodes for d in range(6)], dtype=np.int64)
    return ConstraintMap(free, tuple(int(s) - 1 for s in slaves), int(master) - 1,
                         tuple(int(c) - 1 for c in clamped), msh.n_dof)


def _skew(r):
    x, y, z = r[0], r[1], r[2]
    zero = jnp.zeros_like(x)
    return jnp.stack([jnp.stack([zero, -z, y]), jnp.stack([z, zero, -x]), jnp.stack([-y, x, zero])])


def link_transformation(xyz, cmap: ConstraintMap):
    """Dense T (n_full, n_red) with ``q_full = T q_red`` (master-slave rigid links).

    A slave's translation is ``u_m + theta_m x r = u_m - [r]_x theta_m`` with
    ``r = x_s - x_m``; its rotation equals the master's.  Clamped DOF get zero rows.
    """
    n_full, n_red = cmap.n_full, cmap.n_dof
    T = jnp.zeros((n_full, n_red), dtype=xyz.dtype)
    T = T.at[cmap.free_dofs, np.arange(n_red)].set(1.0)
    m = cmap.master_node
    mcols = np.array([cmap.reduced_index(6 * m + d) for d in range(6)])
    eye3 = jnp.eye(3, dtype=xyz.dtype)
    for s in cmap.slave_nodes:
        r = xyz[s] - xyz[m]
        block = jnp.block([[eye3, -_skew(r)], [jnp.zeros((3, 3), dtype=xyz.dtype), eye3]])
        rows = 6 * s + np.arange(6)
        T = T.at[rows[:, None], mcols[None, :]].set(block)
    return T


def lumped_mass_matrix(design: Design, cmap: ConstraintMap):
    """RWA mass and inertia at node 1 in the reduced DOF (n_red, n_red)."""
    r = design.rwa
    diag = jnp.concatenate([jnp.full((3,), 1.0, dtype=r.inertia.dtype) * r.mass, r.inertia])
    dofs = cmap.master_dofs
    n = cmap.n_dof
    return jnp.zeros((n, n), dtype=diag.dtype).at[dofs, dofs].add(diag)


def constrain(design: Design, K, M, cmap: ConstraintMap | None = None):
    """Apply supports, rigid links and the RWA mass to unconstrained ``(K, M)``.

    Returns:
        ``(Kc, Mc, T)``: reduced matrices (n_red, n_red) and the transformation
        ``T`` (n_full, n_red), ``q_full = T q_red``.
    """
    msh = mesh(design.n_sub)
    cmap = cmap or constraint_map(msh)
    xyz = node_coordinates(design, msh)
    T = link_transformation(xyz, cmap)
    Kc = T.T @ K @ T
    Mc = T.T @ M @ T + lumped_mass_matrix(design, cmap)
    return 0.5 * (Kc + Kc.T), 0.5 * (Mc + Mc.T), T


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FEModel:
    """The assembled and constrained finite-element model of one design.

    Attributes:
        K_full: (n_full, n_full) unconstrained stiffness (for the support reactions).
        K, M: (n_red, n_red) constrained stiffness and mass (RWA lumped at node 1).
        T: (n_full, n_red) constraint transformation, ``q_full = T q_red``.
        data: element data (:func:`jaxplat.structure.frame.element_data`, without the static mesh).
        cmap: static DOF bookkeeping.
    """

    K_full: jax.Array
    K: jax.Array
    M: jax.Array
    T: jax.Array
    data: dict
    cmap: ConstraintMap = dataclasses.field(metadata=dict(static=True))


def fe_model(design: Design) -> FEModel:
    """Element data, assembly and constraints of ``design`` (pure; works under jit/grad/vmap)."""
    msh = mesh(design.n_sub)
    cmap = constraint_map(msh)
    data = element_data(design, msh)
    ke, me = assemble_elements(data)
    K_full, M_full = scatter(msh, ke), scatter(msh, me)
    Kc, Mc, T = constrain(design, K_full, M_full, cmap)
    data = {k: v for k, v in data.items() if k != "mesh"}
    return FEModel(K_full=K_full, K=Kc, M=Mc, T=T, data=data, cmap=cmap)


def constrained_matrices(design: Design):
    """``assemble`` + ``constrain``: the constrained model (102 DOF for ``n_sub = 1``).

    Returns:
        ``(K, M, T, cmap)``.
    """
    validate_design(design)
    fe = fe_model(design)
    return fe.K, fe.M, fe.T, fe.cmap
