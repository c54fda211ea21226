"""Reduced modal state-space model of the platform (paper Sec. 4.2, Eq. 39-47).

The plant is ``x' = A x + B u + E w``, ``y = C x`` with modal state
``x = [eta, eta_dot]`` (mass-normalised modal coordinates, m*sqrt(kg) and their
rates), actuator voltages ``u`` (V), disturbance forces ``w`` at node 1 (N) and
sensor voltages ``y`` (V).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..design import validate_design
from ..errors import ConfigError, DesignError
from ..kernels.linalg import generalized_eigh_lowest
from ..kernels.subspace import subspace_eigh
from ..structure.constraints import constraint_map, fe_model
from ..structure.frame import mesh
from ..structure.modal import cluster_safe_count, eigenvalues
from ..structure.piezo import piezo_maps

__all__ = ["Plant"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Plant:
    """Continuous-time LTI plant ``x' = A x + B u + E w, y = C x``.

    Attributes:
        A: (n, n) state matrix, 1/s.
        B: (n, m) actuator input matrix (per volt).
        C: (p, n) sensor output matrix (volts per state unit).
        E: (n, q) disturbance input matrix (per newton).
    """

    A: jax.Array
    B: jax.Array
    C: jax.Array
    E: jax.Array

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        return self.B.shape[1]

    @property
    def n_outputs(self) -> int:
        return self.C.shape[0]

    @property
    def n_disturbances(self) -> int:
        return self.E.shape[1]


def modal_plant(omega, zeta, b_modal, c_modal, e_modal) -> Plant:
    """Assemble a modal plant from per-mode data.

    Args:
        omega: (r,) natural frequencies, rad/s.
        zeta: (r,) modal damping ratios.
        b_modal: (r, m) modal actuator participation ``Phi^T h``.
        c_modal: (p, r) modal sensor rows ``P^T Phi`` (acting on modal velocities, Eq. 47).
        e_modal: (r, q) modal disturbance participation ``Phi^T B_f``.

    Returns:
        A :class:`Plant` with state ``[eta, eta_dot]`` (2r states).
    """
    r = omega.shape[0]
    z = jnp.zeros((r, r), dtype=omega.dtype)
    a = jnp.block([[z, jnp.eye(r, dtype=omega.dtype)], [-jnp.diag(omega**2), -jnp.diag(2 * zeta * omega)]])
    b = jnp.concatenate([jnp.zeros_like(b_modal), b_modal], axis=0)
    e = jnp.concatenate([jnp.zeros_like(e_modal), e_modal], axis=0)
    c = jnp.concatenate([jnp.zeros_like(c_modal), c_modal], axis=1)
    return Plant(A=a, B=b, C=c, E=e)


# --------------------------------------------------------------------------- from the FE model
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ReducedModel:
    """A reduced plant together with what produced it.

    Attributes:
        plant: the :class:`Plant` (2r states, ``x = [eta, eta_dot]`` in the retained basis).
        omega: (r,) retained natural frequencies, rad/s.
        zeta: (r,) modal damping ratios (:func:`damping_zeta`).
        phi: (n_red, r) retained (mass-normalised) mode shapes on the constrained DOF.
        h: (n_red, m) actuator influence on the constrained DOF (N/V).
        P: (n_red, p) sensor map on the constrained DOF (V s/m incl. G_c).
        Bf: (n_red, q) disturbance location (unit forces at node 1 along x, y, z).
        Cz_rwa: (6, 2r) RWA-centroid displacement (x, y, z in m; rx, ry, rz in rad) from the state.
        Cz_base: (3, 2r) total elastic force transmitted to the base (sum over nodes 22-25), N.
        omega2: every eigenvalue the eigensolver returned, (rad/s)^2, ascending (all of the
            constrained model with ``eigensolver="full"``, the ``r`` retained ones with
            ``"subspace"``).
        fe: the :class:`~jaxplat.structure.constraints.FEModel` it was projected from.
    """

    plant: Plant
    omega: jax.Array
    zeta: jax.Array
    phi: jax.Array
    h: jax.Array
    P: jax.Array
    Bf: jax.Array
    Cz_rwa: jax.Array
    Cz_base: jax.Array
    omega2: jax.Array
    fe: object

    @property
    def n_modes(self) -> int:
        return self.omega.shape[0]


def rayleigh_zeta(omega, damping):
    """Modal damping ratios of ``L = a K + b M``: ``2 zeta omega = a omega^2 + b``."""
    return 0.5 * (damping.stiffness_coef * omega + damping.mass_coef / omega)


def damping_zeta(omega, damping):
    """Modal damping ratios (r,) of the damping model ``damping.model`` (static).

    * ``"rayleigh"`` (the paper's, Eq. 21): :func:`rayleigh_zeta`.  With the paper's
      ``2e-4`` on K the ratio grows with frequency (zeta = 1 near 1.6 kHz), which
      hides the spill-over of the high modes.
    * ``"modal"``: ``zeta_i = damping.modal_zeta`` (a scalar for every mode, or a
      per-mode array of which the first r entries are used); 0.5 % is the
      evaluation plant's default (docs/realistic_loop.md).

    Args:
        omega: (r,) natural frequencies, rad/s.
        damping: :class:`jaxplat.design.Damping`.
    """
    if damping.model == "rayleigh":
        return rayleigh_zeta(omega, damping)
    if damping.model == "modal":
        z = jnp.asarray(damping.modal_zeta, dtype=omega.dtype)
        if z.ndim == 0:
            return jnp.broadcast_to(z, omega.shape)
        if z.shape[0] < omega.shape[0]:
            raise DesignError(f"damping.modal_zeta has {z.shape[0]} entries for {omega.shape[0]} modes")
        return z[: omega.shape[0]]
    raise DesignError(f"damping.model must be 'rayleigh' or 'modal', got {damping.model!r}")


def combine_pairs(phi, groups):
    """The paper's option (Sec. 4.1): replace each repeated pair by one vector.

    ``groups`` is a static tuple of index tuples, e.g. ``((0, 1), (2,), (3,), (4, 5))``;
    each group's modes are summed and mass-normalised (``/ sqrt(len(group))``).
    The result depends on the arbitrary basis the eigensolver returns inside a
    degenerate pair: it is a paper-faithful option, not the default.
    """
    cols = [jnp.sum(phi[:, list(g)], axis=1) / np.sqrt(len(g)) for g in groups]
    return jnp.stack(cols, axis=1)


EIGENSOLVERS = ("full", "subspace")


FORMS = ("projected", "modal")


@functools.partial(jax.jit, static_argnames=("n_modes", "eigensolver", "groups", "moment_arm", "form"))
def projected_plant(design, n_modes: int, eigensolver: str = "full", groups=None,
                    moment_arm: str = "centroid", form: str = "projected") -> ReducedModel:
    """The one modal plant builder of the package (Eq. 39-47), pure JAX.

    Assembly and constraints (:func:`jaxplat.structure.constraints.fe_model`), the lowest modes
    (``eigensolver="full"``: :func:`jaxplat.kernels.linalg.generalized_eigh_lowest`;
    ``"subspace"``: :func:`jaxplat.kernels.subspace.subspace_eigh`) and a Rayleigh-Ritz
    projection on the retained mass-normalised basis ``V`` (n_red, r):
    ``K_r = V^T K V``, ``M_r = V^T M V``, ``D_r = a K_r + b M_r`` (Rayleigh) and
    ``A = [[0, I], [-M_r^-1 K_r, -M_r^-1 D_r]]``, ``B = [0; M_r^-1 V^T h]``,
    ``E = [0; M_r^-1 V^T B_f]``, ``C = [0, P^T V]``.

    At the design the values are those of the diagonal modal form (``K_r = Omega^2``,
    ``M_r = I`` to round-off), but the derivative is exact at exactly repeated
    eigenvalues in every direction: the diagonal form weights each member of a pair by
    its own eigenvalue, whose derivative in a symmetry-breaking direction depends on the
    arbitrary basis inside the pair (the within-pair terms any eigh derivative must
    drop), while ``V^T K V`` depends only on the subspace (tested against finite
    differences in tests/test_statespace.py and tests/test_optimize.py).

    Args:
        design: the platform (may be traced).
        n_modes: retained modes (static); keep repeated pairs whole
            (:func:`jaxplat.structure.modal.cluster_safe_count`).
        eigensolver: ``"full"`` or ``"subspace"`` (static).
        groups: static tuple of index tuples: the paper's pair combination
            (:func:`combine_pairs`), ``None`` for the usual basis.
        moment_arm: see :mod:`jaxplat.structure.piezo`.
        form: ``"projected"`` (above; the default, used by the optimiser and the Monte
            Carlo) or ``"modal"``: the diagonal modal form of the paper, Eq. 44-47
            (``K_r = diag(lambda)``, ``M_r = I``, ``D_r = diag(2 zeta omega)`` from the
            eigenvalues themselves).  Same values to round-off; ``"modal"`` drops the
            within-pair derivative terms, so use it for analysis of a fixed design (the
            paper run), not for gradients through a split pair.

    Returns:
        :class:`ReducedModel`.
    """
    fe = fe_model(design)
    K, M, T, cmap = fe.K, fe.M, fe.T, fe.cmap
    if eigensolver == "full":
        lam, phi = generalized_eigh_lowest(K, M)
        V = phi[:, :n_modes]
    elif eigensolver == "subspace":
        lam, V = subspace_eigh(K, M, n_modes)
    else:
        raise ConfigError(f"eigensolver must be one of {EIGENSOLVERS}, got {eigensolver!r}")
    if groups is not None:
        V = combine_pairs(V, groups)
    if form not in FORMS:
        raise ConfigError(f"form must be one of {FORMS}, got {form!r}")
    h, P = piezo_maps(design, T, moment_arm, fe.data)  # the element data fe_model built
    node1 = cmap.master_dofs
    Bf = jnp.zeros((cmap.n_dof, 3), dtype=V.dtype).at[node1[:3], np.arange(3)].set(1.0)
    r = V.shape[1]
    zr = jnp.zeros((6, r), dtype=V.dtype)
    Cz_rwa = jnp.concatenate([V[node1, :], zr], axis=1)
    # elastic reaction at the clamped nodes: rows of K_full T for their DOF;
    # force on the base = -(force the base exerts on the structure)
    cdofs = np.array([6 * c + d for c in cmap.clamped_nodes for d in range(3)])
    reac = (fe.K_full[cdofs, :] @ T @ V).reshape(len(cmap.clamped_nodes), 3, r)
    Cz_base = jnp.concatenate([-jnp.sum(reac, axis=0), jnp.zeros((3, r), dtype=V.dtype)], axis=1)
    if form == "modal":
        w2 = lam[:r] if groups is None else jnp.stack([jnp.mean(lam[np.asarray(g)]) for g in groups])
        omega = jnp.sqrt(w2)
        zeta = damping_zeta(omega, design.damping)
        plant = modal_plant(omega, zeta, V.T @ h, P.T @ V, V.T @ Bf)
        return ReducedModel(plant=plant, omega=omega, zeta=zeta, phi=V, h=h, P=P, Bf=Bf, Cz_rwa=Cz_rwa,
                            Cz_base=Cz_base, omega2=lam, fe=fe)
    Kr = V.T @ K @ V
    Mr = V.T @ M @ V
    Kr, Mr = 0.5 * (Kr + Kr.T), 0.5 * (Mr + Mr.T)
    if design.damping.model == "rayleigh":  # static
        Dr = design.damping.stiffness_coef * Kr + design.damping.mass_coef * Mr
    else:  # modal ratios on the projected basis: D_r = M_r diag(2 zeta omega)
        w_r = jnp.sqrt(jnp.diagonal(Kr) / jnp.diagonal(Mr))
        Dr = Mr * (2.0 * damping_zeta(w_r, design.damping) * w_r)[None, :]
        Dr = 0.5 * (Dr + Dr.T)
    m = h.shape[1]
    sol = jnp.linalg.solve(Mr, jnp.concatenate([Kr, Dr, V.T @ h, V.T @ Bf], axis=1))
    z = jnp.zeros((r, r), dtype=V.dtype)
    A = jnp.block([[z, jnp.eye(r, dtype=V.dtype)], [-sol[:, :r], -sol[:, r:2 * r]]])
    B = jnp.concatenate([jnp.zeros((r, m), dtype=V.dtype), sol[:, 2 * r:2 * r + m]], axis=0)
    E = jnp.concatenate([jnp.zeros((r, 3), dtype=V.dtype), sol[:, 2 * r + m:]], axis=0)
    cm = P.T @ V
    C = jnp.concatenate([jnp.zeros_like(cm), cm], axis=1)
    omega = jnp.sqrt(jnp.diagonal(Kr) / jnp.diagonal(Mr))
    return ReducedModel(plant=Plant(A=A, B=B, C=C, E=E), omega=omega, zeta=damping_zeta(omega, design.damping),
                        phi=V, h=h, P=P, Bf=Bf, Cz_rwa=Cz_rwa, Cz_base=Cz_base, omega2=lam, fe=fe)


def reduced_plant(design, n_modes: int = 6, f_max_hz: float | None = None, combine: bool = False,
                  moment_arm: str = "centroid", eigensolver: str = "full", form: str = "modal") -> ReducedModel:
    """Modal reduction of the platform to a state-space plant (Eq. 39-47).

    :func:`projected_plant` (default ``form="modal"``, the paper's diagonal form) with
    the concrete-design conveniences: the mode count is
    rounded up so that no repeated pair is split (subspace invariance), ``f_max_hz``
    picks every mode below a frequency, and ``combine`` finds the pairs.

    Args:
        design: the platform (:class:`jaxplat.design.Design`).
        n_modes: number of retained modes (static); rounded up so that no repeated
            pair is split (concrete designs only).
        f_max_hz: if given (concrete design only), retain every mode below it instead
            (the higher-order "full" plant used for spillover).
        combine: use the paper's pair combination (8 states for 6 modes).
        moment_arm: see :mod:`jaxplat.structure.piezo`.
        eigensolver: ``"full"`` or ``"subspace"``.
        form: ``"modal"`` or ``"projected"`` (:func:`projected_plant`).

    Returns:
        :class:`ReducedModel`; its ``plant`` has ``A = [[0, I], [-Omega^2, -2 zeta Omega]]``,
        ``B = [0; phi^T h]``, ``E = [0; phi^T B_f]``, ``C = [0, P^T phi]`` (Eq. 44-47)
        with mass-normalised modes (``M_m = I``) to round-off.
    """
    validate_design(design)
    omega2 = eigenvalues(design)
    if f_max_hz is not None:
        if isinstance(omega2, jax.core.Tracer):
            raise ConfigError("reduced_plant: f_max_hz needs a concrete design (not under jit/grad)")
        f = np.sqrt(np.maximum(np.asarray(omega2), 0)) / (2 * np.pi)
        n_modes = int(np.sum(f < f_max_hz))
    groups = None
    if not isinstance(omega2, jax.core.Tracer):
        n_modes = cluster_safe_count(omega2, n_modes)
        if combine:
            w = np.asarray(omega2)
            groups, i = [], 0
            while i < n_modes:
                j = i + 1
                while j < n_modes and abs(w[j] - w[i]) <= 1e-6 * abs(w[i]):
                    j += 1
                groups.append(tuple(range(i, j)))
                i = j
            groups = tuple(groups)
    elif combine:
        raise ConfigError("reduced_plant: combine=True needs a concrete design (pair detection)")
    return projected_plant(design, int(n_modes), eigensolver, groups, moment_arm, form)


# --------------------------------------------------------------------------- the wheel's inputs
def node1_dofs(n_sub: int = 1) -> np.ndarray:
    """Reduced-DOF indices of node 1's [ux, uy, uz, rx, ry, rz] (0..5 for the platform)."""
    cmap = constraint_map(mesh(int(n_sub)))
    return cmap.master_dofs


def disturbance_matrix(red, n_sub: int = 1):
    """(2r, 6) input matrix of ``[Fx, Fy, Fz, Mx, My, Mz]`` at node 1: ``[0; phi[node1]^T]``.

    Its first three columns equal the reduced plant's ``E`` (unit forces).
    """
    idx = node1_dofs(n_sub)
    phi = red.phi
    e = phi[idx, :].T
    return jnp.concatenate([jnp.zeros_like(e), e], axis=0)


def wheel_plant(red, n_sub: int = 1) -> Plant:
    """The reduced plant with ``E`` replaced by the six node-1 force/torque inputs."""
    p = red.plant
    return Plant(A=p.A, B=p.B, C=p.C, E=disturbance_matrix(red, n_sub))



__all__ += ["node1_dofs", "disturbance_matrix", "wheel_plant"]
__all__ += ["ReducedModel", "reduced_plant", "projected_plant", "rayleigh_zeta", "damping_zeta", "combine_pairs",
            "modal_plant", "EIGENSOLVERS", "FORMS"]
