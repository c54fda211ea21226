"""The evaluation plant: every (or the first r) modes, static correction, AA filter, sensor type.

Split out of :mod:`jaxplat.control.loop` (which re-exports every name here); docs/realistic_loop.md
has the physics.  ``z = Cz x + Dzu u + Dzw w`` stacks the *unfiltered* sensor voltages
(p, V), the RWA translation (3, m) and the force transmitted to the base (3, N); ``C``
reads the AA-filtered sensor voltage.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import ConfigError, DesignError
from .disturbance import band_limit_filter
from .statespace import Plant, ReducedModel, modal_plant, reduced_plant

__all__ = ["Z_NAMES", "ZSlices", "z_slices", "z_reference", "SENSORS", "CHARGE_GAIN", "EvalPlant", "aa_filter", "static_correction",
           "residual_feedthrough", "rate_correction_applies", "charge_ratio", "charge_rows",
           "evaluation_plant_from_model",
           "evaluation_plant", "plant_eval_arrays", "realistic_design"]

def realistic_design(design, modal_zeta: float = 0.005, layout: str | None = None):
    """``design`` with modal damping ``modal_zeta`` (its own damping model replaced) and, if
    given, the transducer layout: the damping of every realistic evaluation (the one place
    the swap is made)."""
    dt = design.damping.modal_zeta.dtype
    d = dataclasses.replace(design, damping=dataclasses.replace(design.damping, model="modal",
                                                                modal_zeta=jnp.asarray(modal_zeta, dtype=dt)))
    if layout is not None:
        d = dataclasses.replace(d, piezo=dataclasses.replace(d.piezo, layout=layout))
    return d


#: Sensor signal conditioners: the paper's current (transimpedance) amplifier, or a charge amplifier.
SENSORS = ("current", "charge")

#: Default charge-amplifier gain ``G_q = 1 / C_f``, V/C (a 1 uF feedback capacitor).  With the
#: paper's ``G_c = 1e4`` V/A the charge signal equals the current signal at
#: ``G_q / (2 pi G_c) = 15.9 Hz`` and is 0.35 times it at the first mode (46 Hz).
CHARGE_GAIN = 1.0e6


#: Names of the performance outputs after the p sensor rows.
Z_NAMES = ("rwa_x", "rwa_y", "rwa_z", "base_fx", "base_fy", "base_fz")


class ZSlices(NamedTuple):
    """The row groups of the performance output ``z`` (p sensors, then :data:`Z_NAMES`)."""

    sensors: slice  #: the p unfiltered sensor voltages, V
    rwa: slice      #: RWA translation x, y, z, m
    base: slice     #: force into the base x, y, z, N


def z_slices(p: int) -> ZSlices:
    """The :class:`ZSlices` of a ``z`` with ``p`` sensor rows (the one place the offsets are)."""
    return ZSlices(sensors=slice(0, p), rwa=slice(p, p + 3), base=slice(p + 3, p + 6))


def z_reference(z, p: int) -> dict:
    """``{"sensors", "rwa", "base"}`` parts of one ``z`` vector (e.g. an open-loop RMS reference)."""
    return {k: z[s] for k, s in z_slices(p)._asdict().items()}


# ----------------------------------------------------------------------------- the plant


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class EvalPlant:
    """Evaluation plant ``x' = A x + B u + E w``, ``y = C x``, ``z = Cz x + Dzu u + Dzw w``.

    Attributes:
        plant: :class:`~jaxplat.plant.statespace.Plant`; state ``[eta (r), eta_dot (r), x_aa]``
            (modal coordinates as in :mod:`jaxplat.plant.statespace`, then the AA filter states,
            ``order`` per sensor); ``C`` (p, n) is the filtered sensor voltage, V.
        Cz: (p + 6, n) unfiltered sensors (V), RWA translation x, y, z (m), base force (N).
        Dzu: (p + 6, m) static correction of the modes left out, per volt.
        Dzw: (p + 6, q) the same per newton of disturbance.
        scale: (n,) state scaling used for balanced sampling (``omega`` on the modal
            rates, 1 elsewhere); not a design variable.
        aa_A, aa_B, aa_C: one channel's AA filter (order, order), (order, 1), (1, order)
            (empty when ``order == 0``).
        n_modes: static number of retained modes.
    """

    plant: Plant
    Cz: jax.Array
    Dzu: jax.Array
    Dzw: jax.Array
    scale: jax.Array
    aa_A: jax.Array
    aa_B: jax.Array
    aa_C: jax.Array
    n_modes: int = dataclasses.field(metadata=dict(static=True))

    @property
    def z_names(self) -> tuple:
        p = self.plant.C.shape[0]
        return tuple(f"sensor_{i + 1}" for i in range(p)) + Z_NAMES


def aa_filter(order: int, f_cut_hz: float):
    """Analog Butterworth anti-aliasing low-pass of one channel, unit DC gain.

    Args:
        order: filter order (0: no filter).
        f_cut_hz: -3 dB cut-off, Hz.

    Returns:
        ``(A, B, C)``: (order, order) 1/s, (order, 1), (1, order) as NumPy arrays.
    """
    import scipy.signal as ss

    order = int(order)
    if order < 0:
        raise ConfigError(f"aa order must be >= 0, got {order}")
    if order == 0:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0))
    if not (f_cut_hz > 0 and math.isfinite(f_cut_hz)):
        raise ConfigError(f"aa f_cut_hz must be a positive frequency, got {f_cut_hz!r}")
    z, p, k = ss.buttap(order)
    a, b, c, d = ss.zpk2ss(z, p, k)
    wc = 2 * np.pi * float(f_cut_hz)
    a, b, c = wc * np.real(a), wc * np.real(b), np.real(c)
    dc = float((c @ np.linalg.solve(-a, b)).squeeze())
    return a, b, c / dc


def residual_feedthrough(rows, full: ReducedModel, r: int):
    """Quasi-static feed-through ``sum_{i >= r} c_i (b_i, e_i) / omega_i^2`` of displacement-type rows.

    Args:
        rows: (k, n_all) output rows on the modal *displacements* of ``full``.

    Returns:
        ``(Du, Dw)``: (k, m) per volt and (k, q) per newton.
    """
    n_all = full.n_modes
    c = rows[:, r:] / full.omega[r:] ** 2
    return c @ full.plant.B[n_all + r:], c @ full.plant.E[n_all + r:]


def static_correction(full: ReducedModel, r: int):
    """Static (residual-flexibility) feed-through of the modes ``r..`` of ``full``.

    A mode far above the excitation responds quasi-statically,
    ``eta_i ~= (b_i u + e_i w) / omega_i^2``; its contribution to a displacement-type
    output ``c_i eta_i`` is therefore a feed-through.  The rate sensors (Eq. 47) see
    ``eta_i_dot``, whose quasi-static part is a derivative of the input, not a
    feed-through: their rows are zero.  (The charge sensor's rows are displacement-type:
    :func:`charge_rows`, corrected in :func:`evaluation_plant_from_model`.)

    Returns:
        ``(Dzu, Dzw)``: (6, m) and (6, q) for the RWA translation and base force rows.
    """
    n_all = full.n_modes
    cz = jnp.concatenate([full.Cz_rwa[:3, :n_all], full.Cz_base[:, :n_all]], axis=0)
    return residual_feedthrough(cz, full, r)


def charge_ratio(design, charge_gain=CHARGE_GAIN):
    """``G_q / G_c`` (1/s): the charge amplifier's gain over the current amplifier's (``design.piezo.gc``)."""
    return charge_gain / design.piezo.gc


def charge_rows(full: ReducedModel, ratio):
    """Charge-amplifier sensor rows (p, n_all) on the modal displacements of ``full``.

    The current amplifier reads ``y = G_c dQ/dt = P^T Phi eta_dot`` (``P`` includes
    ``G_c``, :func:`jaxplat.structure.piezo.sensor_matrix`); a charge amplifier of gain ``G_q``
    (V/C, ``1 / C_f``) reads ``G_q Q = (G_q / G_c) P^T Phi eta``, with the same sign
    convention (so the charge output is ``G_q / G_c`` times the time integral of the
    current output).  ``ratio = G_q / G_c`` (:func:`charge_ratio`).
    """
    return ratio * full.plant.C[:, full.n_modes:]


def rate_correction_applies(aa_order: int) -> bool:
    """Whether the rate sensor's static correction can enter the loop: an AA filter of order >= 2.

    The truncated modes' quasi-static rate signal is a derivative of the inputs; a filter
    of relative degree >= 2 turns it into an exact input term of the filter states
    (:func:`evaluation_plant_from_model`); with order 1 it would need a sensor
    feed-through the sampled loop does not have, with no filter it is an impulse.
    """
    return int(aa_order) >= 2


def evaluation_plant_from_model(full: ReducedModel, r: int, aa_order: int = 0, aa_cut_hz: float = 2000.0,
                                static: bool = True, sensor: str = "current", ratio=None) -> EvalPlant:
    """Evaluation plant from the first ``r`` modes of ``full`` (pure, differentiable).

    Args:
        full: a :class:`~jaxplat.plant.statespace.ReducedModel` holding at least ``r`` modes.
        r: static number of retained modes.
        aa_order, aa_cut_hz: AA filter per sensor (:func:`aa_filter`; 0 = none).
        static: add the static correction of the modes ``r..`` of ``full``: a feed-through
            into the RWA / base rows of ``z``, and into the loop's filtered sensor signal:
            the charge sensor's through the AA filter's input, the rate sensor's (a
            derivative of the inputs) as the exact input term ``A_a B_a D_r`` of the
            filter states when the filter's order is >= 2 (:func:`rate_correction_applies`;
            without such a filter the rate sensor's truncated modes are simply left out
            of the loop).  The sensor rows of ``z`` (unfiltered rates) get no correction.
        sensor: ``"current"`` (the paper's rate signal, Eq. 28/47) or ``"charge"``
            (a charge amplifier: :func:`charge_rows`, displacement-type, so the static
            correction of the truncated modes adds a feed-through into the sensor signal;
            it enters the loop through the AA filter's input, so it needs ``aa_order >= 1``).
        ratio: ``G_q / G_c`` of the charge amplifier, 1/s (:func:`charge_ratio`); charge only.

    Raises:
        ValueError: bad ``r`` or ``sensor``; a charge sensor with a static correction but
            no AA filter (the loop has no sensor feed-through).
    """
    n_all = full.n_modes
    if not 1 <= r <= n_all:
        raise DesignError(f"r must be in 1..{n_all}, got {r}")
    if sensor not in SENSORS:
        raise ConfigError(f"sensor must be one of {SENSORS}, got {sensor!r}")
    charge = sensor == "charge"
    if charge and ratio is None:
        raise ConfigError("sensor='charge' needs ratio = G_q / G_c (charge_ratio(design, charge_gain))")
    sl = np.r_[0:r, n_all:n_all + r]
    pl = full.plant
    om, ze = full.omega[:r], full.zeta[:r]
    base = modal_plant(om, ze, pl.B[n_all:n_all + r], pl.C[:, n_all:n_all + r], pl.E[n_all:n_all + r])
    p, m, q = pl.C.shape[0], pl.B.shape[1], pl.E.shape[1]
    dt = base.A.dtype
    aA, aB, aC = aa_filter(aa_order, aa_cut_hz)
    na = aA.shape[0] * p
    corrected = static and r < n_all
    if charge:
        cq = charge_rows(full, ratio)
        base = dataclasses.replace(base, C=jnp.concatenate([cq[:, :r], jnp.zeros((p, r), dtype=dt)], axis=1))
        if corrected and not na:
            raise ConfigError("a charge sensor with the static correction needs an AA filter (aa_order >= 1): its "
                             "residual-mode feed-through enters the loop through the filter's input")
        dyu, dyw = residual_feedthrough(cq, full, r) if corrected else (jnp.zeros((p, m), dtype=dt),
                                                                        jnp.zeros((p, q), dtype=dt))
    else:  # rate rows: no quasi-static feed-through into z (see the filter below for the loop)
        dyu, dyw = jnp.zeros((p, m), dtype=dt), jnp.zeros((p, q), dtype=dt)
    if na:
        Aa = jnp.asarray(np.kron(np.eye(p), aA), dtype=dt)
        Ba = jnp.asarray(np.kron(np.eye(p), aB), dtype=dt)
        Ca = jnp.asarray(np.kron(np.eye(p), aC), dtype=dt)
        A = jnp.block([[base.A, jnp.zeros((2 * r, na), dtype=dt)], [Ba @ base.C, Aa]])
        C = jnp.concatenate([jnp.zeros((p, 2 * r), dtype=dt), Ca], axis=1)
        # the filter's input is the whole sensor signal, incl. the charge rows' feed-through
        bu, bw = Ba @ dyu, Ba @ dyw
        if corrected and not charge and rate_correction_applies(aa_order):
            # Rate sensor: the truncated modes' quasi-static part is D_r v' (v = [u; w],
            # D_r = residual_feedthrough(rate rows), the rows acting on eta_dot), a
            # derivative.  Through the filter x_a' = A_a x_a + B_a (y_r + D_r v'), the
            # state x~ = x_a - B_a D_r v obeys x~' = A_a x~ + B_a y_r + A_a B_a D_r v and
            # the filtered output is C_a x_a = C_a x~ + C_a B_a D_r v = C_a x~ (C_a B_a = 0
            # for relative degree >= 2): an exact realisation, with x~ as the filter state.
            dru, drw = residual_feedthrough(pl.C[:, n_all:], full, r)
            bu, bw = bu + Aa @ Ba @ dru, bw + Aa @ Ba @ drw
        B = jnp.concatenate([base.B, bu], axis=0)
        E = jnp.concatenate([base.E, bw], axis=0)
    else:
        A, C, B, E = base.A, base.C, base.B, base.E
    cz_phys = jnp.concatenate([full.Cz_rwa[:3][:, sl], full.Cz_base[:, sl]], axis=0)
    Cz = jnp.concatenate([jnp.concatenate([base.C, cz_phys], axis=0), jnp.zeros((p + 6, na), dtype=dt)], axis=1)
    if corrected:
        du, dw = static_correction(full, r)
    else:
        du, dw = jnp.zeros((6, m), dtype=dt), jnp.zeros((6, q), dtype=dt)
    Dzu = jnp.concatenate([dyu, du], axis=0)
    Dzw = jnp.concatenate([dyw, dw], axis=0)
    # balanced sampling (sample_fast): the modal rates are scaled by omega; the AA states
    # by one common factor that brings their coupling to the modal rates, |B_a c_j| omega_j
    # in balanced coordinates (up to 1e15 1/s with every mode retained), down to the
    # filter's own scale 2 pi f_cut, so the exponential needs ~8 squarings instead of ~38.
    # Any positive scale is an exact similarity transform; the choice only conditions it.
    s_modes = jnp.concatenate([jnp.ones(r, dtype=dt), om])
    if na:
        # stop_gradient: the scale is a conditioning choice, not a function of the design
        cpl = jax.lax.stop_gradient(jnp.max(jnp.sum(jnp.abs(A[2 * r:, :2 * r]) * s_modes[None, :], axis=1)))
        s_aa = jnp.maximum(1.0, cpl / (2 * np.pi * aa_cut_hz)) * jnp.ones(na, dtype=dt)
    else:
        s_aa = jnp.ones(0, dtype=dt)
    scale = jnp.concatenate([s_modes, s_aa])
    return EvalPlant(plant=Plant(A=A, B=B, C=C, E=E), Cz=Cz, Dzu=Dzu, Dzw=Dzw, scale=scale,
                     aa_A=jnp.asarray(aA, dtype=dt), aa_B=jnp.asarray(aB, dtype=dt),
                     aa_C=jnp.asarray(aC, dtype=dt), n_modes=int(r))


def evaluation_plant(design, *, n_modes: int | None = None, f_max_hz: float | None = None,
                     aa_order: int = 0, aa_cut_hz: float = 2000.0, static: bool = True,
                     full: ReducedModel | None = None, sensor: str = "current",
                     charge_gain: float = CHARGE_GAIN) -> EvalPlant:
    """Evaluation plant of a (concrete) design.

    Retains the first ``n_modes`` modes, or every mode below ``f_max_hz``, or (both
    None) every mode of the FE model; the others enter through the static correction.
    The damping is ``design.damping`` (:func:`jaxplat.plant.statespace.damping_zeta`): pass a
    design with ``Damping(model="modal")`` for the realistic plant.

    Args:
        design: the platform.
        n_modes, f_max_hz: truncation (see above).
        aa_order, aa_cut_hz: AA filter per sensor.
        static: static correction of the truncated modes.
        full: optional precomputed all-mode :class:`ReducedModel` of ``design``.
        sensor: ``"current"`` or ``"charge"`` (:func:`evaluation_plant_from_model`).
        charge_gain: the charge amplifier's gain ``G_q``, V/C (charge only).
    """
    if full is None:
        full = reduced_plant(design, f_max_hz=np.inf)
    if n_modes is not None and f_max_hz is not None:
        raise ConfigError("give n_modes or f_max_hz, not both")
    if f_max_hz is not None:
        r = int(np.sum(np.asarray(full.omega) / (2 * np.pi) < f_max_hz))
    else:
        r = full.n_modes if n_modes is None else int(n_modes)
    if r < 1:
        raise DesignError(f"no mode retained (n_modes={n_modes!r}, f_max_hz={f_max_hz!r})")
    ratio = charge_ratio(design, charge_gain) if sensor == "charge" else None
    return evaluation_plant_from_model(full, r, aa_order, aa_cut_hz, static, sensor, ratio)


def plant_eval_arrays(ev: EvalPlant, noise_psd, shaping=None) -> dict:
    """The export arrays of an evaluation plant (NumPy; the caller writes the files).

    The anti-aliasing filter's states are part of ``A`` (``C`` reads the filtered sensor
    signal); ``filter_*`` is only the disturbance shaping filter.

    Args:
        ev: :class:`EvalPlant`.
        noise_psd: (q, q) or scalar two-sided intensity of the white noise driving the
            disturbance's band-limiting filter, N^2/Hz (= N^2 s).
        shaping: the disturbance shaping filter (:func:`jaxplat.plant.disturbance.band_limit_filter`;
            default: the paper run's 1 kHz band limit).

    Returns:
        dict of ``A, B, C, E, Cz, Dz`` (``Dz = [Dzu, Dzw]``), ``noise_psd``,
        ``filter_A, filter_B, filter_C`` (the shaping filter), ``aa_A, aa_B, aa_C`` (one
        AA channel, for reference: already inside ``A``) and ``z_names``.
    """
    q = ev.plant.E.shape[1]
    w = np.asarray(noise_psd, dtype=float)
    w = w * np.eye(q) if w.ndim == 0 else w
    shaping = band_limit_filter(1000.0, q=q) if shaping is None else shaping
    return dict(A=np.asarray(ev.plant.A), B=np.asarray(ev.plant.B), C=np.asarray(ev.plant.C),
                E=np.asarray(ev.plant.E), Cz=np.asarray(ev.Cz),
                Dz=np.concatenate([np.asarray(ev.Dzu), np.asarray(ev.Dzw)], axis=1),
                noise_psd=w, filter_A=np.asarray(shaping.Af), filter_B=np.asarray(shaping.Bf),
                filter_C=np.asarray(shaping.Cf), aa_A=np.asarray(ev.aa_A), aa_B=np.asarray(ev.aa_B),
                aa_C=np.asarray(ev.aa_C), z_names=list(ev.z_names))
