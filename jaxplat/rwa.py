"""Harmonic response to reaction-wheel disturbances and wheel-speed sweeps.

The wheel (:mod:`jaxplat.disturbance`, Masterson, Miller & Grogan 2002) applies at
node 1 a sum of sinusoids ``C_i Omega^2 sin(2 pi h_i Omega/60 t + phi_i)``: radial
forces (Fx, Fy, rotating), axial force Fz and radial torques (Mx, My, rotating).
Written as complex harmonics, harmonic ``i`` is ``w(t) = Re(a_i d_i e^{j(w_i t + phi_i)})``
with ``a_i = C_i Omega^2``, ``w_i = 2 pi h_i Omega / 60`` and the direction
``d = [-j, -1, 0, 0, 0, 0]`` (radial force: ``Fx = sin``, ``Fy = -cos``), ``[0, 0, -j, 0,
0, 0]`` (axial) or ``[0, 0, 0, -j, -1, 0]`` (radial torque), exactly the convention of
:func:`jaxplat.disturbance.wheel_disturbance` (tested).

Torques.  The plant's ``E`` (:func:`jaxplat.statespace.reduced_plant`) holds unit
*forces* at node 1 only; the torques enter through node 1's rotational rows of the
mode shapes: ``E6 = [0; phi[node1, :]^T]`` for ``[Fx, Fy, Fz, Mx, My, Mz]``
(:func:`disturbance_matrix`; node 1 is the master of the rigid links, reduced DOF
0..5).

Steady state of the sampled-data POF loop (:func:`harmonic_response`).  The
closed loop is periodic with period ``tau``, so a sinusoid of frequency ``w`` in
gives, at the fast instants ``t = k tau + l Delta``, the response
``Re(y_l e^{j w k tau})``: per sub-instant complex amplitudes ``y_l`` (l = 0..N-1).
Over one fast step a *continuous* sinusoid (not a held one) enters the
exact discretisation through ``G(w) = (j w I - A)^-1 (e^{j w Delta} I - Phi) E``
(``= Gamma_w`` at ``w = 0``), and lifting over a period as in
:func:`jaxplat.response.pof_frf` gives ``x_hat = (e^{j w tau} I - A_cl)^-1 s_N`` and
``y_l = Cz (M_l x_hat + s_l)``.  Two summaries:

* the **zeroth harmonic** ``H0(w) = (1/N) sum_l y_l e^{-j w l Delta}``, the component
  of the output at the input frequency: with ``K = 0`` it is exactly the continuous
  FRF ``Cz (j w I - A)^-1 E`` (open loop), and with the held input matrix
  (``input="held"``) it is :func:`jaxplat.response.pof_frf` (both tested).  Used for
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

import json
import logging
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from . import config as cfgmod
from .config import Field, extend_schema
from .discrete import zoh
from .disturbance import HarmonicWheel, imbalance_wheel, ithaco_e_wheel
from .io import json_safe
from .statespace import Plant

__all__ = [
    "node1_dofs",
    "disturbance_matrix",
    "wheel_plant",
    "output_matrix",
    "OUTPUT_LABELS",
    "harmonic_table",
    "harmonic_response",
    "sweep",
    "simulate_wheel",
    "wheel_force_history",
    "mode_crossings",
    "plot_waterfall",
    "plot_campbell",
    "plot_sweep",
    "run_rwa",
    "DEFAULTS",
]

log = logging.getLogger("jaxplat")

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


def node1_dofs(n_sub: int = 1) -> np.ndarray:
    """Reduced-DOF indices of node 1's [ux, uy, uz, rx, ry, rz] (0..5 for the platform)."""
    from .constraints import constraint_map
    from .frame import mesh

    cmap = constraint_map(mesh(int(n_sub)))
    return cmap.master_dofs


def disturbance_matrix(red, n_sub: int = 1):
    """(2r, 6) input matrix of ``[Fx, Fy, Fz, Mx, My, Mz]`` at node 1: ``[0; phi[node1]^T]``.

    Its first three columns equal the reduced plant's ``E`` (unit forces).
    """
    idx = node1_dofs(n_sub)
    phi = red.phi
    e = phi[idx, :].T
    return jnp.concatenate([jnp.zeros_like(e), e], axis=0)


def wheel_plant(red, n_sub: int = 1) -> Plant:
    """The reduced plant with ``E`` replaced by the six node-1 force/torque inputs."""
    p = red.plant
    return Plant(A=p.A, B=p.B, C=p.C, E=disturbance_matrix(red, n_sub))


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
    :func:`jaxplat.disturbance.wheel_disturbance` with the same phases (tested).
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
            fast grid, the model of :func:`jaxplat.response.pof_frf`).

    Returns:
        ``(x_hat, y)``: state amplitudes at ``t = k tau`` (F, n) and output amplitudes at
        the sub-instants (F, N, r): the response at ``k tau + l Delta`` is
        ``Re(y[:, l] e^{j w k tau})``.
    """
    if input not in ("continuous", "held"):
        raise ValueError(f"input must be 'continuous' or 'held', got {input!r}")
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
        plant: plant whose ``E`` is (n, 6) (:func:`wheel_plant`).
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
    h, c, d, kind = harmonic_table(wheel)
    rpm = np.asarray(rpm, dtype=np.float64)
    S, H = rpm.size, h.size
    f = (rpm[:, None] * h[None, :] / 60.0).ravel()
    a = (c[None, :] * rpm[:, None] ** 2).ravel()
    w = a[:, None] * np.tile(d, (S, 1))
    r = np.asarray(Cz).shape[0]
    h0 = np.empty((S * H, r))
    ms = np.empty((S * H, r))
    m_in = np.asarray(K).shape[1]
    vms = np.empty((S * H, m_in))
    vpk = np.empty((S * H, m_in))
    for s0 in range(0, S * H, chunk):
        sl = slice(s0, min(s0 + chunk, S * H))
        fi = f[sl]
        # pad to a fixed chunk so one compilation serves every chunk
        m = fi.size
        fp = np.concatenate([fi, np.zeros(chunk - m)]) if m < chunk and S * H > chunk else fi
        wp = np.concatenate([w[sl], np.zeros((fp.size - m, 6))]) if fp.size > m else w[sl]
        a0, b0, c0, d0 = _sweep_chunk(plant.A, plant.B, plant.C, plant.E, jnp.asarray(K),
                                      jnp.asarray(tau, plant.A.dtype), jnp.asarray(fp, plant.A.dtype),
                                      jnp.asarray(wp), jnp.asarray(Cz))
        h0[sl] = np.asarray(a0)[:m]
        ms[sl] = np.asarray(b0)[:m]
        vms[sl] = np.asarray(c0)[:m]
        vpk[sl] = np.asarray(d0)[:m]
    h0 = h0.reshape(S, H, r)
    ms = ms.reshape(S, H, r)
    vms = vms.reshape(S, H, m_in)
    vpk = vpk.reshape(S, H, m_in)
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
    :func:`jaxplat.response.simulate_pof`'s exact discretisation reproduces the
    continuous sinusoids without any hold.  ``steady_start`` starts the plant in the
    periodic steady state predicted by :func:`harmonic_response` (no transient), so the
    simulation must match the prediction at every fast instant.

    Returns:
        ``(t, z, z_pred)``: fast instants (T,), simulated outputs (T, r) (``Cz`` or the
        sensors) and the prediction ``Re(sum_i a_i e^{j phi_i} y_{i,l} e^{j w_i k tau})``;
        with ``voltages=True`` also the held actuator voltages (T, m).
    """
    from .response import simulate_pof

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


# --------------------------------------------------------------------------- plots


def plot_waterfall(sw_open: dict, sw_closed: dict | None, mode_freqs, *, group=SENSORS, f_max=None,
                   title="Waterfall: sensor response to the wheel harmonics", unit="V"):
    """Response vs wheel speed and frequency: each harmonic at ``(h rpm/60, rpm)``, coloured
    by its amplitude (dB, root-sum-square over the ``group`` outputs), open | closed loop."""
    from matplotlib import colors

    from .plot import _figure, _style

    sets = [("open loop", sw_open)] + ([("closed loop (POF)", sw_closed)] if sw_closed is not None else [])
    amps = [np.sqrt(np.sum(s["h0_abs"][..., group] ** 2, axis=-1)) for _, s in sets]
    db = [20 * np.log10(np.maximum(a, 1e-300)) for a in amps]
    pos = np.concatenate([x[np.isfinite(x) & (a > 0)] for x, a in zip(db, amps, strict=True)])
    vmax = float(np.max(pos)) if pos.size else 0.0
    vmin = vmax - 80.0
    f_all = sw_open["freqs_hz"]
    f_max = float(np.max(f_all)) if f_max is None else float(f_max)
    with _style():
        fig = _figure((4.2 * len(sets) + 1.0, 4.2))
        axs = fig.subplots(1, len(sets), sharey=True, squeeze=False)[0]
        for ax, (name, s), d in zip(axs, sets, db, strict=True):
            rpm = np.broadcast_to(s["rpm"][:, None], s["freqs_hz"].shape)
            order = np.argsort(d.ravel())
            sc = ax.scatter(s["freqs_hz"].ravel()[order], rpm.ravel()[order], c=d.ravel()[order], s=3,
                            cmap="viridis", norm=colors.Normalize(vmin, vmax), linewidths=0)
            for fm in mode_freqs:
                ax.axvline(fm, color="#b2182b", lw=0.6, ls="--")
            ax.set_xlim(0, f_max)
            ax.set_xlabel("frequency (Hz)")
            ax.set_title(name)
        axs[0].set_ylabel("wheel speed (rpm)")
        fig.colorbar(sc, ax=list(axs), label=f"amplitude (dB re 1 {unit})")
        fig.suptitle(title)
    return fig


def plot_campbell(wheel: HarmonicWheel, rpm_max, mode_freqs, *, crossings=None, f_max=None, rpm_min=0.0):
    """Campbell diagram: harmonic lines ``h rpm / 60`` vs the platform modes (dashed)."""
    from .plot import _figure, _style

    h, _, _, kind = harmonic_table(wheel)
    colours = {0: "#4c6a8a", 1: "#e07b1a", 2: "#2ca02c"}
    r = np.array([rpm_min, rpm_max], dtype=float)
    f_max = float(max(np.max(mode_freqs) * 1.1, np.max(h) * rpm_max / 60.0 * 0.5)) if f_max is None else f_max
    with _style():
        fig = _figure((6.4, 4.4))
        ax = fig.add_subplot(1, 1, 1)
        seen = set()
        for hi, ki in zip(h, kind, strict=True):
            lab = TYPES[ki].replace("_", " ") if ki not in seen else None
            seen.add(ki)
            ax.plot(r, hi * r / 60.0, color=colours[ki], lw=0.8, alpha=0.8, label=lab)
            ax.annotate(f"{hi:g}", (r[1], hi * r[1] / 60.0), fontsize=6, color=colours[ki],
                        xytext=(2, 0), textcoords="offset points", annotation_clip=True)
        for j, fm in enumerate(np.unique(np.round(mode_freqs, 6))):
            ax.axhline(fm, color="#b2182b", lw=0.8, ls="--", label="platform modes" if j == 0 else None)
        if crossings:
            ax.plot([c["rpm"] for c in crossings], [c["frequency_hz"] for c in crossings], "o", ms=3,
                    mfc="none", mec="k", label="crossings")
        ax.set_xlim(rpm_min, rpm_max)
        ax.set_ylim(0, f_max)
        ax.set_xlabel("wheel speed (rpm)")
        ax.set_ylabel("frequency (Hz)")
        ax.set_title(f"Campbell diagram ({wheel.name or 'wheel'})")
        ax.legend(loc="upper left", fontsize=7)
    return fig


def plot_sweep(rpm, groups: dict):
    """RMS vs wheel speed, open vs closed: ``groups = {title: (open (S,), closed (S,), unit)}``."""
    from .plot import _figure, _style

    with _style():
        fig = _figure((6.4, 2.2 * len(groups) + 0.4))
        axs = fig.subplots(len(groups), 1, sharex=True, squeeze=False)[:, 0]
        for ax, (name, (o, c, unit)) in zip(axs, groups.items(), strict=True):
            # zero RMS (the wheel at rest) has no place on a log axis: leave it out
            ax.semilogy(rpm, np.where(np.asarray(o) > 0, o, np.nan), label="open loop")
            ax.semilogy(rpm, np.where(np.asarray(c) > 0, c, np.nan), ls="--", label="closed loop (POF)")
            ax.set_ylabel(f"RMS ({unit})")
            ax.set_title(name)
        axs[0].legend()
        axs[-1].set_xlabel("wheel speed (rpm)")
    return fig


# --------------------------------------------------------------------------- configuration

DEFAULTS = {
    "rwa.rpm_min": 0.0,
    "rwa.rpm_max": 6000.0,
    "rwa.n_rpm": 601,
    "rwa.wheel": "ithaco_e",
    "rwa.Us_gcm": 4.8,
    "rwa.Ud_gcm2": 15.4,
    "rwa.plant": "reduced",
    "rwa.check_rpm": 3000.0,
    "rwa.check_seconds": 0.1,
    "rwa.f_max_plot": 700.0,
    "rwa.blas_threads": 1,
}


def _register_schema():
    extend_schema({
        "rwa.rpm_min": Field("float", None, lo=0.0, unit="rpm", doc="lowest wheel speed of the sweep [0]"),
        "rwa.rpm_max": Field("float", None, lo=0.0, lo_open=True, unit="rpm", doc="highest wheel speed [6000]"),
        "rwa.n_rpm": Field("int", None, lo=2, doc="speeds in the sweep [601]"),
        "rwa.wheel": Field("choice", None, choices=("ithaco_e", "imbalance"),
                           doc="harmonic table (Ithaco E-wheel) or static/dynamic imbalance only [ithaco_e]"),
        "rwa.Us_gcm": Field("float", None, lo=0.0, unit="g cm", doc="static imbalance (wheel = imbalance) [4.8]"),
        "rwa.Ud_gcm2": Field("float", None, lo=0.0, unit="g cm^2",
                             doc="dynamic imbalance (wheel = imbalance) [15.4]"),
        "rwa.plant": Field("choice", None, choices=("reduced", "full"),
                           doc="evaluate on the 6-mode plant or on every mode below 2 kHz [reduced]"),
        "rwa.check_rpm": Field("float", None, lo=0.0, lo_open=True, unit="rpm",
                               doc="speed of the time-simulation check [3000]"),
        "rwa.check_seconds": Field("float", None, lo=0.0, unit="s", doc="simulated time of the check (0 = off) [0.1]"),
        "rwa.f_max_plot": Field("float", None, lo=0.0, lo_open=True, unit="Hz", doc="waterfall frequency axis [700]"),
        "rwa.blas_threads": Field("int", None, lo=0, doc="OpenBLAS threads during the run (0 = leave; "
                                                        "see jaxplat.montecarlo.set_blas_threads) [1]"),
    }, replace=True)


_register_schema()


def _get(cfg, key):
    v = cfgmod.get(cfg, key)
    return DEFAULTS[key] if v is None else v


def wheel_from_config(cfg) -> HarmonicWheel:
    if _get(cfg, "rwa.wheel") == "imbalance":
        return imbalance_wheel(float(_get(cfg, "rwa.Us_gcm")), float(_get(cfg, "rwa.Ud_gcm2")))
    return ithaco_e_wheel()


# --------------------------------------------------------------------------- runner





def _summary_block(sw, prefix):
    rms = sw["rms"]
    return {
        f"{prefix}sensor_rms_v": rms[:, SENSORS].tolist(),
        f"{prefix}sensor_rss_v": rss(rms, SENSORS).tolist(),
        f"{prefix}rwa_motion_rms": rms[:, RWA_MOTION].tolist(),
        f"{prefix}rwa_translation_rss_m": rss(rms, slice(8, 11)).tolist(),
        f"{prefix}rwa_rotation_rss_rad": rss(rms, slice(11, 14)).tolist(),
        f"{prefix}base_force_rms_n": rms[:, BASE_FORCE].tolist(),
        f"{prefix}base_force_rss_n": rss(rms, BASE_FORCE).tolist(),
    }


def run_rwa(cfg: dict, out_dir, quiet: bool = False) -> dict:
    """``jaxplat run rwa``: wheel-speed sweep open vs closed loop with the paper's POF design.

    The controller is designed as in ``jaxplat run paper`` (paper weights).  Writes
    ``summary.json``, ``sweep.npz`` and ``waterfall.png``, ``waterfall_base_force.png``,
    ``campbell.png``, ``sweep_rms.png``.
    """
    from .montecarlo import _Watchdog, set_blas_threads

    if int(_get(cfg, "rwa.blas_threads")) > 0:
        set_blas_threads(int(_get(cfg, "rwa.blas_threads")))
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    design = cfgmod.design_from_config(cfg)

    wd = _Watchdog(300.0, None, "rwa")
    try:
        return _run_rwa(cfg, out, quiet, design, wd, t_start)
    finally:
        wd.close()


def _run_rwa(cfg, out, quiet, design, wd, t_start):
    from . import io
    from .pipeline import _design, paper_problem

    get = lambda k: cfgmod.get(cfg, k)  # noqa: E731
    wd.phase("nominal problem")
    log.info("rwa: building the nominal problem and designing the POF controller")
    prob = paper_problem(design, n_modes=get("controller.n_modes"), tau=get("controller.tau"),
                         N=get("controller.N"), samples_per_period=get("controller.samples_per_period"),
                         Q=get("controller.Q"), R=get("controller.R"), rms=get("disturbance.rms"),
                         f_max=get("disturbance.f_max"))
    res = _design(prob, 1.0, get("controller.steps"), get("controller.learning_rate"))
    K = res.K
    wd.phase("sweep")
    log.info("rwa: sweep of %d speeds", int(_get(cfg, "rwa.n_rpm")))
    which = _get(cfg, "rwa.plant")
    red = prob.reduced if which == "reduced" else prob.full
    plant = wheel_plant(red, design.n_sub)
    Cz = output_matrix(red)
    wheel = wheel_from_config(cfg)
    rpm = np.linspace(float(_get(cfg, "rwa.rpm_min")), float(_get(cfg, "rwa.rpm_max")), int(_get(cfg, "rwa.n_rpm")))
    sw_o = sweep(plant, jnp.zeros_like(K), prob.tau, wheel, rpm, Cz)
    sw_c = sweep(plant, K, prob.tau, wheel, rpm, Cz)
    from .discrete import sample
    from .linalg import spectral_radius
    from .pof import closed_loop

    sys_eval = prob.sys if which == "reduced" else sample(red.plant, prob.tau, prob.N)
    rho = float(spectral_radius(closed_loop(sys_eval, K, red.plant.C)))
    mode_f = np.asarray(prob.reduced.omega) / (2 * np.pi)
    cross = mode_crossings(mode_f, wheel, rpm[-1], rpm[0])

    def worst(vals):
        v = np.asarray(vals)
        i = int(np.argmax(v))
        return dict(rpm=float(rpm[i]), value=float(v[i]))

    blk_o, blk_c = _summary_block(sw_o, "open_"), _summary_block(sw_c, "closed_")
    worst_case = {}
    for name, key in (("sensor_rss_v", "sensor_rss_v"), ("rwa_translation_rss_m", "rwa_translation_rss_m"),
                      ("base_force_rss_n", "base_force_rss_n")):
        worst_case[name] = dict(open=worst(blk_o["open_" + key]), closed=worst(blk_c["closed_" + key]))
    att = {}
    for name, sl in (("sensor_rss", SENSORS), ("rwa_translation_rss", slice(8, 11)), ("base_force_rss", BASE_FORCE)):
        o, c = rss(sw_o["rms"], sl), rss(sw_c["rms"], sl)
        ok = (o > 0) & (c > 0)
        db = np.full(o.shape, np.nan)
        db[ok] = 20 * np.log10(o[ok] / c[ok])
        att[name] = db
    # time-simulation check at one speed
    check = None
    secs = float(_get(cfg, "rwa.check_seconds"))
    if secs > 0:
        wd.phase("time-simulation check")
        log.info("rwa: time-simulation check at %.0f rpm", float(_get(cfg, "rwa.check_rpm")))
        rpm_c = float(_get(cfg, "rwa.check_rpm"))
        H = harmonic_table(wheel)[0].size
        phases = np.asarray(jax.random.uniform(jax.random.PRNGKey(int(get("disturbance.seed"))), (H,),
                                               maxval=2 * np.pi))
        check = {}
        for name, Kx in (("open", jnp.zeros_like(K)), ("closed", K)):
            t, z, zp = simulate_wheel(plant, Kx, prob.tau, wheel, rpm_c, phases, secs, Cz)
            scale = np.max(np.abs(zp), axis=0)
            scale = np.where(scale > 0, scale, 1.0)
            check[name] = dict(max_rel_error=float(np.max(np.abs(z - zp) / scale)),
                               sim_rms_sensor_rss_v=float(rss(np.sqrt(np.mean(z**2, 0)), SENSORS)))
        check["rpm"] = rpm_c
        check["seconds"] = secs
        check["note"] = ("exact simulation (wheel as exosystem) started in the predicted periodic steady "
                         "state; max_rel_error is the largest deviation from the predicted waveform, per "
                         "output relative to its peak")
    summary = dict(
        wheel=dict(name=wheel.name, unverified=list(wheel.unverified), kind=_get(cfg, "rwa.wheel")),
        plant=which, n_states=int(plant.n_states), tau=prob.tau, N=prob.N,
        closed_loop_spectral_radius=rho,
        mode_frequencies_hz=mode_f.tolist(),
        rpm=rpm.tolist(),
        output_labels=list(OUTPUT_LABELS),
        **blk_o, **blk_c,
        attenuation_db=dict((k, [None if not np.isfinite(x) else float(x) for x in v]) for k, v in att.items()),
        worst_case_speed=worst_case,
        closed_actuator_rms_v=sw_c["voltage_rms"].tolist(),
        closed_actuator_peak_bound_v=sw_c["voltage_peak_bound"].tolist(),
        closed_actuator_worst=dict(rms=worst(np.max(sw_c["voltage_rms"], axis=1)),
                                   peak_bound=worst(np.max(sw_c["voltage_peak_bound"], axis=1))),
        crossings=cross,
        time_simulation_check=check,
        notes=("RMS over the fast instants of the sampled-data loop, expected over the random harmonic "
               "phases: sqrt(sum_i a_i^2 mean_l |y_il|^2 / 2) (independent harmonics). Open loop = the "
               "continuous FRF; closed loop = lifted periodic response (zeroth harmonic for the "
               "waterfall, exact fast-instant mean square for RMS). See jaxplat/rwa.py."),
    )
    summary["wall_time_s"] = time.perf_counter() - t_start
    io.save_npz(out / "sweep.npz", rpm=rpm, freqs_hz=sw_o["freqs_hz"], amplitude=sw_o["amplitude"],
                h=sw_o["h"], kind=sw_o["kind"], h0_open=sw_o["h0_abs"], h0_closed=sw_c["h0_abs"],
                rms_open=sw_o["rms"], rms_closed=sw_c["rms"], output_labels=np.asarray(OUTPUT_LABELS))
    if get("output.plots"):
        from .plot import save

        wd.phase("plots")
        dpi = int(get("output.dpi"))
        fmax = float(_get(cfg, "rwa.f_max_plot"))
        save(plot_waterfall(sw_o, sw_c, mode_f, f_max=fmax), out / "waterfall.png", dpi)
        save(plot_waterfall(sw_o, sw_c, mode_f, group=BASE_FORCE, f_max=fmax, unit="N",
                            title="Waterfall: force transmitted to the base (nodes 22-25)"),
             out / "waterfall_base_force.png", dpi)
        save(plot_campbell(wheel, rpm[-1], mode_f, crossings=cross["in_range"], f_max=fmax, rpm_min=rpm[0]),
             out / "campbell.png", dpi)
        save(plot_sweep(rpm, {
            "sensors (root-sum-square of 8)": (rss(sw_o["rms"], SENSORS), rss(sw_c["rms"], SENSORS), "V"),
            "RWA centroid translation": (rss(sw_o["rms"], slice(8, 11)), rss(sw_c["rms"], slice(8, 11)), "m"),
            "force transmitted to the base": (rss(sw_o["rms"], BASE_FORCE), rss(sw_c["rms"], BASE_FORCE), "N"),
        }), out / "sweep_rms.png", dpi)
    (out / "summary.json").write_text(json.dumps(json_safe(summary), indent=1, allow_nan=False))
    if not quiet:
        wc = worst_case["sensor_rss_v"]
        log.info("rwa: worst sensor speed open %.0f rpm, closed %.0f rpm", wc["open"]["rpm"], wc["closed"]["rpm"])
    return summary

