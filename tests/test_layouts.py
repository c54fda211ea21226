"""Transducer layouts (jaxplat.structure.piezo, PiezoLayout.layout) and the damping model."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_trees_allclose

from jaxplat.design import paper_design, validate_design
from jaxplat.plant.statespace import damping_zeta, rayleigh_zeta, reduced_plant
from jaxplat.structure.piezo import piezo_vectors


def _with_layout(d, layout, split=0.5):
    return d.replace(piezo=d.piezo.__class__(
        thickness=d.piezo.thickness, start=d.piezo.start, extent=d.piezo.extent, gc=d.piezo.gc,
        split=jnp.asarray(split), beams=d.piezo.beams, layout=layout))


def _with_modal(d, zeta=0.005):
    from dataclasses import replace
    return d.replace(damping=replace(d.damping, model="modal", modal_zeta=jnp.asarray(zeta)))


@pytest.fixture(scope="module")
def full_models():
    d = _with_modal(paper_design())
    out = {}
    for lay in ("opposite_face", "same_face_split", "bimorph_differential"):
        out[lay] = reduced_plant(_with_layout(d, lay), f_max_hz=1e12)
    return out


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (12 s on the 2-core machine)
def test_default_layout_is_bit_identical_to_explicit_opposite_face():
    d = paper_design()
    a0, s0 = piezo_vectors(d)
    a1, s1 = piezo_vectors(_with_layout(d, "opposite_face", split=0.3))  # split unused
    assert np.array_equal(np.asarray(a0), np.asarray(a1))
    assert np.array_equal(np.asarray(s0), np.asarray(s1))
    assert d.piezo.layout == "opposite_face" and d.damping.model == "rayleigh"
    w = jnp.asarray([100.0, 1e4])
    assert np.array_equal(np.asarray(damping_zeta(w, d.damping)), np.asarray(rayleigh_zeta(w, d.damping)))


@pytest.mark.parametrize("layout", ["same_face_split", "bimorph_differential"])
def test_split_layouts_sensor_proportional_to_actuator(layout):
    d = paper_design()
    s = 0.3
    act, sen = piezo_vectors(_with_layout(d, layout, s))
    ratio = s * d.pzt.d31 * d.pzt.E / ((1 - s) * d.pzt.E * d.pzt.d31)
    np.testing.assert_allclose(np.asarray(sen), np.asarray(ratio * act), rtol=1e-12, atol=1e-30)


def test_opposite_face_axial_part_is_anti_collocated():
    # recover the faces' strain integrals from the split layouts, then check the
    # paper layout: bending parts of the same sign, axial parts of opposite sign
    d = paper_design()
    s = 0.5
    np_ = float(d.sections.width[4] * d.pzt.E * d.pzt.d31)
    cs = float(d.sections.width[4] * d.pzt.d31 * d.pzt.E)
    a_same, _ = piezo_vectors(_with_layout(d, "same_face_split", s))
    a_bim, _ = piezo_vectors(_with_layout(d, "bimorph_differential", s))
    e_up = np.asarray(a_same) / ((1 - s) * np_)
    e_lo = e_up - np.asarray(a_bim) / ((1 - s) * np_)
    axial, bend = 0.5 * (e_up + e_lo), 0.5 * (e_up - e_lo)
    act, sen = (np.asarray(x) for x in piezo_vectors(d))
    scale = np.max(np.abs(act))
    np.testing.assert_allclose(act, np_ * (axial + bend), atol=1e-12 * scale)
    np.testing.assert_allclose(sen, cs * (bend - axial), atol=1e-12 * np.max(np.abs(sen)))
    assert np.linalg.norm(axial) > 0.1 * np.linalg.norm(bend)


def test_bimorph_has_no_axial_force():
    d = paper_design()
    act, _ = piezo_vectors(_with_layout(d, "bimorph_differential"))
    act_o, _ = piezo_vectors(d)
    # summed over the pair the equal and opposite end loads cancel; the bimorph's
    # loads are pure moments, so its translational entries vanish on every element end
    m = np.asarray(act).reshape(-1, 6, 8)
    assert np.max(np.abs(m[:, :3, :])) < 1e-12 * np.max(np.abs(np.asarray(act_o)))


@pytest.mark.slow
def test_same_face_split_cb_psd_and_dvf_stable_every_truncation(full_models):
    red = full_models["same_face_split"]
    r_all = red.n_modes
    B, C = np.asarray(red.plant.B), np.asarray(red.plant.C)
    worst = -np.inf
    for r in range(6, r_all + 1):
        idx = np.r_[0:r, r_all:r_all + r]
        Ar = np.asarray(red.plant.A)[np.ix_(idx, idx)]
        Br, Cr = B[idx], C[:, idx]
        cb = Cr @ Br
        assert np.min(np.linalg.eigvalsh(0.5 * (cb + cb.T))) >= -1e-12 * np.max(np.abs(cb))
        for g in (1e-1, 1e1, 1e3, 1e5):
            lam = np.linalg.eigvals(Ar - g * Br @ Cr)
            worst = max(worst, float(np.max(lam.real)))
    assert worst < 0.0


@pytest.mark.slow
def test_opposite_face_dvf_unstable_somewhere(full_models):
    # the oracle above can fail: the paper's layout is unstable on some truncation/gain
    red = full_models["opposite_face"]
    A, B, C = (np.asarray(x) for x in (red.plant.A, red.plant.B, red.plant.C))
    worst = max(float(np.max(np.linalg.eigvals(A - g * B @ C).real)) for g in (1e3, 1e4, 1e5))
    assert worst > 0.0


@pytest.mark.slow
def test_split_fraction_is_differentiable():
    d = paper_design()

    def f(s):
        red = reduced_plant(_with_layout(d, "same_face_split", s), 6)
        return jnp.trace(red.plant.C @ red.plant.B)

    s0, h = 0.4, 1e-6
    g = jax.grad(f)(s0)
    fd = (f(s0 + h) - f(s0 - h)) / (2 * h)
    np.testing.assert_allclose(float(g), float(fd), rtol=1e-6)
    # C B ~ s (1 - s): its derivative changes sign at s = 1/2
    assert float(jax.grad(f)(0.3)) > 0 > float(jax.grad(f)(0.7))


@pytest.mark.slow
def test_modal_damping_model_one_zeta_for_all_modes():
    """The scalar case of the per-mode check below (a second compilation of the plant)."""
    d = _with_modal(paper_design(), 0.01)
    red = reduced_plant(d, 6)
    assert_trees_allclose(red.zeta, jnp.full(6, 0.01), rtol=0)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_modal_damping_model_and_validation():
    with pytest.raises(ValueError, match="damping.modal_zeta"):
        validate_design(_with_modal(paper_design(), 1.5))
    with pytest.raises(ValueError, match="piezo.layout"):
        validate_design(_with_layout(paper_design(), "sideways"))
    with pytest.raises(ValueError, match="piezo.split"):
        validate_design(_with_layout(paper_design(), "same_face_split", 0.0))
    per_mode = jnp.linspace(0.001, 0.01, 10)
    red = reduced_plant(_with_modal(paper_design(), per_mode), 6)
    assert_trees_allclose(red.zeta, per_mode[:6], rtol=0)
