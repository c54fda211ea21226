"""Tests of the Timoshenko space-frame element (jaxplat.structure.frame, ``beam_theory="timoshenko"``).

References: Przemieniecki's closed-form uniform element (stiffness and consistent mass
with shear and rotary inertia), the clamped-free Timoshenko beam's exact frequencies
(the ODE's characteristic solution, root-found with SciPy, checked against Huang's
frequency equation and the Euler-Bernoulli limit), the unit-load method for stepped
cantilevers, finite differences for gradients, and a fine mesh with the patch ends on
nodes for partial coverage.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl
import scipy.optimize as so
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from jaxplat.design import Design, paper_design, validate_design
from jaxplat.structure import frame
from jaxplat.structure.modal import PAPER_TABLE3_EQUATION, classify_modes, modes
from jaxplat.structure.piezo import element_piezo_vectors

E_AL, G_AL, RHO_AL, K_RECT = 73.1e9, 30e9, 2790.0, 5.0 / 6.0
E_P, G_P, RHO_P = 109.9e9, 109.9e9 / 2.62, 7800.0
CF_BETA = np.array([1.8751040687, 4.6940911330, 7.8547574382, 10.9955407349])
U, V, W, TX, TY, TZ = range(6)


def timo_section(b, h, E=E_AL, G=G_AL, rho=RHO_AL, k=K_RECT):
    """TimoshenkoSection of a b (local y) x h (local z) rectangle, float64 scalars."""
    area, Iy, Iz = b * h, b * h**3 / 12, h * b**3 / 12
    lo, hi = min(b, h), max(b, h)
    J = hi * lo**3 * (1 / 3 - 0.21 * (lo / hi) * (1 - (lo / hi) ** 4 / 12))
    vals = (E * area, E * Iy, E * Iz, G * J, rho * area, rho * (Iy + Iz), k * G * area, k * G * area,
            rho * Iy, rho * Iz)
    return frame.TimoshenkoSection(*(jnp.asarray(v, dtype=jnp.float64) for v in vals))


def eb_part(sec):
    return frame.SectionProps(*sec[:6])


def zeros_like(sec):
    return jax.tree_util.tree_map(jnp.zeros_like, sec)


_N_PAD = 64
_padded = jax.jit(jax.vmap(frame.element_matrices))


def elements(Ls, bases, patches, a, b):
    n = Ls.shape[0]

    def pad(x):
        x = jnp.asarray(x, dtype=jnp.float64)
        return jnp.concatenate([x, jnp.full((_N_PAD - n,), x[0], dtype=jnp.float64)])

    ke, me = _padded(*jax.tree_util.tree_map(pad, (Ls, bases, patches, a, b)))
    return np.asarray(ke[:n]), np.asarray(me[:n])


def chain(n_el, base, length, patch=None, cover=None):
    """Straight beam along x of n_el equal elements; ``cover`` = [(a, b)] per element (m)."""
    patch = zeros_like(base) if patch is None else patch
    cover = [(0.0, 0.0)] * n_el if cover is None else cover
    Le = length / n_el
    bases = jax.tree_util.tree_map(lambda x: jnp.full(n_el, x), base)
    patches = jax.tree_util.tree_map(lambda x: jnp.full(n_el, x), patch)
    ke, me = elements(jnp.full(n_el, Le), bases, patches, jnp.asarray([c[0] for c in cover]),
                      jnp.asarray([c[1] for c in cover]))
    conn = np.stack([np.arange(n_el), np.arange(1, n_el + 1)], axis=1)
    dofs = (6 * conn[:, :, None] + np.arange(6)[None, None, :]).reshape(n_el, 12)
    nd = 6 * (n_el + 1)
    K, M = np.zeros((nd, nd)), np.zeros((nd, nd))
    for e in range(n_el):
        K[np.ix_(dofs[e], dofs[e])] += ke[e]
        M[np.ix_(dofs[e], dofs[e])] += me[e]
    return K, M


def plane_freqs(K, M, n_el, plane="w"):
    """Clamped-free bending frequencies (rad/s) in the x-z ('w', EIy) or x-y ('v', EIz) plane."""
    t, r = (W, TY) if plane == "w" else (V, TZ)
    keep = np.array([6 * n + c for n in range(1, n_el + 1) for c in (t, r)])
    mu = sl.eigh(M[np.ix_(keep, keep)], K[np.ix_(keep, keep)], eigvals_only=True)
    return np.sqrt(np.sort(1.0 / mu[mu > 0]))


def tip(K, n_el, load, extra_fixed=()):
    nd = K.shape[0]
    fixed = set(range(6)) | {6 * n_el + c for c in extra_fixed}
    free = np.array([d for d in range(nd) if d not in fixed])
    f = np.zeros(nd)
    f[6 * n_el + load] = 1.0
    u = np.zeros(nd)
    u[free] = np.linalg.solve(K[np.ix_(free, free)], f[free])
    return u


# ------------------------------------------------------------ analytic references
def przemieniecki(EI, GA, rhoA, rhoI, L):
    """Uniform Timoshenko element, DOF [w1, psi1, w2, psi2] (Przemieniecki 1968, Sec. 5.6, 11.5)."""
    P = 12 * EI / (GA * L**2)
    k = EI / ((1 + P) * L**3) * np.array([
        [12, 6 * L, -12, 6 * L], [6 * L, (4 + P) * L**2, -6 * L, (2 - P) * L**2],
        [-12, -6 * L, 12, -6 * L], [6 * L, (2 - P) * L**2, -6 * L, (4 + P) * L**2]])
    m11, m13 = 13 / 35 + 7 / 10 * P + P**2 / 3, 9 / 70 + 3 / 10 * P + P**2 / 6
    m12, m14 = (11 / 210 + 11 / 120 * P + P**2 / 24) * L, -(13 / 420 + 3 / 40 * P + P**2 / 24) * L
    m22, m24 = (1 / 105 + P / 60 + P**2 / 120) * L**2, -(1 / 140 + P / 60 + P**2 / 120) * L**2
    mt = rhoA * L / (1 + P) ** 2 * np.array([
        [m11, m12, m13, m14], [m12, m22, -m14, m24], [m13, -m14, m11, -m12], [m14, m24, -m12, m22]])
    r11, r12 = 6 / 5, (1 / 10 - P / 2) * L
    r22, r24 = (2 / 15 + P / 6 + P**2 / 3) * L**2, (-1 / 30 - P / 6 + P**2 / 6) * L**2
    mr = rhoI / ((1 + P) ** 2 * L) * np.array([
        [r11, r12, -r11, r12], [r12, r22, -r12, r24], [-r11, -r12, r11, -r12], [r12, r24, -r12, r22]])
    return k, mt + mr


def _cf_det(omega, EI, GA, rhoA, rhoI, L):
    """Boundary determinant of the clamped-free Timoshenko beam (real basis cosh, sinh, cos, sin)."""
    w2 = omega**2
    qa_, qb_, qc_ = GA * EI, w2 * (GA * rhoI + rhoA * EI), rhoA * w2 * (rhoI * w2 - GA)
    disc = np.sqrt(qb_**2 - 4 * qa_ * qc_)
    al = np.sqrt((-qb_ + disc) / (2 * qa_))
    be = np.sqrt((qb_ + disc) / (2 * qa_))
    qa = (GA * al**2 + rhoA * w2) / (GA * al)
    pb = (rhoA * w2 - GA * be**2) / (GA * be)
    ch, sh, c, s = np.cosh(al * L), np.sinh(al * L), np.cos(be * L), np.sin(be * L)
    A = np.array([
        [1.0, 0.0, 1.0, 0.0],
        [0.0, qa, 0.0, -pb],
        [qa * al * ch, qa * al * sh, pb * be * c, pb * be * s],
        [(al - qa) * sh, (al - qa) * ch, -(be + pb) * s, (be + pb) * c],
    ])
    return np.linalg.det(A) / ch


def _huang_cf(omega, EI, GA, rhoA, rhoI, L):
    """Huang's (1961) clamped-free frequency equation (below the second spectrum)."""
    A = rhoA  # with unit density the ratios below are the same
    b2 = rhoA * L**4 * omega**2 / EI
    b = np.sqrt(b2)
    r2 = rhoI / (A * L**2)
    s2 = EI / (GA * L**2)
    root = np.sqrt((r2 - s2) ** 2 + 4 / b2)
    al = np.sqrt((-(r2 + s2) + root) / 2)
    be = np.sqrt(((r2 + s2) + root) / 2)
    return (2 + (b2 * (r2 - s2) ** 2 + 2) * np.cosh(b * al) * np.cos(b * be)
            - b * (r2 + s2) / np.sqrt(1 - b2 * r2 * s2) * np.sinh(b * al) * np.sin(b * be)) / np.cosh(b * al)


def analytic_cf(EI, GA, rhoA, rhoI, L, n=4, fn=_cf_det):
    """Lowest n clamped-free Timoshenko frequencies (rad/s) by bracketing ``fn`` on a grid."""
    w_eb = CF_BETA[0] ** 2 * np.sqrt(EI / (rhoA * L**4))
    grid = np.linspace(0.05 * w_eb, 80 * w_eb, 20000)
    with np.errstate(invalid="ignore"):  # NaN above the second-spectrum cut-off: no sign change there
        vals = np.array([fn(w, EI, GA, rhoA, rhoI, L) for w in grid])
    roots = []
    for i in np.nonzero(np.sign(vals[:-1]) != np.sign(vals[1:]))[0]:
        roots.append(so.brentq(fn, grid[i], grid[i + 1], args=(EI, GA, rhoA, rhoI, L), xtol=1e-14, rtol=1e-15))
        if len(roots) == n:
            break
    return np.array(roots)


# ------------------------------------------------------------------ element tests
@settings(max_examples=20, deadline=None)
@given(b=st.floats(0.002, 0.05), h=st.floats(0.001, 0.05), L=st.floats(0.002, 0.5))
def test_uniform_element_equals_przemieniecki(b, h, L):
    sec = timo_section(b, h)
    k, m = elements(jnp.asarray([L]), jax.tree_util.tree_map(lambda x: x[None], sec),
                    jax.tree_util.tree_map(lambda x: jnp.zeros((1,)), sec), jnp.zeros(1), jnp.zeros(1))
    k, m = k[0], m[0]
    sw = np.array([1.0, -1.0, 1.0, -1.0])  # w' = -theta_y
    for dofs, EI, GA, rI, sign in (([1, 5, 7, 11], sec.EIz, sec.GAy, sec.rhoIz, np.ones(4)),
                                   ([2, 4, 8, 10], sec.EIy, sec.GAz, sec.rhoIy, sw)):
        kp, mp = przemieniecki(float(EI), float(GA), float(sec.rhoA), float(rI), L)
        s2 = np.outer(sign, sign)
        np.testing.assert_allclose(k[np.ix_(dofs, dofs)] * s2, kp, rtol=1e-9, atol=1e-11 * np.abs(kp).max())
        np.testing.assert_allclose(m[np.ix_(dofs, dofs)] * s2, mp, rtol=1e-9, atol=1e-11 * np.abs(mp).max())
    # axial and torsion: the linear rod elements
    for dofs, S, I in (([0, 6], sec.EA, sec.rhoA), ([3, 9], sec.GJ, sec.rhoJ)):
        np.testing.assert_allclose(k[np.ix_(dofs, dofs)], float(S) / L * np.array([[1, -1], [-1, 1]]), rtol=1e-12)
        np.testing.assert_allclose(m[np.ix_(dofs, dofs)], float(I) * L / 6 * np.array([[2, 1], [1, 2]]), rtol=1e-12)


def test_converges_to_euler_bernoulli_as_slenderness_grows():
    """Cantilever frequencies -> EB like (h/L)^2; the first mode within 1e-6 at L/h = 1000.

    (The physical difference of mode n grows like beta_n^2 (r^2 + s^2): mode 4 is still
    2e-5 off at L/h = 1000, which is Timoshenko theory, not an error of the element.)
    """
    b, h = 0.02, 0.002
    diffs = []
    for ratio in (100, 1000, 10000):
        L = ratio * h
        sec = timo_section(b, h)
        kt, mt = chain(8, sec, L)
        ke, me = chain(8, eb_part(sec), L)
        ft, fe = plane_freqs(kt, mt, 8, "w")[:4], plane_freqs(ke, me, 8, "w")[:4]
        diffs.append(1 - ft / fe)
        assert np.all(ft < fe)  # shear and rotary inertia only lower the frequencies
    assert diffs[1][0] <= 1e-6, diffs
    assert np.all(diffs[2] <= 1e-6), diffs
    for coarse, fine in zip(diffs, diffs[1:], strict=False):
        np.testing.assert_allclose(coarse / fine, 100, rtol=0.05)  # O((h/L)^2)
    # the element matrices themselves
    L = 1000 * h
    sec = timo_section(b, h)
    kt, mt = chain(1, sec, L)
    ke, me = chain(1, eb_part(sec), L)
    keep = [2, 4, 8, 10]
    dk = np.abs(kt[np.ix_(keep, keep)] - ke[np.ix_(keep, keep)]).max() / np.abs(ke[np.ix_(keep, keep)]).max()
    dm = np.abs(mt[np.ix_(keep, keep)] - me[np.ix_(keep, keep)]).max() / np.abs(me[np.ix_(keep, keep)]).max()
    assert dk < 1e-5 and dm < 1e-6, (dk, dm)  # Phi = 2.9e-6 at L/h = 1000


def test_analytic_oracle_matches_huang_and_euler_bernoulli_limit():
    sec = timo_section(0.02, 0.01)
    L = 0.05
    args = (float(sec.EIy), float(sec.GAz), float(sec.rhoA), float(sec.rhoIy), L)
    np.testing.assert_allclose(analytic_cf(*args), analytic_cf(*args, fn=_huang_cf), rtol=1e-10)
    slender = timo_section(0.02, 0.0001)
    EI, GA, rA, rI = float(slender.EIy), float(slender.GAz), float(slender.rhoA), float(slender.rhoIy)
    w = analytic_cf(EI, GA, rA, rI, 1.0)
    np.testing.assert_allclose(w, CF_BETA**2 * np.sqrt(EI / rA), rtol=1e-6)


def test_short_cantilever_against_timoshenko_analytic():
    """L/h = 5 (Phi = 0.11 for the whole beam): the FE frequencies converge to the exact ones."""
    sec = timo_section(0.02, 0.01)
    L = 0.05
    exact = analytic_cf(float(sec.EIy), float(sec.GAz), float(sec.rhoA), float(sec.rhoIy), L)
    eb = CF_BETA**2 * np.sqrt(float(sec.EIy) / (float(sec.rhoA) * L**4))
    assert np.all(exact < eb * 0.99)  # the case is genuinely shear-dominated
    errs = []
    for n in (4, 8, 16, 32):
        K, M = chain(n, sec, L)
        errs.append(plane_freqs(K, M, n, "w")[:4] / exact - 1)
    errs = np.array(errs)
    assert np.all(errs > 0)  # Rayleigh-Ritz upper bounds
    assert errs[2, :3].max() < 5e-3, errs[2]  # the 0.5 % with 16 elements (modes 1-3)
    assert errs[3].max() < 2.5e-3, errs[3]  # and all four with 32
    assert errs[3, 0] < 1e-5, errs[3]
    # O(h^2): the shear strain is constant over an element (exact statically, not dynamically)
    np.testing.assert_allclose(errs[2] / errs[3], 4.0, rtol=0.05)


def test_no_shear_locking():
    """L/h = 1000, one element: the tip deflection is exact (bending + shear), not locked."""
    sec = timo_section(0.02, 0.001)
    L = 1.0
    K, _ = chain(1, sec, L)
    for load, EI, GA in ((W, sec.EIy, sec.GAz), (V, sec.EIz, sec.GAy)):
        u = tip(K, 1, load)
        exact = L**3 / (3 * float(EI)) + L / float(GA)
        assert u[6 + load] == pytest.approx(exact, rel=1e-10)
        u = tip(K, 1, load, extra_fixed=(TY if load == W else TZ,))
        assert u[6 + load] == pytest.approx(L**3 / (12 * float(EI)) + L / float(GA), rel=1e-10)
    # coarse meshes are no stiffer than Euler-Bernoulli's (locking would make them far stiffer)
    ke, me = chain(2, eb_part(sec), L)
    kt, mt = chain(2, sec, L)
    ft, fe = plane_freqs(kt, mt, 2, "w"), plane_freqs(ke, me, 2, "w")
    assert np.all(ft <= fe)
    assert ft[0] > fe[0] * (1 - 1e-6)  # (higher modes: the physical beta_n^2 (r^2 + s^2) shift)
    assert np.all(ft > fe * (1 - 5e-5))


_global = jax.jit(lambda xi, xj, vecxz, base, patch, fa, fb: _rot(xi, xj, vecxz, base, patch, fa, fb))


def _rot(xi, xj, vecxz, base, patch, fa, fb):
    R, L = frame.local_frame(xi, xj, vecxz)
    k, m = frame.element_matrices(L, base, patch, fa * L, fb * L)
    T = frame.transform(R)
    return T.T @ k @ T, T.T @ m @ T


def _rigid(points):
    cols = []
    for k in range(6):
        t, th = np.zeros(3), np.zeros(3)
        (t if k < 3 else th)[k % 3] = 1.0
        cols.append(np.concatenate([np.concatenate([t + np.cross(th, p), th]) for p in points]))
    return np.stack(cols, axis=1)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), b=st.floats(0.002, 0.05), h=st.floats(0.001, 0.03),
       hp=st.floats(0.0, 0.003), fa=st.floats(0.0, 1.0), fb=st.floats(0.0, 1.0), L=st.floats(0.002, 0.5))
def test_free_element_has_six_rigid_modes(seed, b, h, hp, fa, fb, L):
    rng = np.random.default_rng(seed)
    fa, fb = min(fa, fb), max(fa, fb)
    base = timo_section(b, h)
    patch = timo_section(b, hp, E=E_P, G=G_P, rho=RHO_P) if hp > 0 else zeros_like(base)
    xi = rng.normal(size=3)
    xj = xi + L * Rotation.random(random_state=rng).apply([1.0, 0.0, 0.0])
    k, m = (np.asarray(x) for x in _global(jnp.asarray(xi), jnp.asarray(xj), jnp.asarray(rng.normal(size=3)),
                                           base, patch, jnp.asarray(fa), jnp.asarray(fb)))
    np.testing.assert_allclose(k, k.T, rtol=0, atol=1e-13 * np.abs(k).max())
    np.testing.assert_allclose(m, m.T, rtol=0, atol=1e-13 * np.abs(m).max())
    d = 1 / np.sqrt(np.diag(k))
    ek = np.linalg.eigvalsh(d[:, None] * k * d[None, :])
    assert np.sum(np.abs(ek) < 1e-9 * ek.max()) == 6, ek
    assert ek[6] > 1e-8 * ek.max(), ek
    assert np.linalg.eigvalsh(m).min() > 0
    r = _rigid([xi, xj])
    assert np.abs(k @ r).max() < 1e-9 * np.abs(k).max() * np.abs(r).max()


# ------------------------------------------------------------- partial coverage
BASE = timo_section(0.02, 0.005)
PATCH = timo_section(0.02, 0.002, E=E_P, G=G_P, rho=RHO_P)


def _sum(a, b):
    return jax.tree_util.tree_map(lambda x, y: x + y, a, b)


def test_full_and_empty_coverage_need_no_special_case():
    L = jnp.asarray(0.055)
    z = jnp.zeros(())
    one = lambda *args: elements(*jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], args))  # noqa: E731
    k_lam, m_lam = one(L, BASE, PATCH, z, L)
    k_sum, m_sum = one(L, _sum(BASE, PATCH), zeros_like(BASE), z, z)
    k_b, m_b = one(L, BASE, PATCH, L, L)
    k_0, m_0 = one(L, BASE, zeros_like(BASE), z, z)
    for x, y in ((k_lam, k_sum), (m_lam, m_sum), (k_b, k_0), (m_b, m_0)):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-13 * np.abs(y).max())


def _stepped_tip_exact(frac0, frac1, length, EI0, EI1, GA0, GA1):
    """Tip deflection, unit tip load: section 1 on [frac0, frac1] L, section 0 elsewhere."""
    a, b = frac0 * length, frac1 * length

    def seg(x0, x1, EI, GA):
        return ((length - x0) ** 3 - (length - x1) ** 3) / (3 * EI) + (x1 - x0) / GA

    return seg(0, a, EI0, GA0) + seg(a, b, EI1, GA1) + seg(b, length, EI0, GA0)


@pytest.mark.parametrize("n", [1, 3])
def test_partial_coverage_statically_exact(n):
    length, f0, f1 = 0.055, 0.2, 0.7
    Le = length / n
    cover = [(float(np.clip(f0 * length - e * Le, 0, Le)), float(np.clip(f1 * length - e * Le, 0, Le)))
             for e in range(n)]
    K, _ = chain(n, BASE, length, PATCH, cover)
    lam = _sum(BASE, PATCH)
    for load, EI, GA in ((W, "EIy", "GAz"), (V, "EIz", "GAy")):
        exact = _stepped_tip_exact(f0, f1, length, float(getattr(BASE, EI)), float(getattr(lam, EI)),
                                   float(getattr(BASE, GA)), float(getattr(lam, GA)))
        assert tip(K, n, load)[6 * n + load] == pytest.approx(exact, rel=1e-10)
    exact_ax = (1 - (f1 - f0)) * length / float(BASE.EA) + (f1 - f0) * length / float(lam.EA)
    assert tip(K, n, U)[6 * n + U] == pytest.approx(exact_ax, rel=1e-12)


def test_partial_coverage_frequencies_against_fine_mesh():
    """Cantilever with a 20-70 % patch: n elements vs 40 with the patch ends on nodes.

    The coverage error is compared with the discretisation error of the same mesh on a
    uniform beam: exact coverage adds nothing beyond it (the legacy cubic element does).
    """
    length, ref_n = 0.055, 40

    def cov(n):
        Le = length / n
        return [(float(np.clip(0.2 * length - e * Le, 0, Le)), float(np.clip(0.7 * length - e * Le, 0, Le)))
                for e in range(n)]

    ref = plane_freqs(*chain(ref_n, BASE, length, PATCH, cov(ref_n)), ref_n, "w")[:3]
    bare_ref = plane_freqs(*chain(ref_n, BASE, length), ref_n, "w")[:3]
    for n in (1, 2, 4):
        f = plane_freqs(*chain(n, BASE, length, PATCH, cov(n)), n, "w")[:3]
        bare = plane_freqs(*chain(n, BASE, length), n, "w")[:3]
        m = min(len(f), 3)
        err, disc = f[:m] / ref[:m] - 1, bare[:m] / bare_ref[:m] - 1
        eb = plane_freqs(*chain(n, eb_part(BASE), length, eb_part(PATCH), cov(n)), n, "w")[0]
        eb_ref = plane_freqs(*chain(ref_n, eb_part(BASE), length, eb_part(PATCH), cov(ref_n)), ref_n, "w")[0]
        # one element: the static shapes of the stepped beam are not its mode (1.0 % vs 0.53 %
        # for the uniform beam); from two elements on, coverage adds little to the mesh error
        # (measured: x1.02 at n = 2, x1.12 at n = 4)
        assert err[0] < (2.5 if n == 1 else 1.25) * disc[0], (n, err, disc)
        assert err[0] < eb / eb_ref - 1, (n, err[0], eb / eb_ref - 1)
    assert err[0] < 2e-4, err  # n = 4: 1.05e-4 (the uniform beam's mesh error: 0.94e-4)


def _with_patch(d, start, extent):
    p = d.piezo
    return d.replace(piezo=p.__class__(thickness=p.thickness, start=jnp.full(8, start), extent=jnp.full(8, extent),
                                       gc=p.gc, beams=p.beams))


@pytest.mark.slow
def test_platform_partial_coverage_exact_whatever_n_sub():
    """The issue's case: patches on 20-70 % of each beam, n_sub = 1 vs n_sub = 10 (ends on nodes)."""
    f = {}
    for n in (1, 10):
        d = _with_patch(paper_design(n_sub=n, beam_theory="timoshenko"), 0.2, 0.5)
        f[n] = np.asarray(modes(d, 6).frequencies_hz)
    np.testing.assert_allclose(f[1], f[10], rtol=5e-3)
    assert abs(f[1][0] / f[10][0] - 1) < 1e-3


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_patch_end_vectors():
    L, a, b = jnp.asarray(0.055), jnp.asarray(0.011), jnp.asarray(0.0385)
    # Euler-Bernoulli sections: the same numbers as the piezo module's vectors
    du, dw = frame.patch_end_vectors(L, eb_part(BASE), eb_part(PATCH), a, b)
    du0, dw0 = element_piezo_vectors(L, a, b)
    np.testing.assert_allclose(du, du0, rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(dw, dw0, rtol=1e-14, atol=1e-14)
    # full coverage: nodal quantities, theory-independent
    z = jnp.zeros(())
    for x, y in zip(frame.patch_end_vectors(L, BASE, PATCH, z, L), element_piezo_vectors(L, z, L), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-13, atol=1e-13)
    # statics: opposite unit moments at a and b on a one-element cantilever -> exact tip response
    K, _ = chain(1, BASE, 0.055, PATCH, [(float(a), float(b))])
    _, dpsi = frame.patch_end_vectors(L, BASE, PATCH, a, b)
    f = -np.asarray(dpsi)  # moment +1 on theta_y at b, -1 at a (w' = -theta_y)
    free = np.arange(6, 12)
    u = np.linalg.solve(K[np.ix_(free, free)], f[free])
    EI1 = float(BASE.EIy + PATCH.EIy)
    Lf, af, bf = float(L), float(a), float(b)
    assert u[TY] == pytest.approx((bf - af) / EI1, rel=1e-10)
    assert u[W] == pytest.approx(-((Lf - af) ** 2 - (Lf - bf) ** 2) / (2 * EI1), rel=1e-10)


# --------------------------------------------------------------------- gradients
@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_element_gradients_against_finite_differences():
    def f(x):
        L, a, b, ga, ri = x
        base = BASE._replace(GAz=ga, rhoIy=ri)
        k, m = frame.element_matrices(L, base, PATCH, a, b)
        return jnp.concatenate([k.ravel() / 1e6, m.ravel() * 1e3])

    f = jax.jit(f)
    x0 = jnp.asarray([0.055, 0.01, 0.04, float(BASE.GAz), float(BASE.rhoIy)])
    jac = np.asarray(jax.jacfwd(f)(x0))
    jrev = np.asarray(jax.jacrev(f)(x0))
    np.testing.assert_allclose(jac, jrev, rtol=1e-10, atol=1e-12 * np.abs(jac).max())
    for i in range(5):
        h = 1e-6 * float(x0[i])
        e = jnp.zeros(5).at[i].set(h)
        fd = (np.asarray(f(x0 + e)) - np.asarray(f(x0 - e))) / (2 * h)
        scale = np.abs(jac[:, i]).max()
        np.testing.assert_allclose(jac[:, i], fd, rtol=1e-5, atol=1e-6 * scale)


@pytest.mark.slow
def test_platform_gradients_against_finite_differences():
    d0 = paper_design(beam_theory="timoshenko")

    def f1(x):
        r, start = x
        g = d0.geometry
        d = _with_patch(d0.replace(geometry=g.__class__(radius=jnp.full(4, r), rwa_height=g.rwa_height,
                                                        fold_angle=g.fold_angle, vertical_lengths=g.vertical_lengths,
                                                        horizontal_lengths=g.horizontal_lengths)), start, 0.6)
        w2 = modes(d, 6, check=False).omega2
        return jnp.stack([w2[0] + w2[1], w2[2], w2[3]])  # cluster-invariant

    f1 = jax.jit(f1)
    x0 = jnp.asarray([float(d0.geometry.radius[0]), 0.15])
    jac = np.asarray(jax.jacfwd(f1)(x0))
    for i, h in enumerate((1e-6, 1e-6)):
        e = jnp.zeros(2).at[i].set(h)
        fd = (np.asarray(f1(x0 + e)) - np.asarray(f1(x0 - e))) / (2 * h)
        np.testing.assert_allclose(jac[:, i], fd, rtol=1e-5)
    assert np.all(np.abs(jac[:, 1]) > 0)


# ------------------------------------------------------------------- the design
def test_paper_design_theories():
    assert paper_design().beam_theory == "timoshenko"  # the default
    eb = paper_design(beam_theory="euler_bernoulli")
    assert eb.beam_theory == "euler_bernoulli"
    assert isinstance(frame.section_properties(eb)[0], frame.SectionProps)
    k0, m0 = jax.jit(frame.assemble)(eb)
    k1, m1 = jax.jit(frame.assemble)(paper_design(beam_theory="euler_bernoulli", n_sub=1))
    assert np.array_equal(k0, k1) and np.array_equal(m0, m1)
    t = paper_design(beam_theory="timoshenko")
    assert isinstance(frame.section_properties(t)[0], frame.TimoshenkoSection)
    m = modes(t, 6)
    f = np.asarray(m.frequencies_hz)
    np.testing.assert_allclose(f, PAPER_TABLE3_EQUATION, rtol=5e-9)
    assert classify_modes(m, t) == ("rock", "rock", "vertical", "torsion", "horizontal", "horizontal")
    # the EB-calibrated geometry under Timoshenko is softer: shear matters on the stubs
    f_eb_geo = np.asarray(modes(eb.replace(beam_theory="timoshenko"), 6).frequencies_hz)
    assert np.all(f_eb_geo < np.asarray(PAPER_TABLE3_EQUATION) * 0.997)
    with pytest.raises(ValueError, match="beam_theory"):
        paper_design(beam_theory="bernoulli")
    with pytest.raises(ValueError, match="beam_theory must be one of"):
        validate_design(Design(**{**t.__dict__, "beam_theory": "rayleigh"}))
    with pytest.raises(ValueError, match="shear_coef"):
        validate_design(t.replace(sections=t.sections.__class__(
            width=t.sections.width, thickness=t.sections.thickness, shear_coef=-t.sections.shear_coef)))


def test_section_data_for_exports():
    for theory in ("euler_bernoulli", "timoshenko"):
        d = paper_design(beam_theory=theory)
        s = frame.section_data(d)
        b, h = 0.02, 0.005
        np.testing.assert_allclose(s["shear_area_y"], K_RECT * b * h, rtol=1e-14)
        np.testing.assert_allclose(s["shear_area_z"], K_RECT * b * h, rtol=1e-14)
        piezo = np.isin(frame.mesh(1).beam, (5, 6, 7, 8, 13, 14, 15, 16))
        lam_ay = K_RECT * (b * h + G_P / G_AL * 2 * b * 0.001)
        np.testing.assert_allclose(np.asarray(s["shear_area_y_laminate"])[piezo], lam_ay, rtol=1e-12)
        Iy_p = (2 / 3) * b * ((h / 2 + 0.001) ** 3 - (h / 2) ** 3)
        Iz_p = 2 * 0.001 * b**3 / 12
        polar = RHO_AL * (b * h**3 + h * b**3) / 12 + RHO_P * (Iy_p + Iz_p)
        np.testing.assert_allclose(np.asarray(s["polar_mass_inertia_laminate"])[piezo], polar, rtol=1e-12)
        np.testing.assert_allclose(np.asarray(s["polar_mass_inertia_laminate"])[~piezo],
                                   RHO_AL * (b * h**3 + h * b**3) / 12, rtol=1e-12)
        gj = np.asarray(frame.section_properties(d)[0].GJ + frame.section_properties(d)[1].GJ)
        np.testing.assert_allclose(np.asarray(s["torsion_constant_laminate"]), gj / G_AL, rtol=1e-14)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (10 s on the 2-core machine)
def test_timoshenko_platform_under_jit_vmap():
    d = paper_design(beam_theory="timoshenko")
    radii = jnp.asarray([0.048, 0.05, 0.052])

    def f(r):
        g = d.geometry
        dd = d.replace(geometry=g.__class__(radius=jnp.full(4, r), rwa_height=g.rwa_height, fold_angle=g.fold_angle,
                                            vertical_lengths=g.vertical_lengths,
                                            horizontal_lengths=g.horizontal_lengths))
        K, M = frame.assemble(dd)
        return jnp.trace(K), jnp.trace(M)

    kt, mt = jax.jit(jax.vmap(f))(radii)
    f_jit = jax.jit(f)
    for i, r in enumerate(np.asarray(radii)):
        k1, m1 = f_jit(jnp.asarray(r))
        assert float(kt[i]) == pytest.approx(float(k1), rel=1e-12)
        assert float(mt[i]) == pytest.approx(float(m1), rel=1e-12)
