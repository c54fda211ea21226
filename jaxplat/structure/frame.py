"""Space-frame finite elements and assembly (paper Sec. 3.1, Eq. 1-20).

* 12-DOF Euler-Bernoulli space-frame element (Eq. 1), local DOF order
  ``[u1, v1, w1, thx1, thy1, thz1, u2, v2, w2, thx2, thy2, thz2]``: axial,
  torsion and two bending planes, consistent mass (rotary inertia of the
  cross-section neglected, as in Euler-Bernoulli theory).  This is
  ``Design.beam_theory = "euler_bernoulli"``.
* 12-DOF Timoshenko space-frame element (``beam_theory = "timoshenko"``, the default): shear
  deformation (shear rigidity ``k G A`` per plane) and rotary inertia (Eq. 15-16
  keep it), built from the element's exact static deflection shapes (flexibility
  formulation, derivation at :func:`_timoshenko_matrices`).  For a uniform section
  it is Przemieniecki's element; for a partially covered piezo element the
  sections are piecewise constant and the element equals three sub-elements split
  at the patch ends with the two inner nodes statically condensed (exact
  stiffness, Guyan-consistent mass), whatever ``n_sub``.  Zero-length pieces
  contribute nothing, so full coverage needs no special case.
* The laminated piezo beam (Eq. 6-20): an aluminium base with a PZT layer on
  each face over the patch ``[a, b]`` of the element.  The section rigidities
  are piecewise constant along the element, and the element matrices are
  integrated exactly segment by segment (Gauss-Legendre, 4 points per
  segment, exact for the cubic-Hermite integrands), so patch extent and
  position are differentiable design variables.  With full coverage this is
  exactly Eq. 9-17.  (Euler-Bernoulli: the cubic field of one element spans the
  whole element, so partial coverage is stiffer than the true stepped beam.)
* Rotation to global axes by ``K_es = T^T K_el T`` (Eq. 2-4), local axes from
  each element's orientation vector ``vecxz`` (local x from node i to node j,
  local z in the plane of x and vecxz).
* Assembly by scatter-add (jit/vmap/grad friendly).

Units: SI throughout (m, N, kg, Pa).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..design import N_ELEMENTS, N_FOLDED, PIEZO_BEAMS, Design

__all__ = [
    "Mesh",
    "SectionProps",
    "TimoshenkoSection",
    "section_data",
    "patch_end_vectors",
    "mesh",
    "node_coordinates",
    "section_properties",
    "element_matrices",
    "local_frame",
    "transform",
    "assemble",
    "assemble_elements",
]

_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(4)


# --------------------------------------------------------------------------- topology
@dataclasses.dataclass(frozen=True)
class Mesh:
    """Static topology of the (possibly subdivided) frame.

    Attributes:
        n_nodes: total nodes (25 paper nodes first, then interior nodes of subdivided beams).
        conn: (n_el, 2) 0-based node indices of each finite element.
        beam: (n_el,) paper element number (1..20) each finite element belongs to.
        seg: (n_el,) index of the finite element inside its beam (0..n_sub-1).
        n_sub: elements per beam.
    """

    n_nodes: int
    conn: np.ndarray
    beam: np.ndarray
    seg: np.ndarray
    n_sub: int

    @property
    def n_elements(self) -> int:
        return self.conn.shape[0]

    @property
    def n_dof(self) -> int:
        return 6 * self.n_nodes


def _paper_connectivity():
    """Paper element e (1..20) -> (node_i, node_j), 1-based (module docstring of design.py)."""
    conn = {}
    for k in range(N_FOLDED):
        conn[1 + k] = (2 + k, 6 + k)
        conn[5 + k] = (6 + k, 10 + k)
        conn[9 + k] = (10 + k, 14 + k)
        conn[13 + k] = (14 + k, 18 + k)
        conn[17 + k] = (18 + k, 22 + k)
    return conn


def mesh(n_sub: int = 1) -> Mesh:
    """Topology with every beam split into ``n_sub`` equal elements."""
    conn0 = _paper_connectivity()
    n_nodes = 25
    conn, beam, seg = [], [], []
    for e in range(1, N_ELEMENTS + 1):
        i, j = conn0[e]
        chain = [i - 1]
        for _ in range(n_sub - 1):
            chain.append(n_nodes)
            n_nodes += 1
        chain.append(j - 1)
        for s in range(n_sub):
            conn.append((chain[s], chain[s + 1]))
            beam.append(e)
            seg.append(s)
    return Mesh(n_nodes, np.array(conn, dtype=np.int32), np.array(beam), np.array(seg), n_sub)


def _fold_directions(design: Design):
    g = design.geometry
    theta = jnp.arange(N_FOLDED, dtype=g.radius.dtype) * (jnp.pi / 2)
    radial = jnp.stack([jnp.cos(theta), jnp.sin(theta), jnp.zeros_like(theta)], axis=1)
    ang = theta + g.fold_angle
    fold = jnp.stack([jnp.cos(ang), jnp.sin(ang), jnp.zeros_like(ang)], axis=1)
    return radial, fold


def node_coordinates(design: Design, msh: Mesh | None = None) -> jax.Array:
    """Global node coordinates (n_nodes, 3), m.  The base (nodes 22-25) is at z = 0.

    Folded beam k: top node at ``radius_k * e_k`` (e_k radial at azimuth k*90 deg),
    then down ``Lv1``, along the fold direction ``d_k`` by ``Lh1``, down ``Lv2``,
    back along ``-d_k`` by ``Lh2``, down ``Lv3`` to the base.  Node 1 sits on
    the axis, ``rwa_height`` above the tops.  Interior nodes of subdivided beams
    are equally spaced.
    """
    msh = msh or mesh(design.n_sub)
    g = design.geometry
    radial, fold = _fold_directions(design)
    ez = jnp.array([0.0, 0.0, 1.0], dtype=g.radius.dtype)
    lv, lh = g.vertical_lengths, g.horizontal_lengths
    height = jnp.sum(lv, axis=1)  # (4,)
    top = g.radius[:, None] * radial + height[:, None] * ez
    n6 = top - lv[:, 0:1] * ez
    n10 = n6 + lh[:, 0:1] * fold
    n14 = n10 - lv[:, 1:2] * ez
    n18 = n14 - lh[:, 1:2] * fold
    n22 = n18 - lv[:, 2:3] * ez
    # node 1 above the mean top height (all equal for a symmetric design)
    n1 = (jnp.mean(height) + g.rwa_height) * ez
    paper = jnp.concatenate([n1[None], top, n6, n10, n14, n18, n22], axis=0)  # (25, 3)
    if msh.n_sub == 1:
        return paper
    # interior nodes, in the order mesh() created them
    conn0 = _paper_connectivity()
    extra = []
    for e in range(1, N_ELEMENTS + 1):
        i, j = conn0[e]
        for s in range(1, msh.n_sub):
            t = s / msh.n_sub
            extra.append((1 - t) * paper[i - 1] + t * paper[j - 1])
    return jnp.concatenate([paper, jnp.stack(extra)], axis=0)


# --------------------------------------------------------------------------- sections
class SectionProps(NamedTuple):
    """Section rigidities and inertias per unit length (arrays, one entry per element).

    EA (N), EIy (N m^2, bending about local y: deflection w along local z),
    EIz (N m^2, about local z: deflection v along local y), GJ (N m^2),
    rhoA (kg/m), rhoJ (kg m, polar mass moment of inertia per length).
    """

    EA: jax.Array
    EIy: jax.Array
    EIz: jax.Array
    GJ: jax.Array
    rhoA: jax.Array
    rhoJ: jax.Array


#: :class:`SectionProps` plus the shear and rotary-inertia terms of the Timoshenko element
#: (its fields first, then these).
TimoshenkoSection = NamedTuple("TimoshenkoSection", [*SectionProps.__annotations__.items(), ("GAy", jax.Array),
                                                     ("GAz", jax.Array), ("rhoIy", jax.Array), ("rhoIz", jax.Array)])
TimoshenkoSection.__doc__ = """:class:`SectionProps` plus the shear and rotary-inertia terms of the Timoshenko element.

    The first six fields are those of :class:`SectionProps` (same names, order, units);
    then GAy (N, shear rigidity ``k G A`` for shear along local y, pairs with EIz),
    GAz (N, along local z, pairs with EIy), rhoIy and rhoIz (kg m, rotary mass moment
    of inertia per length about local y and z).  :func:`element_matrices` uses the
    Timoshenko element when it is given this type.
    """


def _torsion_constant(b, h):
    """Saint-Venant torsion constant of a b x h rectangle (Roark's series approximation)."""
    lo = jnp.minimum(b, h)
    hi = jnp.maximum(b, h)
    r = lo / hi
    return hi * lo**3 * (1.0 / 3.0 - 0.21 * r * (1.0 - r**4 / 12.0))


def section_properties(design: Design):
    """Base section of each of the 20 beams and the increment of its PZT patch.

    Returns:
        ``(base, patch)``: two :class:`SectionProps` with (20,) entries.  ``patch`` is
        what the two PZT layers (one per face, thickness h_p, width b) add where they
        cover the beam (zero on beams without piezo pairs).  Laminate (Eq. 8-11):
        ``EIy = b [E_b h_b^3/12 + (2/3) E_p ((h_b/2+h_p)^3 - (h_b/2)^3)]``,
        ``EA = b (E_b h_b + 2 E_p h_p)``.  Torsion of the laminate uses the
        rectangle's torsion constant of the total thickness with the shear modulus
        weighted by the z^2 moment of each layer.  With
        ``design.beam_theory == "timoshenko"`` both are :class:`TimoshenkoSection`:
        shear rigidity ``k G A`` of the aluminium plus ``k G_p A_p`` of the layers
        (k = ``sections.shear_coef``, the same for the laminate: an approximation,
        the layers are stiff in shear), rotary inertias ``rho I`` of each material.
    """
    al, pz = design.aluminium, design.pzt
    b, h = design.sections.width, design.sections.thickness
    area = b * h
    Iy = b * h**3 / 12.0
    Iz = h * b**3 / 12.0
    J = _torsion_constant(b, h)
    base = SectionProps(
        EA=al.E * area, EIy=al.E * Iy, EIz=al.E * Iz, GJ=al.G * J,
        rhoA=al.rho * area, rhoJ=al.rho * (Iy + Iz),
    )
    idx = np.array([e - 1 for e in design.piezo.beams])
    hp = design.piezo.thickness
    bp, hb = b[idx], h[idx]
    ht = hb + 2 * hp
    ap = 2 * bp * hp
    Iyp = (2.0 / 3.0) * bp * ((hb / 2 + hp) ** 3 - (hb / 2) ** 3)
    Izp = 2 * hp * bp**3 / 12.0
    Jt = _torsion_constant(bp, ht)
    g_eff = (al.G * hb**3 + pz.G * (ht**3 - hb**3)) / ht**3
    dGJ = g_eff * Jt - al.G * J[idx]
    zeros = jnp.zeros_like(b)
    patch = SectionProps(
        EA=zeros.at[idx].set(pz.E * ap),
        EIy=zeros.at[idx].set(pz.E * Iyp),
        EIz=zeros.at[idx].set(pz.E * Izp),
        GJ=zeros.at[idx].set(dGJ),
        rhoA=zeros.at[idx].set(pz.rho * ap),
        rhoJ=zeros.at[idx].set(pz.rho * (Iyp + Izp)),
    )
    if design.beam_theory != "timoshenko":
        return base, patch
    k = design.sections.shear_coef
    gab = k * al.G * area
    base = TimoshenkoSection(*base, GAy=gab, GAz=gab, rhoIy=al.rho * Iy, rhoIz=al.rho * Iz)
    gap = zeros.at[idx].set(k[idx] * pz.G * ap)
    patch = TimoshenkoSection(*patch, GAy=gap, GAz=gap, rhoIy=zeros.at[idx].set(pz.rho * Iyp),
                              rhoIz=zeros.at[idx].set(pz.rho * Izp))
    return base, patch


# --------------------------------------------------------------------------- element
def hermite(x, L):
    """The cubic Hermite shape functions of a beam element of length ``L`` at ``x`` (m from node i).

    Order ``(v_i, theta_i, v_j, theta_j)``: ``v = N @ [v_i, theta_i, v_j, theta_j]``.  The
    one implementation of the element's bending shapes (element matrices, the piezo
    slopes, the plotted deformed shapes).

    Returns:
        ``(N, dN, d2N)``: values, slopes (1/m) and curvatures (1/m^2), each ``(4,) + x.shape``.
    """
    xi = x / L
    n = jnp.stack([1 - 3 * xi**2 + 2 * xi**3, L * (xi - 2 * xi**2 + xi**3),
                   3 * xi**2 - 2 * xi**3, L * (-(xi**2) + xi**3)])
    d1 = jnp.stack([(-6 * xi + 6 * xi**2) / L, 1 - 4 * xi + 3 * xi**2, (6 * xi - 6 * xi**2) / L,
                    -2 * xi + 3 * xi**2])
    d2 = jnp.stack([(-6 + 12 * xi) / L**2, (-4 + 6 * xi) / L, (6 - 12 * xi) / L**2, (-2 + 6 * xi) / L])
    return n, d1, d2


def _segment_integrals(L, x0, x1):
    """Integrals over [x0, x1] of N^T N (Hermite), N''^T N'' (Hermite) and Nu^T Nu (linear)."""
    half = 0.5 * (x1 - x0)
    xs = x0 + half * (jnp.asarray(_GAUSS_X, dtype=L.dtype) + 1.0)
    ws = half * jnp.asarray(_GAUSS_W, dtype=L.dtype)
    n, _, d2 = jax.vmap(hermite, in_axes=(0, None))(xs, L)  # (4 pts, 4)
    nn = jnp.einsum("g,gi,gj->ij", ws, n, n)
    bb = jnp.einsum("g,gi,gj->ij", ws, d2, d2)
    lin = jnp.stack([1 - xs / L, xs / L], axis=1)
    ll = jnp.einsum("g,gi,gj->ij", ws, lin, lin)
    return nn, bb, ll, x1 - x0


# DOF maps inside the 12-vector
_U = np.array([0, 6])
_TX = np.array([3, 9])
_V = np.array([1, 5, 7, 11])  # v, thz: v' = thz
_W = np.array([2, 4, 8, 10])  # w, thy: w' = -thy
_WSIGN = np.array([1.0, -1.0, 1.0, -1.0])


def element_matrices(L, base: SectionProps, patch: SectionProps, a, b):
    """Local 12x12 stiffness and consistent mass of one (laminated) element.

    Args:
        L: element length, m.
        base: scalar :class:`SectionProps` of the bare section.
        patch: scalar :class:`SectionProps` increment where the PZT patch covers.
        a, b: patch ends measured from node i, ``0 <= a <= b <= L`` (m).

    Returns:
        ``(K, M)`` in local coordinates (Eq. 1 DOF order), both (12, 12).

    The theory follows the section type: :class:`TimoshenkoSection` gives the
    Timoshenko element (:func:`_timoshenko_matrices`), :class:`SectionProps` the
    Euler-Bernoulli one below.
    """
    if isinstance(base, TimoshenkoSection):
        return _timoshenko_matrices(L, base, patch, a, b)
    segs = [(jnp.zeros_like(L), a, 0.0), (a, b, 1.0), (b, L, 0.0)]
    K = jnp.zeros((12, 12), dtype=L.dtype)
    M = jnp.zeros((12, 12), dtype=L.dtype)
    for x0, x1, on in segs:
        p = jax.tree_util.tree_map(lambda s, d, on=on: s + on * d, base, patch)
        nn, bb, ll, length = _segment_integrals(L, x0, x1)
        # axial and torsion: linear shape functions, constant strain 1/L
        kax = p.EA * length / L**2 * jnp.array([[1.0, -1.0], [-1.0, 1.0]], dtype=L.dtype)
        ktx = p.GJ * length / L**2 * jnp.array([[1.0, -1.0], [-1.0, 1.0]], dtype=L.dtype)
        K = K.at[np.ix_(_U, _U)].add(kax)
        K = K.at[np.ix_(_TX, _TX)].add(ktx)
        K = K.at[np.ix_(_V, _V)].add(p.EIz * bb)
        sw = jnp.asarray(_WSIGN, dtype=L.dtype)
        K = K.at[np.ix_(_W, _W)].add(p.EIy * bb * sw[:, None] * sw[None, :])
        M = M.at[np.ix_(_U, _U)].add(p.rhoA * ll)
        M = M.at[np.ix_(_TX, _TX)].add(p.rhoJ * ll)
        M = M.at[np.ix_(_V, _V)].add(p.rhoA * nn)
        M = M.at[np.ix_(_W, _W)].add(p.rhoA * nn * sw[:, None] * sw[None, :])
    return K, M


# ------------------------------------------------------------ Timoshenko element
def _cum(x, lo, hi, c, n):
    """``int_0^x c(s) s^n ds`` for c piecewise constant (c[k] on [lo[k], hi[k]]); x (P,) -> (P,)."""
    t = jnp.clip(x[:, None], lo[None, :], hi[None, :])
    return jnp.sum(c[None, :] * (t ** (n + 1) - lo[None, :] ** (n + 1)), axis=1) / (n + 1)


def _rod_shapes(x, lo, hi, L, c):
    """Exact static axial (or torsion) shapes, compliance ``c = 1/EA`` per piece: (P, 2), stiffness."""
    g = _cum(x, lo, hi, c, 0)
    gl = jnp.sum(c * (hi - lo))
    return jnp.stack([1.0 - g / gl, g / gl], axis=1), 1.0 / gl


def _bending_shapes(x, lo, hi, L, cb, cs):
    """Exact static bending shapes in one plane, DOF ``[w1, psi1, w2, psi2]``.

    ``cb = 1/EI``, ``cs = 1/(k G A)`` per piece.  Returns ``(Nw, Npsi, K)``: (P, 4),
    (P, 4) deflection and section-rotation shapes at x, and the (4, 4) stiffness.
    """
    # tip flexibility of the cantilever clamped at node 1 (closed form per piece)
    f11 = jnp.sum(cb * ((L - lo) ** 3 - (L - hi) ** 3) / 3.0 + cs * (hi - lo))
    f12 = jnp.sum(cb * ((L - lo) ** 2 - (L - hi) ** 2) / 2.0)
    f22 = jnp.sum(cb * (hi - lo))
    det = f11 * f22 - f12 * f12
    finv = jnp.stack([jnp.stack([f22, -f12]), jnp.stack([-f12, f11])]) / det
    one, zero = jnp.ones_like(L), jnp.zeros_like(L)
    gam = jnp.stack([jnp.stack([-one, -L, one, zero]), jnp.stack([zero, -one, zero, one])])
    S = finv @ gam  # (2, 4): tip force P and tip moment Q per unit nodal DOF
    K = gam.T @ S
    a0, a1, a2 = (_cum(x, lo, hi, cb, n) for n in range(3))
    s0 = _cum(x, lo, hi, cs, 0)
    e1 = jnp.zeros(4, dtype=L.dtype).at[0].set(1.0)
    e2 = jnp.zeros(4, dtype=L.dtype).at[1].set(1.0)
    npsi = e2[None, :] + (L * a0 - a1)[:, None] * S[0][None, :] + a0[:, None] * S[1][None, :]
    nw = (e1[None, :] + x[:, None] * e2[None, :]
          + (x * L * a0 - (x + L) * a1 + a2 + s0)[:, None] * S[0][None, :]
          + (x * a0 - a1)[:, None] * S[1][None, :])
    return nw, npsi, K


def _pieces(L, base, patch, a, b):
    """Piece bounds (3,) and section fields per piece (3,) of an element covered on [a, b]."""
    lo = jnp.stack([jnp.zeros_like(L), a, b])
    hi = jnp.stack([a, b, L])
    on = jnp.asarray([0.0, 1.0, 0.0], dtype=L.dtype)
    sec = jax.tree_util.tree_map(lambda s, d: s + on * d, base, patch)
    return lo, hi, sec


def _timoshenko_matrices(L, base, patch, a, b):
    """Local 12x12 ``(K, M)`` of the Timoshenko element (flexibility formulation).

    Derivation (one bending plane, deflection w, section rotation psi, no load between
    the nodes).  Equilibrium gives a constant shear V and a linear moment; for the
    cantilever clamped at node 1 with tip force P and moment Q: ``V = P``,
    ``M(x) = P (L - x) + Q``.  The constitutive laws ``psi' = M / EI`` and
    ``w' - psi = V / (k G A)`` integrate (piecewise-constant EI, kGA) to

        psi(x) = psi1 + P (L A0 - A1) + Q A0,
        w(x)   = w1 + psi1 x + P (x L A0 - (x + L) A1 + A2 + S0) + Q (x A0 - A1),

    with ``An(x) = int_0^x s^n / EI ds`` and ``S0(x) = int_0^x ds / kGA``.  At x = L
    this is the flexibility ``F`` of the deformation ``d = Gamma q =
    [w2 - w1 - psi1 L, psi2 - psi1]`` (rigid-body motions give d = 0), so
    ``K = Gamma^T F^-1 Gamma``: the exact stiffness of the stepped Timoshenko beam
    (six rigid modes by construction; no shear locking, as nothing is interpolated).
    The fields above with ``[P, Q] = F^-1 Gamma q`` are the exact static shapes; the
    consistent mass ``int rhoA Nw^T Nw + rhoI Npsi^T Npsi`` over them is exact with 4
    Gauss points per piece (w is cubic on a piece).  For one uniform piece K and M are
    Przemieniecki's (``Phi = 12 EI / (k G A L^2)``); for three pieces they are the
    three sub-elements split at [a, b] with the inner nodes statically condensed.
    Axial and torsion: ``u(x) = u1 + (u2 - u1) g(x)/g(L)``, ``g = int_0^x ds/EA``.
    Every piece integral is linear in the piece length, so a zero-length piece (full
    or no coverage) contributes exactly zero and all derivatives stay finite.
    """
    lo, hi, sec = _pieces(L, base, patch, a, b)
    half = 0.5 * (hi - lo)
    gx = jnp.asarray(_GAUSS_X, dtype=L.dtype)
    x = (lo[:, None] + half[:, None] * (gx[None, :] + 1.0)).reshape(-1)
    w = (half[:, None] * jnp.asarray(_GAUSS_W, dtype=L.dtype)[None, :]).reshape(-1)

    def rep(v):  # per-piece value at each Gauss point
        return jnp.repeat(v, _GAUSS_X.size)

    K = jnp.zeros((12, 12), dtype=L.dtype)
    M = jnp.zeros((12, 12), dtype=L.dtype)
    for dofs, stiff, inertia in ((_U, sec.EA, sec.rhoA), (_TX, sec.GJ, sec.rhoJ)):
        n, k = _rod_shapes(x, lo, hi, L, 1.0 / stiff)
        K = K.at[np.ix_(dofs, dofs)].add(k * jnp.array([[1.0, -1.0], [-1.0, 1.0]], dtype=L.dtype))
        M = M.at[np.ix_(dofs, dofs)].add(jnp.einsum("p,pi,pj->ij", w * rep(inertia), n, n))
    sw = jnp.asarray(_WSIGN, dtype=L.dtype)
    for dofs, ei, ga, ri, sign in ((_V, sec.EIz, sec.GAy, sec.rhoIz, jnp.ones_like(sw)),
                                   (_W, sec.EIy, sec.GAz, sec.rhoIy, sw)):
        nw, npsi, k = _bending_shapes(x, lo, hi, L, 1.0 / ei, 1.0 / ga)
        m = (jnp.einsum("p,pi,pj->ij", w * rep(sec.rhoA), nw, nw)
             + jnp.einsum("p,pi,pj->ij", w * rep(ri), npsi, npsi))
        s2 = sign[:, None] * sign[None, :]
        K = K.at[np.ix_(dofs, dofs)].add(k * s2)
        M = M.at[np.ix_(dofs, dofs)].add(m * s2)
    return K, M


def patch_end_vectors(L, base, patch, a, b):
    """Local 12-vectors ``(du, dpsi)``: ``du . q = u(b) - u(a)``, ``dpsi . q = w'(b) - w'(a)``.

    Args as :func:`element_matrices`.  The fields are the element's own interpolation:
    the cubic Hermite / linear fields of the Euler-Bernoulli element
    (:class:`SectionProps`; the same numbers as :func:`jaxplat.structure.piezo.element_piezo_vectors`) or the exact static shapes of the
    Timoshenko element (:class:`TimoshenkoSection`; ``dpsi`` is then the change of the
    section rotation psi, ``w' = psi`` without shear).  w is the deflection along local
    z (``psi = -theta_y``).  Loads applied through these vectors at the patch ends are
    what the statically condensed inner nodes would receive, so a piezo actuator
    ``N_p (du - z_p dpsi)`` is statically exact on the Timoshenko element.
    """
    x = jnp.stack([a, b])
    if isinstance(base, TimoshenkoSection):
        lo, hi, sec = _pieces(L, base, patch, a, b)
        n, _ = _rod_shapes(x, lo, hi, L, 1.0 / sec.EA)
        _, npsi, _ = _bending_shapes(x, lo, hi, L, 1.0 / sec.EIy, 1.0 / sec.GAz)
    else:
        xi = x / L
        n = jnp.stack([1 - xi, xi], axis=1)
        npsi = hermite(x, L)[1].T  # (2, 4) Hermite slopes at a, b
    du = jnp.zeros(12, dtype=L.dtype).at[_U].set(n[1] - n[0])
    dpsi = jnp.zeros(12, dtype=L.dtype).at[_W].set((npsi[1] - npsi[0]) * jnp.asarray(_WSIGN, dtype=L.dtype))
    return du, dpsi


def local_frame(xi, xj, vecxz):
    """Rotation matrix R (3, 3) whose rows are the local x, y, z axes in global coordinates."""
    d = xj - xi
    L = jnp.sqrt(jnp.sum(d**2))
    ex = d / L
    zt = vecxz - jnp.dot(vecxz, ex) * ex
    ez = zt / jnp.sqrt(jnp.sum(zt**2))
    ey = jnp.cross(ez, ex)
    return jnp.stack([ex, ey, ez]), L


def transform(R):
    """12x12 block-diagonal transformation T with ``q_local = T q_global`` (Eq. 2)."""
    z = jnp.zeros((3, 3), dtype=R.dtype)
    return jnp.block([[R, z, z, z], [z, R, z, z], [z, z, R, z], [z, z, z, R]])


# --------------------------------------------------------------------------- assembly
def element_data(design: Design, msh: Mesh | None = None):
    """Per-finite-element data needed by assembly, export and the piezo maps.

    Returns:
        dict with ``xyz`` (n_nodes, 3), ``R`` (n_el, 3, 3), ``L`` (n_el,), ``vecxz`` (n_el, 3),
        ``base`` and ``patch`` (:class:`SectionProps`, (n_el,) each), patch ends ``a``, ``b``
        (n_el,) in m from node i, and the mesh.
    """
    if msh is None:
        # the design's own mesh: one compiled program (called eagerly, e.g. by the geometry
        # checks, the hundred small operations below would each compile on their own)
        return dict(_element_arrays(design), mesh=mesh(design.n_sub))
    return _element_data(design, msh)


@jax.jit
def _element_arrays(design: Design):
    out = _element_data(design, mesh(design.n_sub))
    del out["mesh"]
    return out


def _element_data(design: Design, msh: Mesh):
    xyz = node_coordinates(design, msh)
    _, fold = _fold_directions(design)
    ez = jnp.array([0.0, 0.0, 1.0], dtype=xyz.dtype)
    beam0 = msh.beam - 1
    k = beam0 % N_FOLDED
    is_vertical = np.isin(msh.beam, (1, 2, 3, 4, 9, 10, 11, 12, 17, 18, 19, 20))
    # horizontal strips: thickness vertical; vertical strips: thickness along the fold direction
    vecxz = jnp.where(jnp.asarray(is_vertical)[:, None], fold[k], ez[None, :])
    xi, xj = xyz[msh.conn[:, 0]], xyz[msh.conn[:, 1]]
    R, L = jax.vmap(local_frame)(xi, xj, vecxz)
    base20, patch20 = section_properties(design)
    base = jax.tree_util.tree_map(lambda x: x[beam0], base20)
    patch = jax.tree_util.tree_map(lambda x: x[beam0], patch20)
    # patch extent in each finite element (fractions of the whole beam -> metres in the element)
    start = jnp.zeros(N_ELEMENTS, dtype=xyz.dtype)
    stop = jnp.zeros(N_ELEMENTS, dtype=xyz.dtype)
    pidx = np.array([e - 1 for e in design.piezo.beams])
    start = start.at[pidx].set(design.piezo.start)
    stop = stop.at[pidx].set(design.piezo.start + design.piezo.extent)
    n = msh.n_sub
    s0 = jnp.asarray(msh.seg / n, dtype=xyz.dtype)  # keep the design's dtype (float32 designs)
    s1 = jnp.asarray((msh.seg + 1) / n, dtype=xyz.dtype)
    fa = jnp.clip(start[beam0], s0, s1)
    fb = jnp.clip(stop[beam0], s0, s1)
    beam_len = L * n  # elements of a beam have equal length
    a = (fa - s0) * beam_len
    b = (fb - s0) * beam_len
    return dict(xyz=xyz, R=R, L=L, vecxz=vecxz, base=base, patch=patch, a=a, b=b, mesh=msh)


def section_data(design: Design, msh: Mesh | None = None):
    """Per-finite-element section data for exports (neutral JSON, OpenSees, APDL).

    Always the Timoshenko set, whatever ``design.beam_theory``, so an export can
    carry shear areas and the laminate's torsion and rotary inertias.

    Returns:
        dict of (n_el,) arrays: ``base`` and ``patch`` (:class:`TimoshenkoSection`:
        the bare aluminium section and what the PZT layers add over ``[a, b]``),
        ``a``, ``b``, ``L`` (m, as :func:`element_data`), and for the bare /
        fully laminated section in aluminium-equivalent form (reference moduli
        are the aluminium's: ``Ay = GAy / G_al``, m^2):
        ``shear_area_y``, ``shear_area_z``, ``torsion_constant`` (``GJ / G_al``, m^4),
        ``polar_mass_inertia`` (``rhoJ``, kg m: polar mass moment per length), each
        with a ``_laminate`` twin (base + patch).  ``E_ref``, ``G_ref``: () Pa.
    """
    msh = msh or mesh(design.n_sub)
    data = element_data(design, msh)
    base20, patch20 = section_properties(design.replace(beam_theory="timoshenko"))
    beam0 = msh.beam - 1
    base = jax.tree_util.tree_map(lambda x: x[beam0], base20)
    patch = jax.tree_util.tree_map(lambda x: x[beam0], patch20)
    lam = jax.tree_util.tree_map(lambda s, d: s + d, base, patch)
    g = design.aluminium.G
    out = dict(base=base, patch=patch, a=data["a"], b=data["b"], L=data["L"],
               E_ref=design.aluminium.E, G_ref=g)
    for suffix, sec in (("", base), ("_laminate", lam)):
        out["shear_area_y" + suffix] = sec.GAy / g
        out["shear_area_z" + suffix] = sec.GAz / g
        out["torsion_constant" + suffix] = sec.GJ / g
        out["polar_mass_inertia" + suffix] = sec.rhoJ
    return out


def assemble_elements(data):
    """Global element matrices (n_el, 12, 12) of stiffness and mass."""
    def one(L, base, patch, a, b, R):
        k, m = element_matrices(L, base, patch, a, b)
        T = transform(R)
        return T.T @ k @ T, T.T @ m @ T

    return jax.vmap(one)(data["L"], data["base"], data["patch"], data["a"], data["b"], data["R"])


def scatter(msh: Mesh, ke):
    """Scatter-add element matrices (n_el, 12, 12) into a global (n_dof, n_dof) matrix."""
    dofs = (6 * msh.conn[:, :, None] + np.arange(6)[None, None, :]).reshape(msh.n_elements, 12)
    g = jnp.zeros((msh.n_dof, msh.n_dof), dtype=ke.dtype)
    return g.at[dofs[:, :, None], dofs[:, None, :]].add(ke)


def assemble(design: Design):
    """Unconstrained global stiffness and mass (n_dof, n_dof) of the frame (Eq. 3-5, 19-20).

    The RWA's lumped mass, the rigid links and the supports are applied by
    :func:`jaxplat.structure.constraints.constrain`.

    Returns:
        ``(K, M)`` in N/m-type and kg-type units, DOF ``6 * node + [ux, uy, uz, rx, ry, rz]``.
    """
    data = element_data(design)
    ke, me = assemble_elements(data)
    msh = data["mesh"]
    return scatter(msh, ke), scatter(msh, me)


__all__ += ["element_data", "scatter", "PIEZO_BEAMS"]
