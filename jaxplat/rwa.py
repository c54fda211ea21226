"""Harmonic response to reaction-wheel disturbances and wheel-speed sweeps.

The wheel (:mod:`jaxplat.plant.disturbance`, Masterson, Miller & Grogan 2002) applies at
node 1 a sum of sinusoids ``C_i Omega^2 sin(2 pi h_i Omega/60 t + phi_i)``: radial
forces (Fx, Fy, rotating), axial force Fz and radial torques (Mx, My, rotating).
Written as complex harmonics, harmonic ``i`` is ``w(t) = Re(a_i d_i e^{j(w_i t + phi_i)})``
with ``a_i = C_i Omega^2``, ``w_i = 2 pi h_i Omega / 60`` and the direction
``d = [-j, -1, 0, 0, 0, 0]`` (radial force: ``Fx = sin``, ``Fy = -cos``), ``[0, 0, -j, 0,
0, 0]`` (axial) or ``[0, 0, 0, -j, -1, 0]`` (radial torque), exactly the convention of
:func:`jaxplat.plant.disturbance.wheel_disturbance` (tested).

Torques.  The plant's ``E`` (:func:`jaxplat.plant.statespace.reduced_plant`) holds unit
*forces* at node 1 only; the torques enter through node 1's rotational rows of the
mode shapes: ``E6 = [0; phi[node1, :]^T]`` for ``[Fx, Fy, Fz, Mx, My, Mz]``
(:func:`jaxplat.plant.statespace.disturbance_matrix`; node 1 is the master of the rigid links, reduced DOF
0..5).

Steady state of the sampled-data POF loop (:func:`harmonic_response`).  The
closed loop is periodic with period ``tau``, so a sinusoid of frequency ``w`` in
gives, at the fast instants ``t = k tau + l Delta``, the response
``Re(y_l e^{j w k tau})``: per sub-instant complex amplitudes ``y_l`` (l = 0..N-1).
Over one fast step a *continuous* sinusoid (not a held one) enters the
exact discretisation through ``G(w) = (j w I - A)^-1 (e^{j w Delta} I - Phi) E``
(``= Gamma_w`` at ``w = 0``), and lifting over a period as in
:func:`jaxplat.control.response.pof_frf` gives ``x_hat = (e^{j w tau} I - A_cl)^-1 s_N`` and
``y_l = Cz (M_l x_hat + s_l)``.  Two summaries:

* the **zeroth harmonic** ``H0(w) = (1/N) sum_l y_l e^{-j w l Delta}``, the component
  of the output at the input frequency: with ``K = 0`` it is exactly the continuous
  FRF ``Cz (j w I - A)^-1 E`` (open loop), and with the held input matrix
  (``input="held"``) it is :func:`jaxplat.control.response.pof_frf` (both tested).  Used for
  the waterfall plot and per-harmonic amplitudes;
* the **exact mean square over the fast instants** ``(1/N) sum_l |y_l|^2 / 2``, which
  also contains the periodic system's aliased components at ``w + 2 pi k / tau``
  (their power is ``mean_l |y_l|^2 - |H0|^2`` by Parseval over a period; for the
  paper design they are tiny).  Used for every RMS.

RMS at a wheel speed.  Harmonics at different frequencies are uncorrelated over
time, and harmonics sharing a frequency (h = 1, 2, 2.9, ... appear in more than one
disturbance type) have independent uniform random phases, so the RMS *expected
over the random phases* is ``sqrt(sum_i a_i^2 mean_l |y_{i,l}|^2 / 2)`` whatever the
phases; a particular phase draw differs from it only through the cross terms of
coincident frequencies.  Checked against an exact time simulation (the wheel as an
exosystem appended to the plant, :func:`simulate_wheel`) at one speed (tests).

Outputs: the 8 sensors (V), the RWA-centroid motion (x, y, z in m; rx, ry, rz in
rad) and the total force transmitted to the base at nodes 22-25 (x, y, z in N).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .control.loop import loop_harmonic
from .control.response import simulate_pof
from .control.sampling import zoh
from .errors import ConfigError
from .plant.disturbance import HarmonicWheel
from .plant.statespace import Plant

__all__ = [
    "output_matrix",
    "OUTPUT_LABELS",
    "harmonic_table",
    "harmonic_response",
    "sweep",
    "loop_sweep",
    "simulate_wheel",
    "wheel_force_history",
    "rss",
    "mode_crossings",
    "SENSORS",
    "RWA_MOTION",
    "BASE_FORCE",
    "TYPES",
]

#: Names of the 17 outputs of :func:`output_matrix`.
OUTPUT_LABELS = tuple([f"sensor {i + 1}" for i in range(8)] + ["rwa x", "rwa y", "rwa z", "rwa rx", "rwa ry",
                                                              "rwa rz"] + ["base Fx", "base Fy", "base Fz"])
SENSORS = slice(0, 8)
RWA_MOTION = slice(8, 14)
BASE_FORCE = slice(14, 17)

_DIRS = {
    "radial_force": np.array([-1j, -1.0, 0, 0, 0, 0], dtype=complex),
    "axial_force": np.array([0, 0, -1j, 0, 0, 0], dtype=complex),
    "radial_torque": np.array([0, 0, 0, -1j, -1.0, 0], dtype=complex),
}
TYPES = tuple(_DIRS)


# --------------------------------------------------------------------------- model pieces


def output_matrix(red):
    """(17, 2r) outputs: 8 sensors, RWA-centroid motion (6), base force (3); see OUTPUT_LABELS."""
    return jnp.concatenate([red.plant.C, red.Cz_rwa, red.Cz_base], axis=0)


def harmonic_table(wheel: HarmonicWheel):
    """All harmonics of a wheel as flat arrays.

    Returns:
        ``(h, c, dirs, kind)``: harmonic numbers (H,), coefficients (H,) in N/rpm^2 or
        N m/rpm^2, complex directions (H, 6) (module docstring) and the type index
        (H,) into :data:`TYPES`.
    """
    hs, cs, ds, ks = [], [], [], []
    for t, name in enumerate(TYPES):
        h = np.asarray(getattr(wheel, f"{name}_h"), dtype=np.float64)
        c = np.asarray(getattr(wheel, f"{name}_c"), dtype=np.float64)
        hs.append(h)
        cs.append(c)
        ds.append(np.tile(_DIRS[name], (h.size, 1)))
        ks.append(np.full(h.size, t))
    return (np.concatenate(hs), np.concatenate(cs), np.concatenate(ds).reshape(-1, 6),
            np.concatenate(ks).astype(int))


def wheel_force_history(wheel: HarmonicWheel, rpm, t, phases):
    """``[Fx, Fy, Fz, Mx, My, Mz]`` (T, 6) from the complex representation (NumPy).

    ``phases`` (H,) in :func:`harmonic_table` order.  Equals
    :func:`jaxplat.plant.disturbance.wheel_disturbance` with the same phases (tested).
    """
    h, c, d, _ = harmonic_table(wheel)
    om = 2 * np.pi * h * float(rpm) / 60.0
    a = c * float(rpm) ** 2
    e = np.exp(1j * (np.asarray(t)[:, None] * om[None, :] + np.asarray(phases)[None, :]))  # (T, H)
    return np.real(np.einsum("th,h,hq->tq", e, a, d))


@jax.jit
def _harmonic_core(A, B, C, E, K, tau, freqs_hz, w_hat, Cz, held):
    n_sub = K.shape[0]
    dt = tau / n_sub
    n = A.shape[0]
    phi, gam_all = zoh(A, jnp.concatenate([B, E], axis=1), dt)
    gu, gw = gam_all[:, : B.shape[1]], gam_all[:, B.shape[1]:]
    cdt = jnp.result_type(A.dtype, jnp.complex64)

    def lift(mm, kl):
        return phi @ mm + gu @ kl @ C, mm

    a_cl, ms = jax.lax.scan(lift, jnp.eye(n, dtype=A.dtype), K)  # ms: M_0 .. M_{N-1}
    eye = jnp.eye(n, dtype=cdt)
    phic, acl, msc, czc = phi.astype(cdt), a_cl.astype(cdt), ms.astype(cdt), Cz.astype(cdt)

    # One frequency at a time (lax.map without batching): jaxlib 0.10's CPU LAPACK kernels
    # fan a *batched* solve out over the intra-op pool and block on it, which deadlocks
    # when two such solves run concurrently (docs/montecarlo.md); unbatched calls run inline.
    def one(args):
        om, w = args
        e = E.astype(cdt) @ w
        ejd = jnp.exp(1j * om * dt)
        # continuous sinusoid over one fast step: G(w) = (jw I - A)^-1 (e^{jw dt} I - Phi) E
        g_cont = jnp.linalg.solve(1j * om * eye - A.astype(cdt), ejd * e - phic @ e)
        g = jnp.where(held, gw.astype(cdt) @ w, g_cont)
        s = jnp.zeros_like(g)
        ss = []
        for l in range(n_sub):
            ss.append(s)
            s = phic @ s + g * jnp.exp(1j * om * l * dt)
        xhat = jnp.linalg.solve(jnp.exp(1j * om * tau) * eye - acl, s)
        xl = jnp.einsum("lij,j->li", msc, xhat) + jnp.stack(ss)
        return xhat, jnp.einsum("ri,li->lr", czc, xl)

    om = 2.0 * jnp.pi * freqs_hz
    return jax.lax.map(one, (om, w_hat.astype(cdt)))


def harmonic_response(plant: Plant, K, tau, freqs_hz, w_hat, Cz, input: str = "continuous"):
    """Steady-state response of the POF loop to sinusoidal disturbances (module docstring).

    Args:
        plant: continuous plant; ``plant.E`` (n, q) is the disturbance input.
        K: (N, m, p) POF gains (zeros: open loop).  tau: output period, s.
        freqs_hz: (F,) frequencies.  w_hat: (F, q) complex disturbance amplitudes,
            ``w(t) = Re(w_hat e^{j w t})``.
        Cz: (r, n) outputs.
        input: ``"continuous"`` (a true sinusoid) or ``"held"`` (sampled and held on the
            fast grid, the model of :func:`jaxplat.control.response.pof_frf`).

    Returns:
        ``(x_hat, y)``: state amplitudes at ``t = k tau`` (F, n) and output amplitudes at
        the sub-instants (F, N, r): the response at ``k tau + l Delta`` is
        ``Re(y[:, l] e^{j w k tau})``.
    """
    if input not in ("continuous", "held"):
        raise ConfigError(f"input must be 'continuous' or 'held', got {input!r}")
    f = jnp.asarray(freqs_hz)
    return _harmonic_core(plant.A, plant.B, plant.C, plant.E, jnp.asarray(K), jnp.asarray(tau, dtype=plant.A.dtype),
                          f.astype(plant.A.dtype), jnp.asarray(w_hat), jnp.asarray(Cz), input == "held")


def zeroth_harmonic(y, freqs_hz, tau):
    """``H0 = (1/N) sum_l y_l e^{-j w l Delta}`` from :func:`harmonic_response` output (F, N, r) -> (F, r)."""
    N = y.shape[1]
    dt = tau / N
    rot = jnp.exp(-1j * 2 * jnp.pi * jnp.asarray(freqs_hz)[:, None] * jnp.arange(N)[None, :] * dt)
    return jnp.einsum("fl,flr->fr", rot, y) / N


def mean_square(y):
    """Exact time-averaged mean square over the fast instants, ``mean_l |y_l|^2 / 2`` (F, r)."""
    return 0.5 * jnp.mean(jnp.abs(y) ** 2, axis=1)


# --------------------------------------------------------------------------- sweep


@jax.jit
def _sweep_chunk(A, B, C, E, K, tau, f, w, Cz):
    xhat, y = _harmonic_core(A, B, C, E, K, tau, f, w, Cz, False)
    # actuator voltages: POF holds u_l = K_l y(k tau) over sub-interval l, and the
    # sensor sample y(k tau) has the complex amplitude C x_hat, so u_l = K_l C x_hat
    u = jnp.einsum("lmp,pn,fn->flm", K.astype(xhat.dtype), C.astype(xhat.dtype), xhat)  # (F, N, m)
    return jnp.abs(zeroth_harmonic(y, f, tau)), mean_square(y), mean_square(u), jnp.max(jnp.abs(u), axis=1)


def sweep(plant: Plant, K, tau, wheel: HarmonicWheel, rpm, Cz, chunk: int = 4096) -> dict:
    """Wheel-speed sweep: per speed and harmonic, zeroth-harmonic amplitudes and mean squares.

    Args:
        plant: plant whose ``E`` is (n, 6) (:func:`jaxplat.plant.statespace.wheel_plant`).
        K: (N, m, p) gains (zeros: open loop).  tau: s.
        wheel: harmonic model.  rpm: (S,) speeds.  Cz: (r, n) outputs.
        chunk: frequencies per evaluation (memory bound).

    Returns:
        dict of NumPy arrays: ``rpm`` (S,), ``freqs_hz`` (S, H), ``amplitude`` (S, H) of the
        disturbance (N or N m), ``h0_abs`` (S, H, r) amplitude of each harmonic in each
        output (zeroth harmonic), ``ms`` (S, H, r) exact mean squares, ``rms`` (S, r) =
        ``sqrt(sum_H ms)``, ``h``, ``kind``; actuator voltages (held, ``u_l = K_l C x``):
        ``voltage_rms`` (S, m), RMS over time expected over the random phases, and
        ``voltage_peak_bound`` (S, m), ``sum_H max_l |u_l|``, the peak when every
        harmonic's phase lines up (an upper bound on any phase draw).
    """
    dt = plant.A.dtype

    def one(fp, wp):
        return _sweep_chunk(plant.A, plant.B, plant.C, plant.E, jnp.asarray(K), jnp.asarray(tau, dt),
                            jnp.asarray(fp, dt), jnp.asarray(wp), jnp.asarray(Cz))

    return _sweep(one, wheel, rpm, np.asarray(Cz).shape[0], np.asarray(K).shape[1], chunk)


def loop_sweep(ev, fs, comp, wheel: HarmonicWheel, rpm, chunk: int = 2048) -> dict:
    """:func:`sweep` of the realistic periodic loop (:func:`jaxplat.control.loop.loop_harmonic`).

    Args:
        ev: an evaluation plant whose ``E`` holds the six node-1 inputs (its model built from
            :func:`jaxplat.plant.statespace.wheel_plant`); fs: ``ev`` sampled without the shaping
            filter; comp: the compensator as it runs (delay inside).
        wheel, rpm, chunk: as :func:`sweep`.

    Returns:
        :func:`sweep`'s dict, the outputs ``ev``'s ``z`` rows (sensors, RWA translation, base
        force) and the voltages ``u_l`` of the compensator at the fast instants.
    """

    def one(fp, wp):  # loop_harmonic checks the plant and runs compiled, the plant and the loop as arguments
        z, u = loop_harmonic(ev, fs, comp, fp, wp)
        return _loop_summaries(z, u, jnp.asarray(fp), fs.delta * z.shape[1])

    return _sweep(one, wheel, rpm, int(ev.Cz.shape[0]), int(fs.Gamma.shape[1]), chunk)


@jax.jit
def _loop_summaries(z, u, freqs_hz, tau):
    return jnp.abs(zeroth_harmonic(z, freqs_hz, tau)), mean_square(z), mean_square(u), jnp.max(jnp.abs(u), axis=1)


def _sweep(one, wheel, rpm, r: int, m_in: int, chunk: int) -> dict:
    """The speeds x harmonics of ``wheel`` through ``one(freqs, w_hat) -> (h0, ms, ms_u, peak_u)``, in
    padded chunks (one compilation for every chunk)."""
    h, c, d, kind = harmonic_table(wheel)
    rpm = np.asarray(rpm, dtype=np.float64)
    S, H = rpm.size, h.size
    f = (rpm[:, None] * h[None, :] / 60.0).ravel()
    a = (c[None, :] * rpm[:, None] ** 2).ravel()
    w = a[:, None] * np.tile(d, (S, 1))
    outs = [np.empty((S * H, k)) for k in (r, r, m_in, m_in)]
    for s0 in range(0, S * H, chunk):
        sl = slice(s0, min(s0 + chunk, S * H))
        fi = f[sl]
        m = fi.size
        fp = np.concatenate([fi, np.zeros(chunk - m)]) if m < chunk and S * H > chunk else fi
        wp = np.concatenate([w[sl], np.zeros((fp.size - m, 6))]) if fp.size > m else w[sl]
        for o, x in zip(outs, one(fp, wp), strict=True):
            o[sl] = np.asarray(x)[:m]
    h0, ms, vms, vpk = (o.reshape(S, H, -1) for o in outs)
    return dict(rpm=rpm, freqs_hz=f.reshape(S, H), amplitude=a.reshape(S, H), h0_abs=h0, ms=ms,
                rms=np.sqrt(ms.sum(axis=1)), h=h, kind=kind, voltage_rms=np.sqrt(vms.sum(axis=1)),
                voltage_peak_bound=vpk.sum(axis=1))


def rss(rms, sl):
    """Root-sum-square of the RMS of a group of outputs (last axis)."""
    return np.sqrt(np.sum(np.asarray(rms)[..., sl] ** 2, axis=-1))


def mode_crossings(freqs_hz, wheel: HarmonicWheel, rpm_max: float, rpm_min: float = 0.0) -> dict:
    """Speeds where harmonic lines ``h rpm / 60`` cross the modes.

    Returns:
        ``fundamental``: one entry per distinct mode frequency (a repeated pair is one
        entry listing both ``modes``) with ``rpm = 60 f`` and whether it lies in the range;
        ``in_range``: every (type, h, modes) crossing inside ``[rpm_min, rpm_max]``.
    """
    h, _, _, kind = harmonic_table(wheel)
    f = np.asarray(freqs_hz, dtype=np.float64)
    groups = []  # repeated pairs (rock, horizontal) reported once, with both mode numbers
    for j, fj in enumerate(f):
        if groups and abs(fj - groups[-1][1]) <= 1e-6 * abs(fj):
            groups[-1][0].append(j + 1)
        else:
            groups.append(([j + 1], float(fj)))
    fund = [dict(modes=g, frequency_hz=fj, rpm=60.0 * fj, in_range=bool(rpm_min <= 60 * fj <= rpm_max))
            for g, fj in groups]
    cross = []
    for hi, ki in sorted(set(zip(h.tolist(), kind.tolist(), strict=True))):
        for g, fj in groups:
            r = 60.0 * fj / hi
            if rpm_min <= r <= rpm_max:
                cross.append(dict(type=TYPES[ki], h=float(hi), modes=g, frequency_hz=fj, rpm=float(r)))
    cross.sort(key=lambda x: x["rpm"])
    return dict(fundamental=fund, in_range=cross)


# --------------------------------------------------------------------------- time simulation


def simulate_wheel(plant: Plant, K, tau, wheel: HarmonicWheel, rpm, phases, seconds, Cz=None,
                   steady_start: bool = True, voltages: bool = False):
    """Exact time simulation of the POF loop under a continuous harmonic wheel disturbance.

    The harmonics are generated by an exosystem appended to the plant (one undamped
    2-state oscillator per harmonic, ``[cos, sin]`` of ``w_i t + phi_i``), so
    :func:`jaxplat.control.response.simulate_pof`'s exact discretisation reproduces the
    continuous sinusoids without any hold.  ``steady_start`` starts the plant in the
    periodic steady state predicted by :func:`harmonic_response` (no transient), so the
    simulation must match the prediction at every fast instant.

    Returns:
        ``(t, z, z_pred)``: fast instants (T,), simulated outputs (T, r) (``Cz`` or the
        sensors) and the prediction ``Re(sum_i a_i e^{j phi_i} y_{i,l} e^{j w_i k tau})``;
        with ``voltages=True`` also the held actuator voltages (T, m).
    """
    h, c, d, _ = harmonic_table(wheel)
    keep = h * float(rpm) != 0
    h, c, d, phases = h[keep], c[keep], d[keep], np.asarray(phases)[keep]
    om = 2 * np.pi * h * float(rpm) / 60.0
    a = c * float(rpm) ** 2
    n = plant.A.shape[0]
    H = h.size
    A = np.asarray(plant.A)
    E = np.asarray(plant.E)
    Cz = np.asarray(plant.C if Cz is None else Cz)
    Aa = np.zeros((n + 2 * H, n + 2 * H))
    Aa[:n, :n] = A
    for i in range(H):
        j = n + 2 * i
        Aa[j:j + 2, j:j + 2] = om[i] * np.array([[0.0, -1.0], [1.0, 0.0]])
        # w = a Re(d e^{j theta}) = a (Re d cos theta - Im d sin theta)
        G = a[i] * np.stack([d[i].real, -d[i].imag], axis=1)  # (6, 2)
        Aa[:n, j:j + 2] = E @ G
    Ba = np.concatenate([np.asarray(plant.B), np.zeros((2 * H, plant.B.shape[1]))])
    Ca = np.concatenate([np.asarray(plant.C), np.zeros((plant.C.shape[0], 2 * H))], axis=1)
    pa = Plant(A=jnp.asarray(Aa), B=jnp.asarray(Ba), C=jnp.asarray(Ca), E=jnp.zeros((n + 2 * H, 1)))
    K = np.asarray(K)
    N = K.shape[0]
    n_per = int(round(float(seconds) / float(tau)))
    x0 = np.zeros(n + 2 * H)
    x0[n::2] = np.cos(phases)
    x0[n + 1::2] = np.sin(phases)
    w_hat = (a * np.exp(1j * phases))[:, None] * d
    xhat, y = harmonic_response(plant, K, tau, h * float(rpm) / 60.0, w_hat, Cz)
    if steady_start:
        x0[:n] = np.real(np.sum(np.asarray(xhat), axis=0))
    sim = simulate_pof(pa, jnp.asarray(K), float(tau), jnp.zeros((n_per * N, 1)), x0=jnp.asarray(x0))
    z = np.asarray(sim.x)[:, :n] @ Cz.T
    k = np.arange(n_per)
    rot = np.exp(1j * om[None, :] * k[:, None] * float(tau))  # (P, H)
    zp = np.real(np.einsum("ph,hlr->plr", rot, np.asarray(y))).reshape(n_per * N, -1)
    if voltages:  # the held actuator voltages (T, m) as well
        return np.asarray(sim.t), z, zp, np.asarray(sim.u)
    return np.asarray(sim.t), z, zp
