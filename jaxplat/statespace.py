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
        plant: the :class:`Plant` (2r states).
        omega: (r,) retained natural frequencies, rad/s.
        zeta: (r,) modal damping ratios (:func:`damping_zeta`).
        phi: (n_red, r) retained (mass-normalised) mode shapes on the constrained DOF.
        h: (n_red, m) actuator influence on the constrained DOF (N/V).
        P: (n_red, p) sensor map on the constrained DOF (V s/m incl. G_c).
        Bf: (n_red, q) disturbance location (unit forces at node 1 along x, y, z).
        Cz_rwa: (6, 2r) RWA-centroid displacement (x, y, z in m; rx, ry, rz in rad) from the state.
        Cz_base: (3, 2r) total elastic force transmitted to the base (sum over nodes 22-25), N.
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
            raise ValueError(f"damping.modal_zeta has {z.shape[0]} entries for {omega.shape[0]} modes")
        return z[: omega.shape[0]]
    raise ValueError(f"damping.model must be 'rayleigh' or 'modal', got {damping.model!r}")


def combine_pairs(phi, groups):
    """The paper's option (Sec. 4.1): replace each repeated pair by one vector.

    ``groups`` is a static tuple of index tuples, e.g. ``((0, 1), (2,), (3,), (4, 5))``;
    each group's modes are summed and mass-normalised (``/ sqrt(len(group))``).
    The result depends on the arbitrary basis the eigensolver returns inside a
    degenerate pair: it is a paper-faithful option, not the default.
    """
    cols = [jnp.sum(phi[:, list(g)], axis=1) / np.sqrt(len(g)) for g in groups]
    return jnp.stack(cols, axis=1)


def reduced_plant(design, n_modes: int = 6, f_max_hz: float | None = None, combine: bool = False,
                  moment_arm: str = "centroid") -> ReducedModel:
    """Modal reduction of the platform to a state-space plant (Eq. 39-47).

    Args:
        design: the platform (:class:`jaxplat.design.Design`).
        n_modes: number of retained modes (static); rounded up so that no repeated
            pair is split (subspace invariance, DESIGN.md section 3).
        f_max_hz: if given (concrete design only), retain every mode below it instead
            (the higher-order "full" plant used for spillover).
        combine: use the paper's pair combination (8 states for 6 modes).
        moment_arm: see :mod:`jaxplat.piezo`.

    Returns:
        :class:`ReducedModel`; its ``plant`` has ``A = [[0, I], [-Omega^2, -2 zeta Omega]]``,
        ``B = [0; phi^T h]``, ``E = [0; phi^T B_f]``, ``C = [0, P^T phi]`` (Eq. 44-47)
        with mass-normalised modes (``M_m = I``).
    """
    from .design import validate_design
    from .modal import _modes_core, cluster_safe_count

    validate_design(design)
    omega2 = _modes_core(design)[0]
    if f_max_hz is not None:
        if isinstance(omega2, jax.core.Tracer):
            raise ValueError("reduced_plant: f_max_hz needs a concrete design (not under jit/grad)")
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
        raise ValueError("reduced_plant: combine=True needs a concrete design (pair detection)")
    return _reduced_core(design, int(n_modes), groups, moment_arm)


@functools.partial(jax.jit, static_argnums=(1, 2, 3))
def _reduced_core(design, n_modes, groups, moment_arm):
    from .frame import assemble
    from .modal import modes
    from .piezo import actuator_matrix, sensor_matrix

    m = modes(design, check=False)
    omega2 = m.omega2[:n_modes]
    phi = m.phi[:, :n_modes]
    if groups is not None:
        phi = combine_pairs(phi, groups)
        # each group's mean eigenvalue (the pair's common omega^2)
        omega2 = jnp.stack([jnp.mean(omega2[np.asarray(g)]) for g in groups])
    omega = jnp.sqrt(omega2)
    zeta = damping_zeta(omega, design.damping)
    h = actuator_matrix(design, m.T, moment_arm)
    P = sensor_matrix(design, m.T, moment_arm)
    cmap = m.cmap
    n_red = cmap.n_dof
    node1 = cmap.master_dofs
    Bf = jnp.zeros((n_red, 3), dtype=phi.dtype).at[node1[:3], np.arange(3)].set(1.0)
    plant = modal_plant(omega, zeta, phi.T @ h, P.T @ phi, phi.T @ Bf)
    r = phi.shape[1]
    zr = jnp.zeros((6, r), dtype=phi.dtype)
    Cz_rwa = jnp.concatenate([phi[node1, :], zr], axis=1)
    # elastic reaction at the clamped nodes: rows of K_full T for their DOF
    K_full, _ = assemble(design)
    cdofs = np.array([6 * c + d for c in cmap.clamped_nodes for d in range(3)])
    reac = (K_full[cdofs, :] @ m.T @ phi).reshape(len(cmap.clamped_nodes), 3, r)
    # force on the base = -(force the base exerts on the structure)
    Cz_base = jnp.concatenate([-jnp.sum(reac, axis=0), jnp.zeros((3, r), dtype=phi.dtype)], axis=1)
    return ReducedModel(plant=plant, omega=omega, zeta=zeta, phi=phi, h=h, P=P, Bf=Bf,
                        Cz_rwa=Cz_rwa, Cz_base=Cz_base)


__all__ += ["ReducedModel", "reduced_plant", "rayleigh_zeta", "damping_zeta", "combine_pairs", "modal_plant"]
