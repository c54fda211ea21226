"""Disturbance models: band-limited white noise and reaction-wheel harmonics.

Two models of what the reaction wheel assembly (RWA) does to node 1 of the
platform (paper Sec. 5.2; docs/rwa.md):

* **Band-limited white noise** (the paper's Sec. 5.3 simulation, done here the
  way Simulink's "Band-Limited White Noise" block does it).  Each of the ``q``
  components is white with two-sided intensity ``W`` (N^2 s), i.e.
  ``E[w(t) w(s)^T] = W delta(t - s)``, realised as one fresh Gaussian sample per
  step ``dt`` held constant over the step, with covariance ``W / dt``.  A signal
  with RMS ``rms`` spread flat over ``0 .. f_max`` Hz has ``W = rms^2 / (2 f_max)``
  (:func:`white_noise_intensity`); the project's standard disturbance, 1 N RMS
  over 0-1 kHz per axis, is ``W = 5e-4 N^2 s``.  A held sequence with step ``dt``
  has exactly that intensity at frequencies well below ``1 / dt``.

* **Harmonic reaction-wheel model** (Masterson, Miller & Grogan, "Development
  and validation of reaction wheel disturbance models: empirical model",
  J. Sound Vib. 249(3), 2002, 575-598)::

      u(t) = sum_i C_i Omega^2 sin(2 pi h_i (Omega / 60) t + phi_i)

  with wheel speed ``Omega`` in rpm, harmonic numbers ``h_i`` (multiples of the
  spin rate, not necessarily integers), amplitude coefficients ``C_i`` in
  N/rpm^2 (forces) or N m/rpm^2 (torques) and random phases ``phi_i``.  One set
  of harmonics each for the radial force, the axial force and the radial torque
  (:class:`HarmonicWheel`, :func:`ithaco_e_wheel`, :func:`imbalance_wheel`,
  :func:`wheel_disturbance`).

All functions are pure JAX and work under ``jit``/``vmap``; randomness comes from
explicit ``jax.random`` keys.  Nothing here switches on float64.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import ConfigError

__all__ = [
    "white_noise_intensity",
    "band_limited_white_noise",
    "HarmonicWheel",
    "ithaco_e_wheel",
    "imbalance_wheel",
    "harmonic_wheel",
    "harmonic_frequencies",
    "wheel_disturbance",
    "ITHACO_E_WHEEL_PROPERTIES",
    "RPM_TO_RAD_S",
]

#: Conversion factor from rpm to rad/s, ``2 pi / 60``.
RPM_TO_RAD_S = 2.0 * np.pi / 60.0

# ---------------------------------------------------------------------------
# White noise
# ---------------------------------------------------------------------------


def white_noise_intensity(rms, f_max):
    """Two-sided intensity of white noise with a given RMS over ``0 .. f_max``.

    A stationary signal with a flat two-sided PSD ``W`` (N^2 s, i.e. N^2/Hz) on
    ``-f_max .. f_max`` has variance ``2 f_max W``; hence

        W = rms^2 / (2 f_max).

    Args:
        rms: RMS value (e.g. N), scalar or array.
        f_max: band edge, Hz.

    Returns:
        ``W`` with the shape of ``rms`` (units of ``rms``^2 * s).  The project's
        standard ``white_noise_intensity(1.0, 1000.0) == 5e-4`` N^2 s.
    """
    return jnp.asarray(rms) ** 2 / (2.0 * jnp.asarray(f_max))


def _intensity_matrix(intensity, dtype=None):
    """``(q,)`` diagonal or ``(q, q)`` full intensity -> ``(q, q)`` matrix."""
    w = jnp.asarray(intensity, dtype=dtype)
    if w.ndim == 0:
        raise ConfigError("intensity must have shape (q,) or (q, q); got a scalar")
    if w.ndim == 1:
        return jnp.diag(w)
    if w.ndim == 2 and w.shape[0] == w.shape[1]:
        return w
    raise ConfigError(f"intensity must have shape (q,) or (q, q); got {w.shape}")


def band_limited_white_noise(key, n_steps, dt, intensity):
    """Held Gaussian white-noise samples with intensity ``W``.

    One fresh sample per step of length ``dt``, meant to be held constant over
    the step (zero-order hold, like Simulink's Band-Limited White Noise block).
    Each sample is ``N(0, W / dt)``, so the held signal has two-sided PSD ``W``
    at frequencies well below ``1 / dt``.

    Args:
        key: ``jax.random`` key; the same key gives the same samples.
        n_steps: number of samples (static Python int).
        dt: hold step, s.
        intensity: ``(q,)`` per-component intensities (uncorrelated components)
            or ``(q, q)`` symmetric positive-(semi)definite intensity matrix, in
            (signal units)^2 s, e.g. N^2 s.

    Returns:
        ``(n_steps, q)`` samples, sample covariance ``W / dt``.
    """
    w = _intensity_matrix(intensity)
    q = w.shape[0]
    if jnp.asarray(intensity).ndim == 1:
        scale = jnp.sqrt(jnp.asarray(intensity) / dt)
        z = jax.random.normal(key, (n_steps, q), dtype=scale.dtype)
        return z * scale
    # (q, q): symmetric square root by eigendecomposition (PSD allowed, unlike Cholesky)
    lam, v = jnp.linalg.eigh(0.5 * (w + w.T))
    root = v * jnp.sqrt(jnp.clip(lam, 0.0, None) / dt)[None, :]  # root root^T = W / dt
    z = jax.random.normal(key, (n_steps, q), dtype=root.dtype)
    return z @ root.T


# ---------------------------------------------------------------------------
# Reaction-wheel harmonic model
# ---------------------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class HarmonicWheel:
    """Empirical harmonic reaction-wheel disturbance model (Masterson et al. 2002).

    Each disturbance type ``d`` contributes ``sum_i c_i Omega^2 sin(2 pi h_i
    Omega/60 t + phi_i)`` (``Omega`` in rpm).  The arrays of one type have equal
    length; different types may have different lengths (also zero).

    Attributes:
        radial_force_h: (nr,) harmonic numbers of the radial force.
        radial_force_c: (nr,) amplitude coefficients, N/rpm^2.
        axial_force_h: (na,) harmonic numbers of the axial force.
        axial_force_c: (na,) amplitude coefficients, N/rpm^2.
        radial_torque_h: (nt,) harmonic numbers of the radial (rocking) torque.
        radial_torque_c: (nt,) amplitude coefficients, N m/rpm^2.
        name: label (static metadata).
        unverified: names of coefficients whose value is doubtful, e.g.
            ``("axial_force_c[3]",)`` (static metadata).
    """

    radial_force_h: jax.Array
    radial_force_c: jax.Array
    axial_force_h: jax.Array
    axial_force_c: jax.Array
    radial_torque_h: jax.Array
    radial_torque_c: jax.Array
    name: str = dataclasses.field(default="", metadata=dict(static=True))
    unverified: tuple = dataclasses.field(default=(), metadata=dict(static=True))


#: Ithaco E-wheel (TW-50E300) physical data from the same source as
#: :func:`ithaco_e_wheel` (NEXUS ``nexus_rwa.m``, de Weck 2001): mass kg,
#: inertias kg m^2, top speed rpm, static imbalance g cm, dynamic imbalance g cm^2.
ITHACO_E_WHEEL_PROPERTIES = {
    "mass_kg": 10.6,
    "I_axial_kgm2": 0.143,
    "I_transverse_kgm2": 0.084,
    "max_speed_rpm": 3000.0,
    "Us_gcm": 0.716,
    "Ud_gcm2": 29.536,
}


def ithaco_e_wheel(dtype=None) -> HarmonicWheel:
    """The Ithaco E-wheel (TW-50E300) harmonic model.

    Coefficients as tabulated in the public NEXUS model code (O. de Weck,
    ``nexus_rwa.m``, MIT 2001), which quotes Masterson's MIT thesis (1999) and
    Masterson, Miller & Grogan, J. Sound Vib. 249(3), 2002.  **Not checked
    against the thesis itself.**  The units are fixed by the fundamental:
    ``C_1(radial) = Us (2 pi / 60)^2`` with ``Us = 0.716 g cm = 7.16e-6 kg m``
    reproduces 7.852e-8 N/rpm^2.

    Harmonic numbers ``h`` and coefficients ``C``::

        radial force   h: 1, 2, 3, 4, 4.43, 5, 5.38, 5.6, 6, 6.39
                       C: 7.852e-8, 2.984e-8, 7.77e-9, 1.036e-8, 1.28e-8, 8.49e-9,
                          9.85e-9, 1.849e-8, 6.18e-9, 4.02e-9            (N/rpm^2)
        axial force    h: 1, 2, 2.9, 3.88, 4.29, 4.85, 5.4, 5.81, 6.16
                       C: 2.95e-8, 1.416e-8, 7.14e-9, 0.36e-9 (unverified), 2.491e-8,
                          1.087e-8, 3.01e-8, 1.362e-8, 7.05e-9              (N/rpm^2)
        radial torque  h: 1, 2, 2.9, 3.88, 4, 4.43, 5.2, 5.4, 5.6, 5.81
                       C: 3.239e-8, 7.44e-9, 3.09e-9, 4.72e-9, 1.21e-9, 4.12e-9,
                          9.24e-9, 1.027e-8, 6.3e-9, 8.51e-9               (N m/rpm^2)

    The 4th axial coefficient (h = 3.88) is printed as ``.36e-9`` in every copy
    seen; it looks truncated (a leading digit lost, e.g. ``5.36e-9``?).  It is
    kept as ``0.36e-9`` and flagged in ``unverified = ("axial_force_c[3]",)``.

    Args:
        dtype: optional array dtype (default: JAX's default float).

    Returns:
        A :class:`HarmonicWheel`.  Physical data of the wheel are in
        :data:`ITHACO_E_WHEEL_PROPERTIES`.
    """

    def a(x):
        return jnp.asarray(x, dtype=dtype)

    return HarmonicWheel(
        radial_force_h=a([1.0, 2.0, 3.0, 4.0, 4.43, 5.0, 5.38, 5.6, 6.0, 6.39]),
        radial_force_c=a([7.852e-8, 2.984e-8, 7.77e-9, 1.036e-8, 1.28e-8, 8.49e-9,
                          9.85e-9, 1.849e-8, 6.18e-9, 4.02e-9]),
        axial_force_h=a([1.0, 2.0, 2.9, 3.88, 4.29, 4.85, 5.4, 5.81, 6.16]),
        axial_force_c=a([2.95e-8, 1.416e-8, 7.14e-9, 0.36e-9, 2.491e-8, 1.087e-8,
                         3.01e-8, 1.362e-8, 7.05e-9]),
        radial_torque_h=a([1.0, 2.0, 2.9, 3.88, 4.0, 4.43, 5.2, 5.4, 5.6, 5.81]),
        radial_torque_c=a([3.239e-8, 7.44e-9, 3.09e-9, 4.72e-9, 1.21e-9, 4.12e-9,
                           9.24e-9, 1.027e-8, 6.3e-9, 8.51e-9]),
        name="Ithaco E-wheel TW-50E300 (NEXUS nexus_rwa.m, de Weck 2001)",
        unverified=("axial_force_c[3]",),
    )


def harmonic_wheel(ratios, radial_force_n=0.0, axial_force_n=0.0, radial_torque_nm=0.0,
                   reference_rpm=3000.0, name: str = "harmonics", dtype=None) -> HarmonicWheel:
    """A wheel from its harmonics' amplitudes at one reference speed (a measured table).

    Harmonic ``i`` at ``h_i`` times the wheel speed has the amplitudes ``A_i`` (N or N m) at
    ``reference_rpm``; the model of :class:`HarmonicWheel` scales them with the speed squared,
    so ``C_i = A_i / reference_rpm^2`` (N/rpm^2 or N m/rpm^2).  A harmonic with a zero
    amplitude of one type is left out of that type.

    Args:
        ratios: (H,) harmonic numbers ``h_i`` (> 0), multiples of the wheel speed.
        radial_force_n, axial_force_n, radial_torque_nm: (H,) amplitudes at the reference
            speed (N, N, N m; scalars broadcast); >= 0.
        reference_rpm: speed at which the amplitudes hold, rpm (> 0).
        name: label.
        dtype: optional array dtype.

    Returns:
        A :class:`HarmonicWheel`.

    Raises:
        ConfigError: a ratio <= 0, a negative or non-finite amplitude, arrays of different
            lengths, a reference speed <= 0, or every amplitude zero.
    """
    h = np.atleast_1d(np.asarray(ratios, dtype=np.float64))
    if h.ndim != 1 or h.size == 0 or not np.all(np.isfinite(h)) or np.any(h <= 0):
        raise ConfigError(f"harmonic_wheel: ratios must be a non-empty list of positive numbers, got {h.tolist()}")
    ref = float(reference_rpm)
    if not (np.isfinite(ref) and ref > 0):
        raise ConfigError(f"harmonic_wheel: reference_rpm must be > 0, got {reference_rpm}")
    types = {}
    for key, amp in (("radial_force_n", radial_force_n), ("axial_force_n", axial_force_n),
                     ("radial_torque_nm", radial_torque_nm)):
        a = np.asarray(amp, dtype=np.float64)
        try:
            a = np.broadcast_to(a, h.shape)
        except ValueError:
            raise ConfigError(f"harmonic_wheel: {key} has {a.size} entries, ratios {h.size}: give one per "
                              "harmonic") from None
        if not np.all(np.isfinite(a)) or np.any(a < 0):
            raise ConfigError(f"harmonic_wheel: {key} must be finite and >= 0, got {a.tolist()}")
        keep = a > 0
        types[key] = (jnp.asarray(h[keep], dtype=dtype), jnp.asarray(a[keep] / ref**2, dtype=dtype))
    if all(c.size == 0 for _, c in types.values()):
        raise ConfigError("harmonic_wheel: every amplitude is zero: the wheel would exert no force")
    return HarmonicWheel(
        radial_force_h=types["radial_force_n"][0], radial_force_c=types["radial_force_n"][1],
        axial_force_h=types["axial_force_n"][0], axial_force_c=types["axial_force_n"][1],
        radial_torque_h=types["radial_torque_nm"][0], radial_torque_c=types["radial_torque_nm"][1],
        name=name)


def imbalance_wheel(Us_gcm, Ud_gcm2, dtype=None) -> HarmonicWheel:
    """A wheel with only its static and dynamic imbalance (fundamental, h = 1).

    Static imbalance ``Us`` gives a rotating radial force of amplitude
    ``Us * (2 pi Omega / 60)^2`` (``Us`` in kg m, ``Omega`` in rpm); dynamic
    imbalance ``Ud`` a rotating radial torque ``Ud * (2 pi Omega / 60)^2``
    (``Ud`` in kg m^2).  So ``C = Us (2 pi / 60)^2`` per rpm^2.  No axial force.

    Args:
        Us_gcm: static imbalance, g cm (1 g cm = 1e-5 kg m).
        Ud_gcm2: dynamic imbalance, g cm^2 (1 g cm^2 = 1e-7 kg m^2).
        dtype: optional array dtype.

    Returns:
        A :class:`HarmonicWheel` with one radial-force and one radial-torque
        harmonic and empty axial arrays.  E.g. Honeywell HR16-100: Us = 4.8 g cm,
        Ud = 15.4 g cm^2 (docs/rwa.md); the E-wheel's Us = 0.716 g cm gives
        ``radial_force_c = 7.852e-8`` N/rpm^2, its tabulated fundamental.
    """
    us = jnp.asarray(Us_gcm, dtype=dtype) * 1e-5  # kg m
    ud = jnp.asarray(Ud_gcm2, dtype=dtype) * 1e-7  # kg m^2
    one = jnp.ones((1,), dtype=us.dtype)
    empty = jnp.zeros((0,), dtype=us.dtype)
    return HarmonicWheel(
        radial_force_h=one,
        radial_force_c=jnp.reshape(us * RPM_TO_RAD_S**2, (1,)),
        axial_force_h=empty,
        axial_force_c=empty,
        radial_torque_h=one,
        radial_torque_c=jnp.reshape(ud * RPM_TO_RAD_S**2, (1,)),
        name="static/dynamic imbalance",
    )


def harmonic_frequencies(wheel: HarmonicWheel, rpm):
    """Frequencies of all harmonics at wheel speed ``rpm``: ``h_i rpm / 60`` Hz.

    Returns:
        ``(radial_force, axial_force, radial_torque)`` frequency arrays, Hz.
    """
    f = jnp.asarray(rpm) / 60.0
    return wheel.radial_force_h * f, wheel.axial_force_h * f, wheel.radial_torque_h * f


def _harmonic_sum(h, c, rpm, t, phi):
    """``sum_i c_i rpm^2 sin(2 pi h_i rpm/60 t + phi_i)`` -> (T,)."""
    arg = 2.0 * jnp.pi * (rpm / 60.0) * t[:, None] * h[None, :] + phi[None, :]
    return jnp.sum(c[None, :] * rpm**2 * jnp.sin(arg), axis=1)


def wheel_disturbance(wheel: HarmonicWheel, rpm, t, key=None, phases=None):
    """Forces and torques of a harmonic wheel at constant speed, at node 1.

    The spin axis is ``z``.  With ``a_i(t) = 2 pi h_i (Omega/60) t + phi_i``:

    * radial force, rotating with the wheel (an imbalance force turns with the
      rotor; every radial harmonic is modelled as forward whirl, i.e. rotating
      in the +z sense):  ``Fx = sum C_i Omega^2 sin(a_i)``,
      ``Fy = sum C_i Omega^2 sin(a_i - pi/2) = -sum C_i Omega^2 cos(a_i)``;
    * axial force ``Fz = sum C_i Omega^2 sin(a_i)``;
    * radial torque, rotating the same way: ``Mx = sum sin(a_i)``,
      ``My = -sum cos(a_i)`` (times ``C_i Omega^2``);
    * ``Mz = 0`` (motor torque ripple is not part of this model).

    The phases ``phi_i`` are drawn uniformly on ``[0, 2 pi)`` from ``key``,
    independently for every harmonic of each of the three types (or given
    explicitly through ``phases``, e.g. zeros for a deterministic case).

    Args:
        wheel: a :class:`HarmonicWheel`.
        rpm: wheel speed ``Omega``, rpm (scalar; may be traced).
        t: (T,) time instants, s.
        key: ``jax.random`` key for the phases (used when ``phases`` is None).
        phases: optional ``(phi_radial_force, phi_axial_force, phi_radial_torque)``
            arrays shaped like the wheel's harmonic arrays, rad.

    Returns:
        (T, 6) ``[Fx, Fy, Fz, Mx, My, Mz]`` in N and N m, node-1 DOF order.
    """
    t = jnp.asarray(t)
    rpm = jnp.asarray(rpm, dtype=t.dtype)
    if phases is None:
        if key is None:
            raise ConfigError("give a jax.random key or explicit phases")
        kr, ka, kt = jax.random.split(key, 3)

        def draw(k, h):
            return jax.random.uniform(k, h.shape, dtype=t.dtype, maxval=2.0 * jnp.pi)

        phr = draw(kr, wheel.radial_force_h)
        pha = draw(ka, wheel.axial_force_h)
        pht = draw(kt, wheel.radial_torque_h)
    else:
        phr, pha, pht = (jnp.asarray(p, dtype=t.dtype) for p in phases)
    fx = _harmonic_sum(wheel.radial_force_h, wheel.radial_force_c, rpm, t, phr)
    fy = _harmonic_sum(wheel.radial_force_h, wheel.radial_force_c, rpm, t, phr - jnp.pi / 2)
    fz = _harmonic_sum(wheel.axial_force_h, wheel.axial_force_c, rpm, t, pha)
    mx = _harmonic_sum(wheel.radial_torque_h, wheel.radial_torque_c, rpm, t, pht)
    my = _harmonic_sum(wheel.radial_torque_h, wheel.radial_torque_c, rpm, t, pht - jnp.pi / 2)
    mz = jnp.zeros_like(t)
    return jnp.stack([fx, fy, fz, mx, my, mz], axis=1)


# ---------------------------------------------------------------------------
# Band limiting: a shaping filter for "white noise over 0 .. f_max"
# ---------------------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ShapingFilter:
    """Low-pass shaping filter ``x_f' = Af x_f + Bf xi``, ``w = Cf x_f`` for q channels.

    Attributes:
        Af: (q r, q r), Bf: (q r, q), Cf: (q, q r) block-diagonal, one order-r
            Butterworth filter per disturbance channel.
        f_cut: cut-off frequency of each Butterworth section, Hz.
    """

    Af: jax.Array
    Bf: jax.Array
    Cf: jax.Array
    f_cut: float = dataclasses.field(metadata=dict(static=True))


def band_limit_filter(f_max, q: int = 3, order: int = 4) -> ShapingFilter:
    """Shaping filter that makes white noise of intensity ``W`` band-limited to ``f_max``.

    A unit-DC-gain Butterworth low-pass of order ``order`` per channel, with its cut-off
    placed so that its noise-equivalent bandwidth equals ``f_max``:
    ``NEB = f_c (pi / 2n) / sin(pi / 2n)``.  Driven by white noise of two-sided
    intensity ``W = rms^2 / (2 f_max)`` (:func:`white_noise_intensity`), each output
    has variance exactly ``rms^2``, a flat PSD ``W`` in the pass band and a 24 dB/octave
    roll-off above it: "``rms`` N RMS over 0 .. f_max".  Held white noise alone
    (:func:`band_limited_white_noise` at a fast step) is flat far beyond ``f_max``
    and would excite residual modes above the band.

    Args:
        f_max: band edge (noise-equivalent bandwidth), Hz.  Concrete.
        q: number of channels.
        order: Butterworth order.
    """
    import scipy.signal as ss

    n = int(order)
    f_c = float(f_max) / ((np.pi / (2 * n)) / np.sin(np.pi / (2 * n)))
    # analog prototype (1 rad/s) in state space, then time-scaled to omega_c
    z, p, k = ss.buttap(n)
    a, b, c, d = ss.zpk2ss(z, p, k)
    wc = 2 * np.pi * f_c
    a, b = wc * np.real(a), wc * np.real(b)
    c, d = np.real(c), np.real(d)
    # unit DC gain
    dc = float((c @ np.linalg.solve(-a, b) + d).squeeze())
    c = c / dc
    eye = np.eye(q)
    return ShapingFilter(Af=jnp.asarray(np.kron(eye, a)), Bf=jnp.asarray(np.kron(eye, b)),
                         Cf=jnp.asarray(np.kron(eye, c)), f_cut=f_c)


def shaped_plant(plant, filt: ShapingFilter):
    """Append a shaping filter to a plant's disturbance input.

    Returns the augmented :class:`~jaxplat.plant.statespace.Plant` with state ``[x, x_f]``,
    ``A = [[A, E Cf], [0, Af]]``, ``B = [B; 0]``, ``E = [0; Bf]``, ``C = [C, 0]``: its
    disturbance input is the white noise ``xi`` that drives the filter.
    """
    from .statespace import Plant

    n, nf = plant.A.shape[0], filt.Af.shape[0]
    dt = plant.A.dtype
    Af, Bf, Cf = (jnp.asarray(x, dtype=dt) for x in (filt.Af, filt.Bf, filt.Cf))
    A = jnp.block([[plant.A, plant.E @ Cf], [jnp.zeros((nf, n), dtype=dt), Af]])
    B = jnp.concatenate([plant.B, jnp.zeros((nf, plant.B.shape[1]), dtype=dt)], axis=0)
    E = jnp.concatenate([jnp.zeros((n, Bf.shape[1]), dtype=dt), Bf], axis=0)
    C = jnp.concatenate([plant.C, jnp.zeros((plant.C.shape[0], nf), dtype=dt)], axis=1)
    return Plant(A=A, B=B, C=C, E=E)


def shaped_output(Cz, filt: ShapingFilter, Dzw=None):
    """Performance rows ``Cz`` (r, n) of a plant extended to the state ``[x, x_f]`` of
    :func:`shaped_plant`: ``[Cz, Dzw Cf]`` (r, n + nf), zeros for the filter states when
    ``Dzw`` (r, q), the feed-through of the disturbance into ``z``, is None."""
    dt = Cz.dtype
    Cf = jnp.asarray(filt.Cf, dtype=dt)
    extra = jnp.zeros((Cz.shape[0], Cf.shape[1]), dtype=dt) if Dzw is None else Dzw @ Cf
    return jnp.concatenate([Cz, extra], axis=1)


__all__ += ["ShapingFilter", "band_limit_filter", "shaped_plant", "shaped_output"]
