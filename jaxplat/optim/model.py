"""The design model of the optimisation: FE model, Rayleigh-Ritz plant, static response, mass.

The plant is :func:`jaxplat.plant.statespace.projected_plant` (the package's one plant
builder) on the lowest ``n_modes`` modes (default 14: every mode below 2 kHz of the
paper design, the "full-order" spillover plant of the paper run), so the controller is
designed *with* the piezo-beam modes near 1.0 and 1.6 kHz in the loop.  The
projection keeps the derivative exact when a design change splits a repeated pair
(rock, horizontal, the piezo-beam quadruplets); tests/test_optimize.py checks the whole
merit's gradient in free mode at the symmetric start against central differences.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..control.response import steady_state_covariance
from ..design import PIEZO_BEAMS, Design
from ..errors import DesignError
from ..plant.disturbance import ShapingFilter, shaped_output, shaped_plant
from ..plant.statespace import Plant, ReducedModel, projected_plant
from ..structure.constraints import constraint_map
from ..structure.frame import element_data, element_matrices, mesh, transform

__all__ = ["design_model", "design_model_jit", "truncate", "platform_mass", "static_response",
           "shaped_covariance", "STANDARD_GRAVITY"]

STANDARD_GRAVITY = 9.80665  # m/s^2



def design_model(design: Design, n_modes: int = 14) -> ReducedModel:
    """FE assembly, modes and the Rayleigh-Ritz reduced plant (:func:`~jaxplat.plant.statespace.projected_plant`)."""
    return projected_plant(design, n_modes)


#: :func:`design_model` jit-compiled once per mode count (reporting and plots outside the loop).
design_model_jit = jax.jit(design_model, static_argnums=1)


def shaped_covariance(plant: Plant, K, tau, W, Cz, filt: ShapingFilter | None):
    """:func:`~jaxplat.control.response.steady_state_covariance` under the band-limited disturbance.

    ``filt`` (:func:`~jaxplat.plant.disturbance.band_limit_filter`) is appended to the plant's
    disturbance input (:func:`~jaxplat.plant.disturbance.shaped_plant`) and ``Cz`` (r, n) is
    padded with zeros for the filter states, exactly as ``jaxplat run paper`` evaluates
    a controller (:func:`jaxplat.paper.evaluate_controller`); ``W`` is then the intensity of the
    filter's white input.  ``filt = None``: white force of intensity ``W`` held at the
    fast step (flat far beyond the band).
    """
    if filt is not None:
        plant, Cz = shaped_plant(plant, filt), shaped_output(Cz, filt)
    return steady_state_covariance(plant, K, tau, W, Cz)


def truncate(model: ReducedModel, r: int):
    """The first ``r`` modal coordinates of a design model: ``(plant, Cz_rwa, Cz_base)``.

    Exact at the current design (the projected matrices are diagonal there); keep
    ``r`` at a cluster boundary (6 + 4 k for this platform: the local piezo-beam modes
    come in groups of four, one per folded beam).  The state is balanced to
    ``[omega eta, eta_dot]`` (a similarity transform: transfer functions, covariances
    of the outputs and closed-loop eigenvalues are unchanged), so that ``A`` has entries
    of order ``omega`` instead of ``omega^2``: the ZOH exponential of a stiff design's
    high modes (tens of kHz) stays accurate.
    """
    n = model.plant.A.shape[0] // 2
    if r > n:
        raise DesignError(f"truncate: the model has {n} modes, asked for {r}")
    idx = np.r_[0:r, n:n + r]
    p = model.plant
    w = jnp.sqrt(jnp.maximum(model.omega2[:r], 1e-30))
    s = jnp.concatenate([w, jnp.ones_like(w)])
    A = p.A[np.ix_(idx, idx)] * s[:, None] / s[None, :]
    plant = Plant(A=A, B=p.B[idx] * s[:, None], C=p.C[:, idx] / s[None, :], E=p.E[idx] * s[:, None])
    return plant, model.Cz_rwa[:3, idx] / s[None, :], model.Cz_base[:, idx] / s[None, :]


def platform_mass(design: Design, data: dict | None = None):
    """Mass of the folded beams and their PZT layers, kg (the RWA and the load board excluded)."""
    data = data if data is not None else element_data(design)
    frac = (data["b"] - data["a"]) / data["L"]
    return jnp.sum(data["L"] * (data["base"].rhoA + frac * data["patch"].rhoA))


def _smabs(x, eps):
    """Smooth ``|x|``: ``sqrt(x^2 + eps^2)`` (>= |x|, differentiable at 0)."""
    return jnp.sqrt(x * x + eps * eps)


def static_response(design: Design, load, model: ReducedModel | None = None, stress_eps: float = 1e5):
    """Quasi-static response to a force ``load`` (N) at the RWA centroid along x, y and z.

    Solves ``K q = f`` on the constrained model (the rigid links carry the load from
    node 1 to the beam tops), recovers each element's local end forces
    ``k_local @ q_local`` and the stresses of its aluminium section at both ends:

    * normal stress at the worst corner ``|N|/A + |M_y|/Z_y + |M_z|/Z_z`` with the
      section moduli ``Z_y = b h^2 / 6`` and ``Z_z = h b^2 / 6`` of the bare b x h
      rectangle (b = width >= h = thickness; conservative for laminated ends, where
      the PZT carries part of the moment);
    * torsion shear ``tau = T (3 b + 1.8 h) / (b^2 h^2)`` (Roark, rectangle);
    * von Mises ``sqrt(sigma^2 + 3 tau^2)`` (both maxima combined: conservative).

    ``|x|`` is smoothed as ``sqrt(x^2 + eps^2)`` (stresses in Pa, ``eps = stress_eps``
    is 0.1 MPa), so components that vanish by symmetry keep a derivative.  Also the
    stress at the outer face of each PZT layer at the patch ends (laminate strain,
    ``E_p (N/EA + M z/EI)`` with the moment interpolated linearly along the element).

    Returns:
        dict with ``displacement`` (3, 3): node-1 translation (m) per load case (rows x, y, z);
        ``deflection`` (3,): its magnitude per load case; ``stress`` (3, n_el, 2) von Mises (Pa);
        ``pzt_stress`` (3, n_pzt_el, 2) (Pa); ``end_forces`` (3, n_el, 12) local end forces.
    """
    model = model if model is not None else design_model(design, 1)
    data = model.fe.data
    msh = mesh(design.n_sub)
    cmap = constraint_map(msh)
    node1 = cmap.master_dofs[:3]
    n_red = model.fe.K.shape[0]
    f = jnp.zeros((n_red, 3), dtype=model.fe.K.dtype).at[node1, np.arange(3)].set(load)
    q = jnp.linalg.solve(model.fe.K, f)  # (n_red, 3)
    disp = q[node1, :].T  # (load case, xyz)
    qf = model.fe.T @ q  # (n_full, 3)
    dofs = (6 * msh.conn[:, :, None] + np.arange(6)[None, None, :]).reshape(msh.n_elements, 12)

    def local_forces(L, base, patch, a, b, R, qe):
        k, _ = element_matrices(L, base, patch, a, b)
        return k @ (transform(R) @ qe)

    qe = jnp.transpose(qf[dofs], (2, 0, 1))  # (3, n_el, 12)
    fl = jax.vmap(lambda q_: jax.vmap(local_forces)(data["L"], data["base"], data["patch"], data["a"],
                                                    data["b"], data["R"], q_))(qe)
    beam0 = msh.beam - 1
    bw = design.sections.width[beam0]
    hh = design.sections.thickness[beam0]
    area = bw * hh
    zy = bw * hh**2 / 6.0
    zz = hh * bw**2 / 6.0
    zt = bw**2 * hh**2 / (3.0 * bw + 1.8 * hh)
    ends = jnp.stack([fl[..., 0:6], fl[..., 6:12]], axis=2)  # (3, n_el, 2, 6)
    e = stress_eps
    sig = (_smabs(ends[..., 0] / area[None, :, None], e) + _smabs(ends[..., 4] / zy[None, :, None], e)
           + _smabs(ends[..., 5] / zz[None, :, None], e))
    tau = _smabs(ends[..., 3] / zt[None, :, None], e)
    vm = jnp.sqrt(sig**2 + 3.0 * tau**2)
    # PZT layers: laminate strain at the outer face at the patch ends
    pidx = np.array([i for i in range(msh.n_elements) if int(msh.beam[i]) in PIEZO_BEAMS])
    pair = np.array([PIEZO_BEAMS.index(int(msh.beam[i])) for i in pidx])
    L = data["L"][pidx]
    ea = data["base"].EA[pidx] + data["patch"].EA[pidx]
    eiy = data["base"].EIy[pidx] + data["patch"].EIy[pidx]
    eiz = data["base"].EIz[pidx] + data["patch"].EIz[pidx]
    zf = hh[pidx] / 2 + design.piezo.thickness[pair]
    yf = bw[pidx] / 2
    ep = design.pzt.E
    fp = fl[:, pidx, :]
    # internal forces at x: linear between -f_i (end i) and +f_j (end j)
    out = []
    for x in (data["a"][pidx], data["b"][pidx]):
        t = x / L
        n_int = (1 - t) * (-fp[..., 0]) + t * fp[..., 6]
        my = (1 - t) * (-fp[..., 4]) + t * fp[..., 10]
        mz = (1 - t) * (-fp[..., 5]) + t * fp[..., 11]
        strain = _smabs(n_int / ea, e / ep) + _smabs(my * zf / eiy, e / ep) + _smabs(mz * yf / eiz, e / ep)
        out.append(ep * strain)
    pzt = jnp.stack(out, axis=-1)
    # the magnitude with a zero-safe derivative: with a launch lock the load is 0 and so is every
    # displacement, where sqrt's derivative is infinite (and inf * 0 a NaN gradient)
    d2 = jnp.sum(disp**2, axis=1)
    pos = d2 > 0
    defl = jnp.where(pos, jnp.sqrt(jnp.where(pos, d2, 1.0)), 0.0)
    return dict(displacement=disp, deflection=defl, stress=vm, pzt_stress=pzt, end_forces=fl)
