"""Piezoelectric actuators and sensors (paper Sec. 3.2-3.3, Eq. 22-38).

Each horizontal beam of Table 1 carries a PZT layer on each face over the
patch ``[a, b]``: the **upper** layer actuates, the **lower** layer senses.

Actuator (converse effect, Eq. 30-35).  A voltage V across a layer of
thickness h_p gives the free strain ``Lambda = d31 V / h_p`` (Eq. 30-31).  The
bonded layer's stress is ``sigma = E_p (eps - Lambda)``; the piezo part of the
virtual work of the internal stresses is

    dW = int_a^b int_layer b E_p Lambda d(eps) dz dx,   eps = u' - z w''

    = N_p [du(b) - du(a)] - N_p z_p [dw'(b) - dw'(a)],

with ``N_p = b E_p d31 V`` (Eq. 35) and the layer's centroid height
``z_p = h_b/2 + h_p/2``.  The actuator is therefore *exactly* a pair of equal
and opposite axial forces ``N_p`` and a pair of equal and opposite bending
moments ``M_p = N_p z_p`` (Eq. 34) at the patch ends, in the beam's
thickness plane (local x-z, ``w' = -theta_y``).  Eq. 38 of the paper places
its two terms on the translational positions 1 and 3 of ``[w1, th1, w2, th2]``;
a uniform layer cannot produce net transverse forces, so the end-moment form
is used here.  The paper's moment arm is the outer face, ``zbar = h_b/2 + h_p``
(Eq. 34); the derivation above gives the layer centroid: 3.0 mm vs 3.5 mm for
Table 2 (``moment_arm="paper"`` selects the paper's value).

Sensor (direct effect, Eq. 22-29).  With electrodes on the lower layer
(``z_s = -z_p``) and ``e31 = d31 E_p`` (Eq. 24), the collected charge is

    Q = b e31 int_a^b (u' - z_s w'') dx = b e31 [(u(b) - u(a)) + z_p (w'(b) - w'(a))],

and the signal conditioner outputs ``V_s = -G_c dQ/dt`` (Eq. 25-28): the
sensor measures the difference of the end rotation *rates* (Eq. 29) plus an
axial-stretch-rate term.  The sign: the lower layer strains opposite to the
upper one in bending, so the sensing electrodes are wired with reversed
polarity (the minus sign) to make each pair collocated with a *positive*
sign in bending -- ``y_i ~ +c h_i^T q_dot`` with ``c > 0`` -- so that direct
velocity feedback ``u = -g y`` with ``g > 0`` adds damping.  Both maps are linear in the nodal DOF and are
returned as matrices on the constrained DOF.

Layouts (``design.piezo.layout``, static; docs/realistic_loop.md).  Write
``e_up = du - z_p dw`` and ``e_lo = du + z_p dw`` for the strain integrals of the
upper and lower faces, ``s = design.piezo.split`` for the sensor's share of the
strip width, ``N_p = b E_p d31`` and ``c_s = b e31``:

=========================  ==============================  ==============================
layout                     actuator (per volt)             sensor (charge, sign-fixed)
=========================  ==============================  ==============================
``opposite_face``          ``N_p e_up``                    ``-c_s e_lo``
``same_face_split``        ``(1 - s) N_p e_up``            ``s c_s e_up``
``bimorph_differential``   ``(1 - s) N_p (e_up - e_lo)``   ``s c_s (e_up - e_lo)``
=========================  ==============================  ==============================

``opposite_face`` (the paper's) is collocated in bending (``-z_p dw`` in both) but
*anti*-collocated in the axial part (``+du`` vs ``-du``): continuous direct velocity
feedback is not guaranteed stable.  In both split layouts the sensor vector is a
positive multiple of the actuator vector (``sen = [s e31 / ((1 - s) E_p d31)] act``),
so ``B^T`` and ``C`` are proportional and ``C B`` of the modal plant is symmetric PSD:
direct velocity feedback is passive on any truncation.  ``bimorph_differential`` has
no axial part at all (a pure moment ``2 (1 - s) N_p z_p`` per volt).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..design import PIEZO_LAYOUTS as LAYOUTS
from ..errors import ConfigError, DesignError
from .frame import element_data, mesh, patch_end_vectors, transform

__all__ = ["actuator_matrix", "sensor_matrix", "piezo_maps", "piezo_vectors", "element_piezo_vectors", "LAYOUTS"]

def element_piezo_vectors(L, a, b):
    """Local 12-vectors ``(du, dw)`` with ``du . q = u(b) - u(a)`` and ``dw . q = w'(b) - w'(a)``.

    ``q`` is the element's local DOF vector (Eq. 1 order), w the deflection along
    local z (``w' = -theta_y``), ``0 <= a <= b <= L`` the patch ends (m).
    The actuator load per volt is ``N_p (du - z_p dw)``, the sensor charge per unit
    displacement ``b e31 (du + z_p dw)`` (module docstring).  The Euler-Bernoulli
    element's fields: :func:`jaxplat.structure.frame.patch_end_vectors` without sections.
    """
    return patch_end_vectors(L, None, None, a, b)


def piezo_vectors(design, moment_arm: str = "centroid", data: dict | None = None):
    """Unit generalised vectors of every pair on the unconstrained DOF.

    ``data``: the design's :func:`jaxplat.structure.frame.element_data` when the caller has
    it already (e.g. ``FEModel.data``; built here otherwise), so a plant builds it once.

    Returns:
        ``(act, sen)``, both (n_full, n_pairs):
        ``act[:, i]`` is the nodal load of actuator i per volt (N/V, N m/V),
        ``sen[:, i]`` maps nodal displacements to sensor i's (sign-reversed) charge (C/m, C/rad).
    """
    if moment_arm not in ("centroid", "paper"):
        raise ConfigError(f"moment_arm must be 'centroid' or 'paper', got {moment_arm!r}")
    data = element_data(design) if data is None else data
    msh = data["mesh"] if "mesh" in data else mesh(design.n_sub)
    pz = design.pzt
    beams = tuple(design.piezo.beams)
    pair_of_beam = {bm: i for i, bm in enumerate(beams)}
    n_pairs = len(beams)
    el = np.array([i for i in range(msh.n_elements) if int(msh.beam[i]) in pair_of_beam])
    pair = np.array([pair_of_beam[int(msh.beam[i])] for i in el])
    hb = design.sections.thickness[np.array(beams) - 1][pair]
    hp = design.piezo.thickness[pair]
    bw = design.sections.width[np.array(beams) - 1][pair]
    zp = hb / 2 + (hp / 2 if moment_arm == "centroid" else hp)
    Np = bw * pz.E * pz.d31  # axial force per volt, N/V
    e31 = pz.d31 * pz.E

    layout = design.piezo.layout
    if layout not in LAYOUTS:
        raise DesignError(f"design.piezo.layout must be one of {LAYOUTS}, got {layout!r}")
    s = design.piezo.split

    def one(L, base, patch, a, b, R, zp_, Np_, bw_):
        # the element's own fields: Hermite for Euler-Bernoulli, the exact static shapes of
        # the Timoshenko element (statically exact patch-end loads there)
        du, dw = patch_end_vectors(L, base, patch, a, b)
        T = transform(R)
        if layout == "opposite_face":
            act = Np_ * (du - zp_ * dw)
            sen = -bw_ * e31 * (du + zp_ * dw)  # reversed electrode polarity (module docstring)
        else:
            upper = du - zp_ * dw  # strain integral of the upper face (z = +z_p)
            lower = du + zp_ * dw  # ... of the lower face (z = -z_p)
            if layout == "same_face_split":
                act = (1 - s) * Np_ * upper
                sen = s * bw_ * e31 * upper
            else:  # bimorph_differential: faces driven +V / -V, strips read upper - lower
                act = (1 - s) * Np_ * (upper - lower)
                sen = s * bw_ * e31 * (upper - lower)
        return T.T @ act, T.T @ sen

    base_el = jax.tree_util.tree_map(lambda x: x[el], data["base"])
    patch_el = jax.tree_util.tree_map(lambda x: x[el], data["patch"])
    act_e, sen_e = jax.vmap(one)(data["L"][el], base_el, patch_el, data["a"][el], data["b"][el], data["R"][el],
                                 zp, Np, bw)
    dofs = (6 * msh.conn[el][:, :, None] + np.arange(6)[None, None, :]).reshape(len(el), 12)
    act = jnp.zeros((msh.n_dof, n_pairs), dtype=act_e.dtype)
    sen = jnp.zeros((msh.n_dof, n_pairs), dtype=act_e.dtype)
    act = act.at[dofs, pair[:, None]].add(act_e)
    sen = sen.at[dofs, pair[:, None]].add(sen_e)
    return act, sen


def piezo_maps(design, T, moment_arm: str = "centroid", data: dict | None = None):
    """``(h, P)``: :func:`actuator_matrix` and :func:`sensor_matrix` from one
    :func:`piezo_vectors` (``data`` as there)."""
    act, sen = piezo_vectors(design, moment_arm, data)
    return T.T @ act, design.piezo.gc * (T.T @ sen)


def actuator_matrix(design, T, moment_arm: str = "centroid", data: dict | None = None):
    """Actuator influence h on the constrained DOF (n_red, n_pairs), N/V (Eq. 37, 45).

    Args:
        design: the platform.
        T: (n_full, n_red) constraint transformation from :func:`jaxplat.structure.constraints.constrain`.
        data: as in :func:`piezo_vectors`.
    """
    return piezo_maps(design, T, moment_arm, data)[0]


def sensor_matrix(design, T, moment_arm: str = "centroid", data: dict | None = None):
    """Sensor map P on the constrained DOF (n_red, n_pairs) (Eq. 29, 47).

    Sensor i's voltage is ``y_i = G_c * P[:, i] . q_dot`` (V) with q the constrained DOF.
    The signal-conditioning gain G_c is ``design.piezo.gc`` (V per A).
    """
    return piezo_maps(design, T, moment_arm, data)[1]
