"""Piezo actuator and sensor maps against static analytic cases (Eq. 22-38)."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxplat.design import paper_design
from jaxplat.structure.frame import SectionProps, element_matrices
from jaxplat.structure.piezo import element_piezo_vectors, piezo_vectors

E_B, E_P, HB, HP, B, D31 = 73.1e9, 109.9e9, 0.005, 0.001, 0.02, 320e-12
L_BEAM = 0.055


def _laminate():
    EIb = E_B * B * HB**3 / 12
    EIp = E_P * (2 / 3) * B * ((HB / 2 + HP) ** 3 - (HB / 2) ** 3)
    EAb, EAp = E_B * B * HB, E_P * 2 * B * HP
    base = SectionProps(*(jnp.asarray(v) for v in (EAb, EIb, 10 * EIb, EIb, 1.0, 1e-4)))
    patch = SectionProps(*(jnp.asarray(v) for v in (EAp, EIp, 10 * EIp, EIp, 1.0, 1e-4)))
    return base, patch, EIb + EIp, EAb + EAp


def _cantilever(n, a_frac, b_frac):
    """n elements along x; layers over [a, b] (fractions, on element boundaries); clamp at x = 0."""
    base, patch, _, _ = _laminate()
    le = L_BEAM / n
    nd = 6 * (n + 1)
    K = np.zeros((nd, nd))
    f = np.zeros(nd)
    zp = HB / 2 + HP / 2
    Np = B * E_P * D31  # per volt
    for e in range(n):
        x0 = e * le
        lo = np.clip(a_frac * L_BEAM - x0, 0, le)
        hi = np.clip(b_frac * L_BEAM - x0, 0, le)
        k, _ = element_matrices(jnp.asarray(le), base, patch, jnp.asarray(lo), jnp.asarray(hi))
        du, dw = element_piezo_vectors(jnp.asarray(le), jnp.asarray(lo), jnp.asarray(hi))
        sl = slice(6 * e, 6 * e + 12)
        K[sl, sl] += np.asarray(k)
        f[sl] += Np * np.asarray(du - zp * dw)
    free = np.arange(6, nd)
    q = np.zeros(nd)
    q[free] = np.linalg.solve(K[np.ix_(free, free)], f[free])
    return q


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (7 s on the 2-core machine)
def test_cantilever_full_layer_tip_slope_and_deflection():
    """One actuated layer over the whole cantilever: a pure end moment M_p = b E_p d31 z_p V.

    Exact: w'(L) = -M_p L / EI, w(L) = -M_p L^2 / (2 EI), u(L) = N_p L / EA.
    """
    _, _, EI, EA = _laminate()
    Mp = B * E_P * D31 * (HB / 2 + HP / 2)
    q = _cantilever(1, 0.0, 1.0)
    w_tip, thy_tip, u_tip = q[6 + 2], q[6 + 4], q[6 + 0]
    np.testing.assert_allclose(w_tip, -Mp * L_BEAM**2 / (2 * EI), rtol=1e-12)
    np.testing.assert_allclose(-thy_tip, -Mp * L_BEAM / EI, rtol=1e-12)  # w' = -theta_y
    np.testing.assert_allclose(u_tip, B * E_P * D31 * L_BEAM / EA, rtol=1e-12)
    # order of magnitude for the docs: about 58 nm per volt at the tip of a 55 mm cantilever
    assert 5e-8 < abs(w_tip) < 6e-8


@pytest.mark.parametrize("a,b", [(0.0, 0.5), (0.25, 0.75), (0.5, 1.0)])
def test_cantilever_partial_layer(a, b):
    """Layer over [a, b]: curvature -M_p/EI_lam inside, none outside (bare beam carries no moment).

    Tip slope -M_p (b - a) L / EI_lam; tip deflection -M_p/EI_lam * int_a^b (L - x) dx.
    """
    _, _, EI, _ = _laminate()
    Mp = B * E_P * D31 * (HB / 2 + HP / 2)
    q = _cantilever(4, a, b)
    A, Bx = a * L_BEAM, b * L_BEAM
    slope = -Mp * (Bx - A) / EI
    defl = -Mp / EI * (L_BEAM * (Bx - A) - 0.5 * (Bx**2 - A**2))
    tip = 6 * 4
    np.testing.assert_allclose(-q[tip + 4], slope, rtol=1e-10)
    np.testing.assert_allclose(q[tip + 2], defl, rtol=1e-10)


def test_element_vectors_are_end_differences():
    L = jnp.asarray(0.055)
    du, dw = element_piezo_vectors(L, jnp.asarray(0.0), L)
    # full coverage: u2 - u1 and w'(L) - w'(0) = -(thy2 - thy1)
    np.testing.assert_allclose(np.asarray(du)[[0, 6]], [-1, 1], atol=1e-15)
    np.testing.assert_allclose(np.asarray(dw)[[4, 10]], [1, -1], atol=1e-15)
    assert np.count_nonzero(np.asarray(dw)) == 2


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_pairs_collocated_and_on_their_beams():
    """Each pair's actuator and sensor act on the same DOF.  The lower (sensing) layer strains
    opposite to the upper one in bending and its electrodes are wired reversed, so the
    bending parts agree in sign (collocated) and the axial parts are opposite."""
    d = paper_design()
    act, sen = piezo_vectors(d)
    act, sen = np.asarray(act), np.asarray(sen)
    assert act.shape == (150, 8)
    for i in range(8):
        nz_a = set(np.nonzero(np.abs(act[:, i]) > 0)[0])
        nz_s = set(np.nonzero(np.abs(sen[:, i]) > 0)[0])
        assert nz_a == nz_s
        # 2 nodes x (3 translations/rotations touched) of beam (5..8, 13..16)
        nodes = {j // 6 for j in nz_a}
        assert len(nodes) == 2
    # with d31 E_p = e31: sensor = -b e31 (du + z dw), actuator = b E_p d31 (du - z dw)
    s = act - sen  # = 2 b e31 du  (only axial DOF along the beam)
    dfr = -(act + sen)  # = 2 b e31 z dw (only bending rotations)
    for i in range(8):
        assert np.allclose(s[:, i] @ dfr[:, i], 0.0, atol=1e-30)


def test_actuator_voltage_field_limit_units():
    """50 V across 1 mm is 0.05 kV/mm: the paper's limit is well inside soft-PZT ratings."""
    d = paper_design()
    field_kv_per_mm = 50.0 / float(d.piezo.thickness[0]) / 1e6
    assert field_kv_per_mm == pytest.approx(0.05)
