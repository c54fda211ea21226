"""Tests of jaxplat.structure.frame: the 12-DOF space-frame element, the laminated (piezo) element,
coordinate transformations and assembly, against Euler-Bernoulli closed forms (DESIGN.md 5).

Eigenvalues of the small beam models are computed in the *inverted* form
``M x = mu K x`` (``omega^2 = 1 / mu``) whenever K is non-singular: the lowest modes
then come out with relative accuracy ~ eps instead of ~ eps * lambda_max / lambda
(the latter ~1e-8 for the finest meshes, too coarse for a monotonicity test).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from jaxplat.design import paper_design
from jaxplat.structure import constraints, frame

# ----------------------------------------------------------------------------- helpers

E_AL, G_AL, RHO_AL = 73.1e9, 30e9, 2790.0
LENGTH = 0.3
CF_BETA = np.array([1.8751040687, 4.6940911330, 7.8547574382, 10.9955407349])  # clamped-free
CG_BETA = np.array([2.36502037, 5.49780392, 8.63937983, 11.78097245])  # clamped-guided

# DOF offsets inside a node's 6-vector
U, V, W, TX, TY, TZ = range(6)


def rect_section(b, h, E=E_AL, G=G_AL, rho=RHO_AL):
    """SectionProps of a b (local y) x h (local z) rectangle, as float64 JAX scalars."""
    area = b * h
    Iy, Iz = b * h**3 / 12, h * b**3 / 12
    lo, hi = min(b, h), max(b, h)
    r = lo / hi
    J = hi * lo**3 * (1 / 3 - 0.21 * r * (1 - r**4 / 12))
    vals = (E * area, E * Iy, E * Iz, G * J, rho * area, rho * (Iy + Iz))
    return frame.SectionProps(*(jnp.asarray(v, dtype=jnp.float64) for v in vals))


def zero_section():
    return frame.SectionProps(*(jnp.zeros((), dtype=jnp.float64) for _ in range(6)))


def stack_sections(secs):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *secs)


_N_PAD = 32  # every batch of elements is padded to this size: one compilation for all tests
_elements_padded = jax.jit(jax.vmap(frame.element_matrices))


def _elements(Ls, bases, patches, a, b):
    """(n_el,) vectors of L, a, b and stacked sections -> (n_el, 12, 12) local K and M."""
    n = Ls.shape[0]
    assert n <= _N_PAD

    def pad(x):
        x = jnp.asarray(x, dtype=jnp.float64)  # strong float64: no weak-type recompiles
        return jnp.concatenate([x, jnp.full((_N_PAD - n,), x[0], dtype=jnp.float64)])

    ke, me = _elements_padded(*jax.tree_util.tree_map(pad, (Ls, bases, patches, a, b)))
    return ke[:n], me[:n]


def _element(L, base, patch, a, b):
    ke, me = _elements(*jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None],
                                               (L, base, patch, a, b)))
    return ke[0], me[0]


def chain_dofs(n_el):
    conn = np.stack([np.arange(n_el), np.arange(1, n_el + 1)], axis=1)
    return (6 * conn[:, :, None] + np.arange(6)[None, None, :]).reshape(n_el, 12)


def scatter(dofs, ke, n_dof):
    g = jnp.zeros((n_dof, n_dof), dtype=ke.dtype)
    return np.asarray(g.at[dofs[:, :, None], dofs[:, None, :]].add(ke))


def chain_beam(n_el, base, patch=None, cover=None, length=LENGTH):
    """Straight beam along x split into n_el equal elements (local = global axes).

    ``cover[e] = (a, b)`` are patch ends (m, from the element's node i) of element e.
    Returns the unconstrained (6 (n+1))^2 K and M.
    """
    patch = zero_section() if patch is None else patch
    Le = length / n_el
    cover = [(0.0, 0.0)] * n_el if cover is None else cover
    a = jnp.asarray([c[0] for c in cover], dtype=jnp.float64)
    b = jnp.asarray([c[1] for c in cover], dtype=jnp.float64)
    Ls = jnp.full(n_el, Le, dtype=jnp.float64)
    bases = jax.tree_util.tree_map(lambda x: jnp.full(n_el, x), base)
    patches = jax.tree_util.tree_map(lambda x: jnp.full(n_el, x), patch)
    ke, me = _elements(Ls, bases, patches, a, b)
    dofs = chain_dofs(n_el)
    n_dof = 6 * (n_el + 1)
    return scatter(dofs, ke, n_dof), scatter(dofs, me, n_dof)


def node_dofs(nodes, comps):
    return np.array([6 * n + c for n in nodes for c in comps], dtype=int)


def inv_eigs(K, M, keep):
    """omega^2 of K x = w M x on the DOF ``keep`` (K non-singular there), ascending."""
    Kf, Mf = K[np.ix_(keep, keep)], M[np.ix_(keep, keep)]
    mu = sl.eigh(Mf, Kf, eigvals_only=True)
    return np.sort(1.0 / mu[mu > 0])


def bending_plane(K, M, n_el, plane, bc):
    """Bending frequencies (rad/s) in one plane: ``plane`` 'v' (v, thz) or 'w' (w, thy).

    bc: 'cf' clamped at x = 0, free tip; 'cg' clamped, guided tip (rotation fixed).
    """
    trans, rot = (V, TZ) if plane == "v" else (W, TY)
    keep = [6 * n + c for n in range(1, n_el + 1) for c in (trans, rot)]
    if bc == "cg":
        keep.remove(6 * n_el + rot)
    return np.sqrt(inv_eigs(K, M, np.array(keep)))


def analytic_bending(beta, EI, rhoA, length=LENGTH):
    return beta**2 * np.sqrt(EI / (rhoA * length**4))


def static_tip(K, n_el, load_dof, fixed_extra=()):
    """Displacement at tip DOF ``load_dof`` under a unit load there, node 0 clamped."""
    n_dof = K.shape[0]
    fixed = set(range(6)) | {6 * n_el + c for c in fixed_extra}
    free = np.array([d for d in range(n_dof) if d not in fixed])
    f = np.zeros(n_dof)
    f[6 * n_el + load_dof] = 1.0
    u = np.linalg.solve(K[np.ix_(free, free)], f[free])
    return u[list(free).index(6 * n_el + load_dof)]


SEC = rect_section(0.02, 0.005)  # EIz / EIy = 16: the two bending planes are distinct

# ---------------------------------------------------------------- analytic beam modes

MESHES = (2, 4, 8, 16, 32)


@pytest.fixture(scope="module")
def cantilever_table():
    """Relative errors (n_meshes, plane, 4 modes) and frequencies of the clamped-free beam."""
    freqs, errs = {}, {}
    for n in MESHES:
        K, M = chain_beam(n, SEC)
        for plane, EI in (("v", SEC.EIz), ("w", SEC.EIy)):
            w = bending_plane(K, M, n, plane, "cf")[:4]
            exact = analytic_bending(CF_BETA[: len(w)], float(EI), float(SEC.rhoA))
            freqs[n, plane] = w
            errs[n, plane] = w / exact - 1.0
    return freqs, errs


@pytest.mark.parametrize("plane", ["v", "w"])
def test_cantilever_frequencies_converge_monotonically(cantilever_table, plane):
    freqs, errs = cantilever_table
    # 2 elements give only 4 bending DOF per plane; compare the modes that exist on every mesh
    for mode in range(4):
        seq = [freqs[n, plane][mode] for n in MESHES if len(freqs[n, plane]) > mode]
        # Rayleigh-Ritz on nested meshes: upper bounds, non-increasing with refinement
        assert all(f1 >= f2 * (1 - 1e-13) for f1, f2 in zip(seq, seq[1:], strict=False)), (mode, seq)
        e = [errs[n, plane][mode] for n in MESHES if len(errs[n, plane]) > mode]
        assert all(x > -1e-10 for x in e), (mode, e)  # never below the exact value
        # the error itself decreases until it reaches the precision of the tabulated beta
        assert all(e2 < e1 or e2 < 1e-9 for e1, e2 in zip(e, e[1:], strict=False)), (mode, e)
    fine = errs[MESHES[-1], plane]
    assert np.all(np.abs(fine) < 1e-4), fine
    assert np.all(np.abs(fine[:3]) < 5e-6), fine
    # cubic Hermite elements: error ~ h^4 (a factor ~16 per halving) on the 2nd mode
    ratio = errs[8, plane][1] / errs[16, plane][1]
    assert 12 < ratio < 20, ratio


def test_cantilever_convergence_table_is_plane_independent(cantilever_table):
    _, errs = cantilever_table
    for n in MESHES:
        np.testing.assert_allclose(errs[n, "v"], errs[n, "w"], rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("plane", ["v", "w"])
def test_clamped_guided_frequencies(plane):
    EI = float(SEC.EIz if plane == "v" else SEC.EIy)
    prev = None
    for n in MESHES:
        K, M = chain_beam(n, SEC)
        w = bending_plane(K, M, n, plane, "cg")[:4]
        exact = analytic_bending(CG_BETA[: len(w)], EI, float(SEC.rhoA))
        err = w / exact - 1
        assert np.all(err > -1e-8), err  # CG_BETA is tabulated to ~1e-9
        if prev is not None:
            m = min(len(prev), len(w))
            assert np.all(w[:m] <= prev[:m] * (1 + 1e-13))
        prev = w
    assert np.all(np.abs(err) < 1e-4), err
    assert np.all(np.abs(err[:3]) < 5e-6), err


def test_axial_and_torsion_rod_frequencies():
    """Linear elements with consistent mass: fixed-free rod, omega_n = (2n-1) pi/2 sqrt(S/m)/L."""
    n = 32
    K, M = chain_beam(n, SEC)
    k = np.arange(1, 4)
    for comp, stiff, inertia in ((U, SEC.EA, SEC.rhoA), (TX, SEC.GJ, SEC.rhoJ)):
        keep = node_dofs(range(1, n + 1), (comp,))
        w = np.sqrt(inv_eigs(K, M, keep))[:3]
        exact = (2 * k - 1) * np.pi / 2 * np.sqrt(float(stiff) / float(inertia)) / LENGTH
        err = w / exact - 1
        # O(h^2) from above: (omega h)^2 / 24 to leading order
        h = LENGTH / n
        lead = (exact * h) ** 2 * float(inertia) / float(stiff) / 24
        np.testing.assert_allclose(err, lead, rtol=0.05)


def test_planes_axial_torsion_decouple():
    """The straight beam's spectrum is the union of the four uncoupled sub-problems."""
    n = 4
    K, M = chain_beam(n, SEC)
    free = np.arange(6, K.shape[0])
    all_w2 = inv_eigs(K, M, free)
    parts = []
    for comps in ((U,), (TX,), (V, TZ), (W, TY)):
        parts.append(inv_eigs(K, M, node_dofs(range(1, n + 1), comps)))
    np.testing.assert_allclose(all_w2, np.sort(np.concatenate(parts)), rtol=1e-11)


# ------------------------------------------------------------------- static stiffness


def test_static_single_element_stiffness():
    L = LENGTH
    K, _ = chain_beam(1, SEC)
    for load, EI in ((V, SEC.EIz), (W, SEC.EIy)):
        rot = TZ if load == V else TY
        tip = static_tip(K, 1, load)
        assert tip == pytest.approx(L**3 / (3 * float(EI)), rel=1e-10)  # cantilever 3EI/L^3
        tip = static_tip(K, 1, load, fixed_extra=(rot,))
        assert tip == pytest.approx(L**3 / (12 * float(EI)), rel=1e-10)  # guided 12EI/L^3
    assert static_tip(K, 1, U) == pytest.approx(L / float(SEC.EA), rel=1e-10)
    assert static_tip(K, 1, TX) == pytest.approx(L / float(SEC.GJ), rel=1e-10)
    # tip slopes: w' = -thy, v' = thz; cantilever slope under unit tip load = L^2 / (2 EI)
    n_dof = K.shape[0]
    free = np.arange(6, n_dof)
    for load, rot, sign, EI in ((V, TZ, 1.0, SEC.EIz), (W, TY, -1.0, SEC.EIy)):
        f = np.zeros(n_dof)
        f[6 + load] = 1.0
        u = np.zeros(n_dof)
        u[free] = np.linalg.solve(K[np.ix_(free, free)], f[free])
        assert u[6 + rot] == pytest.approx(sign * L**2 / (2 * float(EI)), rel=1e-10)


# ------------------------------------------------------------------- laminated element

PATCH = rect_section(0.02, 0.002, E=109.9e9, G=109.9e9 / 2.62, rho=7800.0)


def _sum_sections(a, b):
    return frame.SectionProps(*(x + y for x, y in zip(a, b, strict=True)))


def test_full_coverage_equals_summed_section():
    L = jnp.asarray(0.055)
    z = jnp.zeros(())
    k_lam, m_lam = _element(L, SEC, PATCH, z, L)
    k_sum, m_sum = _element(L, _sum_sections(SEC, PATCH), zero_section(), z, z)
    k_sum2, m_sum2 = _element(L, _sum_sections(SEC, PATCH), PATCH, L, L)  # empty patch at the end
    scale_k, scale_m = float(jnp.max(jnp.abs(k_sum))), float(jnp.max(jnp.abs(m_sum)))
    np.testing.assert_allclose(k_lam, k_sum, rtol=1e-12, atol=1e-13 * scale_k)
    np.testing.assert_allclose(m_lam, m_sum, rtol=1e-12, atol=1e-13 * scale_m)
    np.testing.assert_allclose(k_sum2, k_sum, rtol=1e-12, atol=1e-13 * scale_k)
    np.testing.assert_allclose(m_sum2, m_sum, rtol=1e-12, atol=1e-13 * scale_m)


def test_half_patch_lies_strictly_between_bare_and_full():
    L = jnp.asarray(0.055)
    z = jnp.zeros(())
    kb, mb = _element(L, SEC, PATCH, z, z)
    kh, mh = _element(L, SEC, PATCH, z, L / 2)
    kf, mf = _element(L, SEC, PATCH, z, L)
    for lo, hi in ((kb, kh), (kh, kf), (mb, mh), (mh, mf)):
        d = np.linalg.eigvalsh(np.asarray(hi - lo))
        assert d.min() > -1e-12 * np.abs(d).max()  # Loewner order lo <= hi
        assert d.max() > 0
    for load in (V, W, U, TX):
        tips = [static_tip(np.asarray(k), 1, load) for k in (kb, kh, kf)]
        assert tips[0] > tips[1] > tips[2], (load, tips)


def _stepped_cantilever(n_el, frac, length=LENGTH):
    """Cantilever laminated on [0, frac L], meshed with n_el equal elements (any may be partial)."""
    Le = length / n_el
    stop = frac * length
    cover = [(0.0, float(np.clip(stop - e * Le, 0.0, Le))) for e in range(n_el)]
    return chain_beam(n_el, SEC, PATCH, cover, length)


def _stepped_tip_exact(EI1, EI2, frac, length=LENGTH):
    """Tip deflection under a unit tip load, EI1 on [0, frac L], EI2 beyond (unit-load method)."""
    a = frac * length
    return (length**3 - (length - a) ** 3) / (3 * EI1) + (length - a) ** 3 / (3 * EI2)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (6 s on the 2-core machine)
def test_patch_boundary_at_node_is_exact_and_partial_element_converges():
    EI1 = float(SEC.EIy + PATCH.EIy)
    EI2 = float(SEC.EIy)
    exact = _stepped_tip_exact(EI1, EI2, 0.5)
    # patch edge on a node: Hermite elements are nodally exact for a tip load
    for n in (2, 4):
        K, _ = _stepped_cantilever(n, 0.5)
        assert static_tip(K, n, W) == pytest.approx(exact, rel=1e-10)
    # one element partially covered: not exact, but converges to the same answer
    errs = []
    for n in (1, 3, 7, 15, 31):
        K, _ = _stepped_cantilever(n, 0.5)
        errs.append(abs(static_tip(K, n, W) / exact - 1))
    assert errs[0] > 1e-4
    assert all(e2 < e1 for e1, e2 in zip(errs, errs[1:], strict=False)), errs
    assert errs[-1] < 1e-4, errs
    # first bending frequency: node-aligned and partially covered meshes share the limit
    f_node = [bending_plane(*_stepped_cantilever(n, 0.5), n, "w", "cf")[0] for n in (16, 32)]
    f_part = [bending_plane(*_stepped_cantilever(n, 0.5), n, "w", "cf")[0] for n in (15, 31)]
    assert abs(f_node[1] / f_node[0] - 1) < 1e-6
    assert abs(f_part[1] / f_node[1] - 1) < abs(f_part[0] / f_node[1] - 1)
    assert abs(f_part[1] / f_node[1] - 1) < 1e-4


# ------------------------------------------------------ element properties, rigid modes


def _rigid_modes(points):
    """(6 n, 6) rigid-body displacement fields at the given nodes (translations, rotations)."""
    cols = []
    for k in range(6):
        t, th = np.zeros(3), np.zeros(3)
        (t if k < 3 else th)[k % 3] = 1.0
        cols.append(np.concatenate([np.concatenate([t + np.cross(th, p), th]) for p in points]))
    return np.stack(cols, axis=1)


def _scaled_eigs(K):
    d = 1 / np.sqrt(np.diag(K))
    return np.linalg.eigvalsh(d[:, None] * K * d[None, :])


_global_element = jax.jit(
    lambda xi, xj, vecxz, base, patch, fa, fb: _rotated(xi, xj, vecxz, base, patch, fa, fb))


def _rotated(xi, xj, vecxz, base, patch, fa, fb):
    R, L = frame.local_frame(xi, xj, vecxz)
    k, m = frame.element_matrices(L, base, patch, fa * L, fb * L)
    T = frame.transform(R)
    return k, m, T.T @ k @ T, T.T @ m @ T, R


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1),
       b=st.floats(0.002, 0.05), h=st.floats(0.001, 0.02), hp=st.floats(0.0, 0.003),
       fa=st.floats(0.0, 1.0), fb=st.floats(0.0, 1.0), L=st.floats(0.01, 0.5))
def test_element_symmetric_psd_six_rigid_modes(seed, b, h, hp, fa, fb, L):
    rng = np.random.default_rng(seed)
    fa, fb = min(fa, fb), max(fa, fb)
    base = rect_section(b, h)
    patch = rect_section(b, hp, E=109.9e9, G=42e9, rho=7800.0) if hp > 0 else zero_section()
    xi = rng.normal(size=3)
    xj = xi + L * Rotation.random(random_state=rng).apply([1.0, 0.0, 0.0])
    vecxz = rng.normal(size=3)
    k, m, kg, mg, R = (np.asarray(x) for x in _global_element(
        jnp.asarray(xi), jnp.asarray(xj), jnp.asarray(vecxz), base, patch,
        jnp.asarray(fa), jnp.asarray(fb)))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-13)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(R[0], (xj - xi) / np.linalg.norm(xj - xi), atol=1e-13)
    for kk, mm in ((k, m), (kg, mg)):
        np.testing.assert_allclose(kk, kk.T, rtol=0, atol=1e-14 * np.abs(kk).max())
        np.testing.assert_allclose(mm, mm.T, rtol=0, atol=1e-14 * np.abs(mm).max())
        ek = _scaled_eigs(kk)
        assert np.sum(np.abs(ek) < 1e-10 * ek.max()) == 6, ek
        assert ek[6] > 1e-8 * ek.max(), ek
        assert ek[0] > -1e-10 * ek.max(), ek
        assert np.linalg.eigvalsh(mm).min() > 0
    # the null space is exactly the rigid-body motions (tests the sign of w' = -thy etc.)
    r = _rigid_modes([xi, xj])
    assert np.abs(kg @ r).max() < 1e-10 * np.abs(kg).max() * np.abs(r).max()
    rl = _rigid_modes([np.zeros(3), np.array([L, 0.0, 0.0])])
    assert np.abs(k @ rl).max() < 1e-10 * np.abs(k).max() * np.abs(rl).max()


# ------------------------------------------------- 3D frame: rotation invariance

# Z-shaped space frame: x, then y, then z, 2 elements per leg
_LEGS = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.2, 0.15, 0.0], [0.2, 0.15, 0.1]])
_FRAME_XYZ = np.concatenate(
    [np.stack([p + t * (q - p) for t in (0.0, 0.5)]) for p, q in zip(_LEGS, _LEGS[1:], strict=False)] + [_LEGS[-1:]])
_FRAME_CONN = np.stack([np.arange(6), np.arange(1, 7)], axis=1)
_FRAME_VECXZ = np.array([[0.0, 0.3, 1.0]] * 2 + [[1.0, 0.0, 0.4]] * 2 + [[0.2, 1.0, 0.0]] * 2)


@jax.jit
def _frame_km(xyz, vecxz, bs, hs):
    xi, xj = xyz[_FRAME_CONN[:, 0]], xyz[_FRAME_CONN[:, 1]]
    R, L = jax.vmap(frame.local_frame)(xi, xj, vecxz)
    area = bs * hs
    Iy, Iz = bs * hs**3 / 12, hs * bs**3 / 12
    J = jnp.minimum(bs, hs) ** 3 * jnp.maximum(bs, hs) / 4  # any positive torsion constant
    base = frame.SectionProps(E_AL * area, E_AL * Iy, E_AL * Iz, G_AL * J, RHO_AL * area,
                              RHO_AL * (Iy + Iz))
    patch = jax.tree_util.tree_map(jnp.zeros_like, base)
    z = jnp.zeros_like(L)

    def one(L, base, patch, a, b, R):
        k, m = frame.element_matrices(L, base, patch, a, b)
        T = frame.transform(R)
        return T.T @ k @ T, T.T @ m @ T

    ke, me = jax.vmap(one)(L, base, patch, z, z, R)
    dofs = (6 * _FRAME_CONN[:, :, None] + np.arange(6)[None, None, :]).reshape(-1, 12)
    n = 6 * _FRAME_XYZ.shape[0]
    K = jnp.zeros((n, n)).at[dofs[:, :, None], dofs[:, None, :]].add(ke)
    M = jnp.zeros((n, n)).at[dofs[:, :, None], dofs[:, None, :]].add(me)
    return K, M


def _frame_modes(Q, bs, hs):
    K, M = (np.asarray(x) for x in _frame_km(jnp.asarray(_FRAME_XYZ @ Q.T),
                                               jnp.asarray(_FRAME_VECXZ @ Q.T),
                                               jnp.asarray(bs), jnp.asarray(hs)))
    cantilever = inv_eigs(K, M, np.arange(6, K.shape[0]))
    free = sl.eigh(K, M, eigvals_only=True)
    return cantilever, free


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1),
       bs=st.lists(st.floats(0.003, 0.03), min_size=6, max_size=6),
       hs=st.lists(st.floats(0.003, 0.03), min_size=6, max_size=6))
def test_frequencies_invariant_under_rigid_rotation(seed, bs, hs):
    Q = Rotation.random(random_state=np.random.default_rng(seed)).as_matrix()
    c0, f0 = _frame_modes(np.eye(3), bs, hs)
    c1, f1 = _frame_modes(Q, bs, hs)
    # cantilever, inverted solve (round-off of the rotation leaks the axial stiffness into
    # bending: measured up to 1.0e-9 over 150 examples with 3 mm sections)
    np.testing.assert_allclose(c1[:12], c0[:12], rtol=1e-8)
    np.testing.assert_allclose(c1, c0, rtol=1e-7)
    # free-free: 6 rigid-body modes (zero to the solver's ~eps * lambda_max), then the
    # same elastic spectrum
    for f in (f0, f1):
        assert np.all(np.abs(f[:6]) < 1e-12 * f[-1]), f[:8]
        assert f[6] > 1e-9 * f[-1]
    np.testing.assert_allclose(f1[6:], f0[6:], rtol=1e-7)
    # interlacing (6 constraints): free_k <= clamped_k <= free_{k+6}
    assert np.all(f0[:12] <= c0[:12] * (1 + 1e-9))
    assert np.all(c0[:12] <= f0[6:18] * (1 + 1e-9))


# ------------------------------------------------------------- the assembled platform


@pytest.fixture(scope="module")
def platform():
    d = paper_design()
    K, M = (np.asarray(x) for x in jax.jit(frame.assemble)(d))
    return d, K, M


def test_assembled_platform_shapes_and_symmetry(platform):
    d, K, M = platform
    assert K.shape == M.shape == (150, 150)
    np.testing.assert_allclose(K, K.T, rtol=0, atol=1e-14 * np.abs(K).max())
    np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-14 * np.abs(M).max())
    # node 1 (the RWA centroid) is tied in only by the rigid links: no element touches it
    assert np.all(K[:6] == 0) and np.all(M[:6] == 0)
    msh = frame.mesh(1)
    assert msh.n_nodes == 25 and msh.n_elements == 20
    xyz = np.asarray(frame.node_coordinates(d))
    assert np.allclose(xyz[21:25, 2], 0.0)  # base at z = 0
    # element lengths equal the design's segment lengths
    data = frame.element_data(d)
    L = np.asarray(data["L"])
    g = d.geometry
    np.testing.assert_allclose(L[0:4], np.asarray(g.vertical_lengths[:, 0]), rtol=1e-13)
    np.testing.assert_allclose(L[4:8], np.asarray(g.horizontal_lengths[:, 0]), rtol=1e-13)
    np.testing.assert_allclose(L[16:20], np.asarray(g.vertical_lengths[:, 2]), rtol=1e-13)


def test_unconstrained_platform_is_four_free_folded_beams(platform):
    """Without the rigid links the four folded beams are separate bodies: 4 x 6 rigid modes.

    (Node 1 is touched by no element, so it is dropped here; the folded beams meet only
    through the rigid links to node 1, see the next tests.)
    """
    d, K, M = platform
    sub = np.arange(6, 150)
    ek = _scaled_eigs(K[np.ix_(sub, sub)])
    assert np.sum(ek < 1e-10 * ek.max()) == 24, ek[:26]
    assert ek[24] > 1e-9 * ek.max()
    assert np.linalg.eigvalsh(M[np.ix_(sub, sub)]).min() > 0
    # each folded beam (nodes 2+k, 6+k, ..., 22+k) moves rigidly on its own
    xyz = np.asarray(frame.node_coordinates(d))
    for k in range(4):
        nodes = [1 + k + 4 * j for j in range(6)]  # 0-based
        dofs = node_dofs(nodes, range(6))
        r = _rigid_modes(xyz[nodes])
        rf = np.zeros((150, 6))
        rf[dofs] = r
        assert np.abs(K @ rf).max() < 1e-10 * np.abs(K).max() * np.abs(r).max()
        ekk = _scaled_eigs(K[np.ix_(dofs, dofs)])
        assert np.sum(ekk < 1e-10 * ekk.max()) == 6


def test_no_supports_is_rejected():
    msh = frame.mesh(1)
    with pytest.raises(ValueError, match="supports"):
        constraints.constraint_map(msh, clamped=())
    with pytest.raises(ValueError, match="supports: node 26"):
        constraints.constraint_map(msh, clamped=(22, 26))


def test_free_linked_platform_has_exactly_six_rigid_modes(platform):
    """Rigid links kept, supports removed (ConstraintMap built by hand): 6 rigid-body modes."""
    d, K, M = platform
    slaves = (1, 2, 3, 4)
    free_nodes = [n for n in range(25) if n not in slaves]
    cmap = constraints.ConstraintMap(
        free_dof_tuple=np.array([6 * n + c for n in free_nodes for c in range(6)], dtype=np.int64),
        slave_nodes=slaves, master_node=0, clamped_nodes=(), n_full=150)
    xyz = frame.node_coordinates(d)
    T = np.asarray(constraints.link_transformation(xyz, cmap))
    assert T.shape == (150, 126)
    Kc = T.T @ K @ T
    Mc = T.T @ M @ T + np.asarray(constraints.lumped_mass_matrix(d, cmap))
    ek = _scaled_eigs(Kc)
    assert np.sum(ek < 1e-10 * ek.max()) == 6, ek[:8]
    assert ek[6] > 1e-9 * ek.max()
    w2 = sl.eigh(Kc, Mc, eigvals_only=True)
    assert np.all(np.abs(w2[:6]) < 1e-6 * w2[6]), w2[:8]
    # a rigid motion of the reduced DOF maps to the same rigid motion of every node
    xyz = np.asarray(xyz)
    r_full = _rigid_modes(xyz)
    r_red = r_full[cmap.free_dofs]
    np.testing.assert_allclose(T @ r_red, r_full, atol=1e-14)
    # with the supports (the library's map) the rigid modes are gone
    cm = constraints.constraint_map(frame.mesh(1))
    assert cm.n_dof == 102
    Kc2, Mc2, _ = constraints.constrain(d, jnp.asarray(K), jnp.asarray(M), cm)
    assert _scaled_eigs(np.asarray(Kc2)).min() > 1e-9 * _scaled_eigs(np.asarray(Kc2)).max()


def test_subdivided_mesh_topology():
    msh = frame.mesh(3)
    assert msh.n_elements == 60 and msh.n_nodes == 25 + 20 * 2
    d = dataclasses.replace(paper_design(), n_sub=3)
    xyz = np.asarray(frame.node_coordinates(d, msh))
    L = np.linalg.norm(xyz[msh.conn[:, 1]] - xyz[msh.conn[:, 0]], axis=1)
    L1 = np.asarray(frame.element_data(paper_design())["L"])
    np.testing.assert_allclose(L, np.repeat(L1, 3) / 3, rtol=1e-12)
