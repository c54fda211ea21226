"""One platform on the realistic plant (jaxplat.realistic) and the charge-amplifier sensor (jaxplat.plant.evalplant)."""

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplat.control import loop as L
from jaxplat.control.compensator import delay_compensator, scale_compensator
from jaxplat.control.controllers import pof_compensator
from jaxplat.design import paper_design
from jaxplat.montecarlo import evaluate_realistic, make_realistic_sample_fn
from jaxplat.plant.evalplant import (
    CHARGE_GAIN,
    charge_ratio,
    evaluation_plant,
    evaluation_plant_from_model,
    realistic_design,
)
from jaxplat.plant.scatter import Scatter
from jaxplat.plant.statespace import reduced_plant
from jaxplat.realistic import realistic_loop

TAU, N = 127.3e-6, 4


@pytest.fixture(scope="module")
def modal():
    d = realistic_design(paper_design(), 0.005, "bimorph_differential")
    return d, reduced_plant(d, f_max_hz=np.inf)


def _ss(ev):
    A, B, C = (np.asarray(x) for x in (ev.plant.A, ev.plant.B, ev.plant.C))
    return control.ss(A, B, C, np.zeros((C.shape[0], B.shape[1])))


@pytest.mark.parametrize("aa_order", [0, 2])
def test_charge_output_is_the_scaled_integral_of_the_current_output(modal, aa_order):
    """G_q Q = (G_q / G_c) * integral of G_c dQ/dt: H_charge(s) * s = (G_q / G_c) H_current(s)."""
    d, full = modal
    ratio = float(charge_ratio(d))
    assert ratio == pytest.approx(CHARGE_GAIN / 1e4)  # the paper's G_c = 1e4 V/A
    kw = dict(n_modes=12, aa_order=aa_order, full=full, static=False)
    hq = _ss(evaluation_plant(d, sensor="charge", **kw))
    hi = _ss(evaluation_plant(d, **kw))
    w = 2 * np.pi * np.array([5.0, 46.0, 300.0, 1500.0, 6000.0])
    fq = hq.frequency_response(w).complex  # (p, m, F)
    fi = hi.frequency_response(w).complex
    lhs = fq * (1j * w)[None, None, :]
    rhs = ratio * fi
    err = np.max(np.abs(lhs - rhs), axis=(0, 1)) / np.max(np.abs(rhs), axis=(0, 1))
    assert np.all(err < 1e-9), err
    # and the unfiltered sensor rows of z are the same signal without the AA filter
    ev = evaluation_plant(d, sensor="charge", **kw)
    assert np.allclose(np.asarray(ev.Cz[:8, 12:24]), 0.0) and not np.allclose(np.asarray(ev.Cz[:8, :12]), 0.0)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_charge_static_correction_restores_the_dc_gain_of_the_full_plant(modal):
    d, full = modal

    def dc(ev):
        A, B, C, E = (np.asarray(x) for x in (ev.plant.A, ev.plant.B, ev.plant.C, ev.plant.E))
        x_u, x_w = -np.linalg.solve(A, B), -np.linalg.solve(A, E)
        return dict(y_u=C @ x_u, y_w=C @ x_w, z_u=np.asarray(ev.Cz) @ x_u + np.asarray(ev.Dzu),
                    z_w=np.asarray(ev.Cz) @ x_w + np.asarray(ev.Dzw))

    ref = dc(evaluation_plant(d, aa_order=2, full=full, sensor="charge"))  # every mode: nothing to correct
    cor = dc(evaluation_plant(d, n_modes=6, aa_order=2, full=full, sensor="charge"))
    raw = dc(evaluation_plant(d, n_modes=6, aa_order=2, full=full, sensor="charge", static=False))
    for k in ref:
        scale = np.max(np.abs(ref[k]))
        assert np.max(np.abs(cor[k] - ref[k])) <= 1e-10 * scale, k
    # without the correction the 6-mode charge signal misses most of the static compliance
    assert np.max(np.abs(raw["y_u"] - ref["y_u"])) > 0.5 * np.max(np.abs(ref["y_u"]))
    # the rate sensor has no static feed-through at all
    ev_i = evaluation_plant(d, n_modes=6, aa_order=2, full=full)
    assert np.all(np.asarray(ev_i.Dzu[:8]) == 0.0)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (11 s on the 2-core machine)
def test_rate_sensor_static_correction_enters_the_loop_through_the_aa_filter(modal):
    """The truncated modes' quasi-static rate signal D_r v' is realised through the AA filter.

    Two independent checks: the corrected current plant is exactly s / (G_q / G_c) times
    the corrected charge plant (whose correction is the plain feed-through D_q = (G_q /
    G_c) D_r); and below the first mode its filtered signal is the 102-mode plant's,
    which the uncorrected 6-mode plant misses by most of the collocated compliance.
    """
    d, full = modal
    ratio = float(charge_ratio(d))
    kw = dict(n_modes=6, aa_order=2, full=full)
    hi, hq = _ss(evaluation_plant(d, **kw)), _ss(evaluation_plant(d, sensor="charge", **kw))
    w = 2 * np.pi * np.array([5.0, 20.0, 46.0, 300.0, 1500.0])
    fi, fq = hi.frequency_response(w).complex, hq.frequency_response(w).complex
    err = np.max(np.abs(fq * (1j * w)[None, None, :] - ratio * fi), axis=(0, 1)) / np.max(np.abs(ratio * fi), axis=(0, 1))
    assert np.all(err < 1e-9), err
    # against every mode, below the first mode (46 Hz): quasi-static error O((f / f_7)^2)
    w_lo = 2 * np.pi * np.array([5.0, 20.0])
    ref = _ss(evaluation_plant(d, aa_order=2, full=full)).frequency_response(w_lo).complex
    raw = _ss(evaluation_plant(d, static=False, **kw)).frequency_response(w_lo).complex
    scale = np.max(np.abs(ref), axis=(0, 1))
    e_cor = np.max(np.abs(fi[:, :, :2] - ref), axis=(0, 1)) / scale
    e_raw = np.max(np.abs(raw - ref), axis=(0, 1)) / scale
    assert np.all(e_cor < 2e-3) and np.all(e_raw > 0.3), (e_cor, e_raw)
    # a first-order filter cannot carry it (it would need a sensor feed-through): left out
    b1 = np.asarray(evaluation_plant(d, n_modes=6, aa_order=1, full=full).plant.B)
    b1_raw = np.asarray(evaluation_plant(d, n_modes=6, aa_order=1, full=full, static=False).plant.B)
    np.testing.assert_array_equal(b1, b1_raw)


def test_charge_sensor_errors(modal):
    d, full = modal
    with pytest.raises(ValueError, match="AA filter"):
        evaluation_plant(d, n_modes=6, aa_order=0, full=full, sensor="charge")
    with pytest.raises(ValueError, match="sensor"):
        evaluation_plant(d, n_modes=6, aa_order=2, full=full, sensor="voltage")
    with pytest.raises(ValueError, match="ratio"):
        evaluation_plant_from_model(full, 6, 2, 2000.0, sensor="charge")
    # no truncated modes or no correction: fine without a filter
    evaluation_plant(d, n_modes=6, aa_order=0, full=full, sensor="charge", static=False)


def _gains(p=8, g=2e-3):
    return -g * jnp.tile(jnp.eye(p)[None], (N, 1, 1))


@pytest.mark.slow
def test_zero_scatter_equals_the_nominal_loop_built_directly(modal):
    d, _ = modal
    W = 1e-3 * jnp.eye(3)
    lp = realistic_loop(d, tau=TAU, N=N, W=W, f_max_hz=8000.0)
    K = _gains()
    fn = make_realistic_sample_fn(d, K, lp, Scatter().scaled(0.0), seed=0)
    out = jax.jit(fn)(jnp.int32(3))
    ev = L.evaluation_plant(d, n_modes=lp.n_modes, aa_order=2, aa_cut_hz=2000.0,
                            full=reduced_plant(d, f_max_hz=np.inf))
    fs = L.sample_fast(ev, TAU, N, W)
    comp = delay_compensator(pof_compensator(K, TAU), 1)
    cl = L.loop_response(fs, comp)
    op = L.loop_response(fs, scale_compensator(comp, 0.0))
    cl2 = L.loop_response(fs, scale_compensator(comp, 2.0))
    assert bool(cl.stable) and bool(out["stable"]) and bool(out["valid"])
    # different eigenvector bases (projected form vs eigh) and squarings: round-off only
    np.testing.assert_allclose(np.asarray(out["z_rms_closed"]), np.asarray(cl.z_rms), rtol=1e-8)
    np.testing.assert_allclose(np.asarray(out["z_rms_open"]), np.asarray(op.z_rms), rtol=1e-8)
    np.testing.assert_allclose(np.asarray(out["voltage_3sigma_v"]), np.max(np.asarray(cl.u_peak)), rtol=1e-8)
    np.testing.assert_allclose(float(out["spectral_radius"]), float(cl.spectral_radius), rtol=1e-10)
    np.testing.assert_allclose(float(out["spectral_radius_2x"]), float(cl2.spectral_radius), rtol=1e-9)
    att = 20 * np.log10(np.asarray(op.z_rms) / np.asarray(cl.z_rms))
    np.testing.assert_allclose(np.asarray(out["attenuation_db"]), att[:8], rtol=1e-7, atol=1e-9)
    assert float(out["base_attenuation_db_min"]) == pytest.approx(att[11:14].min(), rel=1e-7, abs=1e-9)


@pytest.mark.slow
def test_vmapped_realistic_samples_equal_single_evaluations(modal):
    d, _ = modal
    lp = realistic_loop(d, tau=TAU, N=N, W=1e-3 * jnp.eye(3), f_max_hz=3000.0)
    fn = make_realistic_sample_fn(d, _gains(), lp, Scatter(), seed=5)
    idx = jnp.arange(3, dtype=jnp.int32)
    batch = jax.jit(jax.vmap(fn))(idx)
    one = jax.jit(fn)
    for i in range(3):
        single = one(idx[i])
        for k, v in single.items():
            np.testing.assert_allclose(np.asarray(batch[k][i]), np.asarray(v), rtol=1e-9, atol=1e-12, err_msg=k)
    # the samples differ (scatter is on)
    assert not np.allclose(np.asarray(batch["frequencies_hz"][0]), np.asarray(batch["frequencies_hz"][1]))


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget
def test_evaluate_realistic_direct_keys(modal):
    """The keys statistics() reads are present with their shapes (nominal, concrete)."""
    d, _ = modal
    lp = realistic_loop(d, tau=TAU, N=N, W=1e-3 * jnp.eye(3), f_max_hz=1000.0)
    out = evaluate_realistic(d, _gains(), lp)
    assert out["attenuation_db"].shape == (8,) and out["rwa_attenuation_db"].shape == (3,)
    assert out["frequencies_hz"].shape == (6,) and out["base_attenuation_db"].shape == (3,)
    assert bool(out["valid"])
