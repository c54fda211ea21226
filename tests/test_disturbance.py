"""Tests of jaxplat.plant.disturbance: band-limited white noise and the reaction-wheel harmonic model."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplat.plant.disturbance import (
    ITHACO_E_WHEEL_PROPERTIES,
    HarmonicWheel,
    band_limited_white_noise,
    harmonic_frequencies,
    harmonic_wheel,
    imbalance_wheel,
    ithaco_e_wheel,
    wheel_disturbance,
    white_noise_intensity,
)

# ---------------------------------------------------------------- white noise


def test_white_noise_intensity_standard():
    # 1 N RMS over 0-1 kHz -> W = 1 / 2000 N^2 s
    assert float(white_noise_intensity(1.0, 1000.0)) == pytest.approx(5e-4, rel=1e-15)
    np.testing.assert_allclose(white_noise_intensity(jnp.array([1.0, 2.0]), 500.0), [1e-3, 4e-3])


def test_white_noise_variance_and_reproducibility():
    n, dt = 200_000, 5e-4
    w_int = jnp.array([5e-4, 2e-3, 1e-5])
    key = jax.random.PRNGKey(0)
    w = band_limited_white_noise(key, n, dt, w_int)
    assert w.shape == (n, 3)
    var = np.var(np.asarray(w), axis=0)
    expected = np.asarray(w_int) / dt
    # sample variance of n Gaussian samples: relative std sqrt(2/n) ~ 0.32 %; allow 6 sigma
    np.testing.assert_allclose(var, expected, rtol=6 * np.sqrt(2.0 / n))
    np.testing.assert_allclose(np.mean(np.asarray(w), axis=0), 0.0,
                               atol=6 * np.sqrt(expected.max() / n))
    # independent components: correlation coefficients ~ N(0, 1/n)
    corr = np.corrcoef(np.asarray(w).T)
    assert np.max(np.abs(corr - np.eye(3))) < 6 / np.sqrt(n)
    # same key -> same samples; another key -> different samples
    np.testing.assert_array_equal(np.asarray(band_limited_white_noise(key, n, dt, w_int)), np.asarray(w))
    w2 = band_limited_white_noise(jax.random.PRNGKey(1), n, dt, w_int)
    assert not np.allclose(np.asarray(w2), np.asarray(w))


def test_white_noise_full_intensity_matrix():
    n, dt = 100_000, 1e-3
    w_mat = 1e-3 * jnp.array([[2.0, 0.6], [0.6, 1.0]])
    w = band_limited_white_noise(jax.random.PRNGKey(3), n, dt, w_mat)
    cov = np.cov(np.asarray(w).T)
    np.testing.assert_allclose(cov, np.asarray(w_mat) / dt, atol=6 * np.sqrt(2.0 / n) * 2.0)
    # jit-compatible with a traced dt and intensity
    f = jax.jit(band_limited_white_noise, static_argnums=1)
    np.testing.assert_allclose(np.asarray(f(jax.random.PRNGKey(3), n, dt, w_mat)), np.asarray(w))


# ----------------------------------------------------------- harmonic wheel


def _single_harmonic_wheel():
    return HarmonicWheel(
        radial_force_h=jnp.array([2.0]),
        radial_force_c=jnp.array([1e-8]),
        axial_force_h=jnp.array([3.0]),
        axial_force_c=jnp.array([2e-8]),
        radial_torque_h=jnp.zeros((0,)),
        radial_torque_c=jnp.zeros((0,)),
    )


def test_single_harmonic_hand_computed():
    wheel = _single_harmonic_wheel()
    rpm = 1200.0
    t = jnp.linspace(0.0, 0.5, 2001)  # 2.5e-4 s step
    phases = (jnp.array([0.3]), jnp.array([1.1]), jnp.zeros((0,)))
    u = np.asarray(wheel_disturbance(wheel, rpm, t, phases=phases))
    assert u.shape == (2001, 6)
    # by hand: radial amplitude 1e-8 * 1200^2 = 0.0144 N at 2 * 1200 / 60 = 40 Hz
    amp_r, f_r = 0.0144, 40.0
    amp_a, f_a = 0.0288, 60.0  # axial: 2e-8 * 1200^2 at 3 * 20 Hz
    tt = np.asarray(t)
    np.testing.assert_allclose(u[:, 0], amp_r * np.sin(2 * np.pi * f_r * tt + 0.3), atol=1e-15)
    np.testing.assert_allclose(u[:, 1], -amp_r * np.cos(2 * np.pi * f_r * tt + 0.3), atol=1e-15)
    np.testing.assert_allclose(u[:, 2], amp_a * np.sin(2 * np.pi * f_a * tt + 1.1), atol=1e-15)
    np.testing.assert_array_equal(u[:, 3:], 0.0)
    # point value, fully by hand: t = 1/160 s -> 40 Hz phase pi/2 + 0.3
    u1 = np.asarray(wheel_disturbance(wheel, rpm, jnp.array([1.0 / 160.0]), phases=phases))
    assert u1[0, 0] == pytest.approx(0.0144 * np.cos(0.3), rel=1e-12)
    assert u1[0, 1] == pytest.approx(0.0144 * np.sin(0.3), rel=1e-12)
    # frequency from the spectrum (0.5 s record, 2 Hz bins)
    spec = np.abs(np.fft.rfft(u[:-1, 0]))
    freqs = np.fft.rfftfreq(2000, d=2.5e-4)
    assert freqs[np.argmax(spec)] == pytest.approx(f_r)
    spec_z = np.abs(np.fft.rfft(u[:-1, 2]))
    assert freqs[np.argmax(spec_z)] == pytest.approx(f_a)
    fr, fa, ft = harmonic_frequencies(wheel, rpm)
    np.testing.assert_allclose(fr, [40.0])
    np.testing.assert_allclose(fa, [60.0])
    assert ft.shape == (0,)


@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (6 s on the 2-core machine)
def test_radial_force_rotates_and_phases_are_random():
    wheel = ithaco_e_wheel()
    t = jnp.linspace(0.0, 0.2, 801)
    key = jax.random.PRNGKey(7)
    u = wheel_disturbance(wheel, 2000.0, t, key)
    assert u.shape == (801, 6)
    # reproducible with the key, different with another key
    np.testing.assert_array_equal(np.asarray(wheel_disturbance(wheel, 2000.0, t, key)), np.asarray(u))
    u2 = wheel_disturbance(wheel, 2000.0, t, jax.random.PRNGKey(8))
    assert not np.allclose(np.asarray(u2), np.asarray(u))
    np.testing.assert_array_equal(np.asarray(u[:, 5]), 0.0)
    # one harmonic only: |F_radial| is constant (rotating vector)
    one = imbalance_wheel(1.0, 1.0)
    v = np.asarray(wheel_disturbance(one, 3000.0, t, key))
    mag = np.hypot(v[:, 0], v[:, 1])
    np.testing.assert_allclose(mag, mag[0], rtol=1e-12)
    tmag = np.hypot(v[:, 3], v[:, 4])
    np.testing.assert_allclose(tmag, tmag[0], rtol=1e-12)
    np.testing.assert_array_equal(v[:, 2], 0.0)  # no axial harmonics


def test_imbalance_force_at_3000_rpm_by_hand():
    # Honeywell HR16-100: Us = 4.8 g cm = 4.8e-5 kg m, Ud = 15.4 g cm^2 = 1.54e-6 kg m^2
    wheel = imbalance_wheel(4.8, 15.4)
    omega = 2 * np.pi * 3000 / 60  # 314.159 rad/s
    f_hand = 4.8e-5 * omega**2  # 4.7374 N
    m_hand = 1.54e-6 * omega**2  # 0.15199 N m
    assert f_hand == pytest.approx(4.7374, rel=1e-4)
    t = jnp.linspace(0.0, 0.02, 401)  # one revolution at 50 Hz
    u = np.asarray(wheel_disturbance(wheel, 3000.0, t, phases=(jnp.zeros(1), jnp.zeros(0), jnp.zeros(1))))
    np.testing.assert_allclose(np.hypot(u[:, 0], u[:, 1]), f_hand, rtol=1e-12)
    np.testing.assert_allclose(np.hypot(u[:, 3], u[:, 4]), m_hand, rtol=1e-12)
    assert np.max(np.abs(u[:, 0])) == pytest.approx(f_hand, rel=1e-12)  # t = 5 ms: sin = 1
    # the E-wheel's Us = 0.716 g cm reproduces its tabulated fundamental 7.852e-8 N/rpm^2
    e_us = imbalance_wheel(ITHACO_E_WHEEL_PROPERTIES["Us_gcm"], ITHACO_E_WHEEL_PROPERTIES["Ud_gcm2"])
    assert float(e_us.radial_force_c[0]) == pytest.approx(7.852e-8, rel=1e-3)
    assert float(ithaco_e_wheel().radial_force_c[0]) == pytest.approx(float(e_us.radial_force_c[0]), rel=1e-3)


@pytest.mark.timeout(120)
@pytest.mark.slow  # moved out of the default tier: the 5-minute budget (10 s on the 2-core machine)
def test_ithaco_table_and_pytree():
    wheel = ithaco_e_wheel()
    assert wheel.radial_force_h.shape == wheel.radial_force_c.shape == (10,)
    assert wheel.axial_force_h.shape == wheel.axial_force_c.shape == (9,)
    assert wheel.radial_torque_h.shape == wheel.radial_torque_c.shape == (10,)
    assert "axial_force_c[3]" in wheel.unverified
    assert float(wheel.axial_force_c[3]) == pytest.approx(0.36e-9)
    assert float(wheel.axial_force_h[3]) == pytest.approx(3.88)
    assert np.all(np.diff(np.asarray(wheel.radial_force_h)) > 0)
    leaves, tree = jax.tree_util.tree_flatten(wheel)
    assert len(leaves) == 6
    again = jax.tree_util.tree_unflatten(tree, leaves)
    assert again.unverified == wheel.unverified and again.name == wheel.name
    # jit over the wheel and a traced speed; vmap over speeds
    t = jnp.linspace(0.0, 0.05, 101)
    f = jax.jit(lambda w, r: wheel_disturbance(w, r, t, jax.random.PRNGKey(0)))
    u = f(wheel, 2500.0)
    np.testing.assert_allclose(np.asarray(u), np.asarray(wheel_disturbance(wheel, 2500.0, t, jax.random.PRNGKey(0))),
                               rtol=1e-12, atol=1e-18)
    us = jax.vmap(lambda r: wheel_disturbance(wheel, r, t, jax.random.PRNGKey(0)))(jnp.array([1000.0, 2500.0]))
    np.testing.assert_allclose(np.asarray(us[1]), np.asarray(u), rtol=1e-12, atol=1e-18)
    # amplitudes scale with Omega^2
    ph = (jnp.zeros(10), jnp.zeros(9), jnp.zeros(10))
    a1 = wheel_disturbance(wheel, 1000.0, t * 2, phases=ph)
    a2 = wheel_disturbance(wheel, 2000.0, t, phases=ph)
    np.testing.assert_allclose(np.asarray(a2), 4 * np.asarray(a1), rtol=1e-10, atol=1e-18)


def test_needs_key_or_phases():
    with pytest.raises(ValueError):
        wheel_disturbance(ithaco_e_wheel(), 1000.0, jnp.zeros(3))


def test_harmonic_wheel_from_amplitudes_at_a_reference_speed():
    # amplitudes at 3000 rpm scale with the speed squared: at 1500 rpm a quarter, at 6000 four times
    w = harmonic_wheel([1.0, 2.5], radial_force_n=[0.5, 0.1], axial_force_n=[0.2, 0.0],
                       radial_torque_nm=0.02, reference_rpm=3000.0)
    np.testing.assert_allclose(np.asarray(w.radial_force_c), np.array([0.5, 0.1]) / 3000.0**2, rtol=1e-15)
    np.testing.assert_array_equal(np.asarray(w.axial_force_h), [1.0])  # the zero amplitude is left out
    np.testing.assert_allclose(np.asarray(w.radial_torque_c), [0.02 / 3000.0**2] * 2, rtol=1e-15)
    t = jnp.linspace(0.0, 0.04, 801)
    for rpm, scale in ((3000.0, 1.0), (1500.0, 0.25), (6000.0, 4.0)):
        one = harmonic_wheel([2.5], radial_force_n=0.1, reference_rpm=3000.0)
        u = np.asarray(wheel_disturbance(one, rpm, t, phases=(jnp.zeros(1), jnp.zeros(0), jnp.zeros(0))))
        np.testing.assert_allclose(np.hypot(u[:, 0], u[:, 1]), 0.1 * scale, rtol=1e-12)  # rotating, constant
    # the imbalance wheel is the fundamental with F = Us w^2, M = Ud w^2 at any reference speed
    omega = 2 * np.pi * 2000.0 / 60
    ref = imbalance_wheel(4.8, 15.4)
    mine = harmonic_wheel([1.0], radial_force_n=4.8e-5 * omega**2, radial_torque_nm=1.54e-6 * omega**2,
                          reference_rpm=2000.0)
    for a, b in ((mine.radial_force_c, ref.radial_force_c), (mine.radial_torque_c, ref.radial_torque_c)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12)
    assert mine.axial_force_h.size == 0


@pytest.mark.parametrize("kw, match", [
    (dict(ratios=[0.0, 1.0], radial_force_n=1.0), "ratios"),
    (dict(ratios=[], radial_force_n=1.0), "ratios"),
    (dict(ratios=[1.0, 2.0], radial_force_n=[1.0, 2.0, 3.0]), "radial_force_n has 3 entries"),
    (dict(ratios=[1.0], radial_force_n=-1.0), "radial_force_n must be finite and >= 0"),
    (dict(ratios=[1.0], axial_force_n=float("nan")), "axial_force_n"),
    (dict(ratios=[1.0]), "every amplitude is zero"),
    (dict(ratios=[1.0], radial_force_n=1.0, reference_rpm=0.0), "reference_rpm"),
])
def test_harmonic_wheel_refuses_bad_tables(kw, match):
    from jaxplat.errors import ConfigError

    with pytest.raises(ConfigError, match=match):
        harmonic_wheel(**kw)
