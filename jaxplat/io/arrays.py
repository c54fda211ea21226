"""NumPy array files: ``save_npz``/``load_npz`` and the state-space plant format (docs/export.md)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..plant.statespace import Plant
from .files import replace_atomically
from .runfiles import MAX_NPZ_BYTES, read_npz, regular_file

__all__ = ["save_npz", "load_npz", "save_statespace", "load_statespace", "to_control", "loop_to_control"]


def save_npz(path, **arrays) -> Path:
    """Save arrays to a compressed ``.npz`` that loads with ``allow_pickle=False``.

    Raises:
        ValueError: an array has ``dtype=object`` (it would need pickle).
    """
    out = {}
    for k, v in arrays.items():
        a = np.asarray(v)
        if a.dtype == object:
            raise ConfigError(f"save_npz: array {k!r} has dtype=object (would need pickle); "
                             "convert it to a numeric or string array")
        out[k] = a
    path = Path(path)
    path = path if path.suffix == ".npz" else path.with_name(path.name + ".npz")
    with replace_atomically(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **out)
    return path


def load_npz(path) -> dict:
    """Load every array of an ``.npz`` with ``allow_pickle=False``, checked before it is
    inflated (:func:`jaxplat.io.runfiles.read_npz`: size limits, no object array).

    Raises:
        ConfigError: naming the file and what is wrong with it.
    """
    return read_npz(path, None)


def _plant_arrays(plant):
    return {k: np.asarray(getattr(plant, k), dtype=np.float64) for k in ("A", "B", "C", "E")}


def save_statespace(path, plant, noise_psd=None, **extra) -> Path:
    """Save a :class:`jaxplat.plant.statespace.Plant` (``A, B, C, E`` and optional ``noise_psd``).

    ``.mat`` paths are written with :func:`scipy.io.savemat`; anything else as
    ``.npz`` (:func:`save_npz`); both atomically (:mod:`jaxplat.io.atomic`).  Input/output names ``u1..um``, ``w1..wq``,
    ``y1..yp`` are stored alongside.

    Args:
        path: output file.
        plant: the plant (``x' = A x + B u + E w``, ``y = C x``).
        noise_psd: optional disturbance intensity (q, q) or (q,), N^2 s (two-sided PSD).
        **extra: more arrays to store.
    """
    arrs = _plant_arrays(plant)
    m, q, p = arrs["B"].shape[1], arrs["E"].shape[1], arrs["C"].shape[0]
    arrs["input_names"] = np.array([f"u{i + 1}" for i in range(m)] + [f"w{i + 1}" for i in range(q)])
    arrs["output_names"] = np.array([f"y{i + 1}" for i in range(p)])
    if noise_psd is not None:
        arrs["noise_psd"] = np.asarray(noise_psd, dtype=np.float64)
    for k, v in extra.items():
        arrs[k] = np.asarray(v)
    path = Path(path)
    if path.suffix == ".mat":
        from scipy.io import savemat

        with replace_atomically(path) as tmp, open(tmp, "wb") as f:  # never a truncated .mat in place
            savemat(f, arrs)
        return path
    return save_npz(path, **arrs)


def load_statespace(path):
    """Read a file written by :func:`save_statespace`.

    Returns:
        ``(plant, extras)``: a :class:`jaxplat.plant.statespace.Plant` (NumPy-backed arrays
        converted with ``jnp.asarray``) and a dict of the other arrays.
    """
    import jax.numpy as jnp

    path = Path(path)
    if path.suffix == ".mat":
        from scipy.io import loadmat

        regular_file(path, str(path), MAX_NPZ_BYTES)
        try:
            d = {k: v for k, v in loadmat(path).items() if not k.startswith("__")}
        except (ValueError, TypeError, OSError, NotImplementedError) as e:
            raise ConfigError(f"{path}: not a readable .mat file ({type(e).__name__}: {' '.join(str(e).split())})") \
                from None
    else:
        d = load_npz(path)
    missing = [k for k in ("A", "B", "C", "E") if k not in d]
    if missing:
        raise ConfigError(f"{path}: not a state-space file (missing {missing[0]!r})")
    mats = {k: np.asarray(d.pop(k)) for k in ("A", "B", "C", "E")}
    n = mats["A"].shape[0] if mats["A"].ndim == 2 else -1
    for k, a in mats.items():
        if a.ndim != 2 or a.dtype.kind not in "fiu" or not np.all(np.isfinite(a)):
            raise ConfigError(f"{path}: {k} must be a 2-D array of finite real numbers, got {a.dtype} {a.shape}")
    if mats["A"].shape != (n, n) or mats["B"].shape[0] != n or mats["E"].shape[0] != n or mats["C"].shape[1] != n:
        raise ConfigError(f"{path}: inconsistent shapes A {mats['A'].shape}, B {mats['B'].shape}, "
                          f"C {mats['C'].shape}, E {mats['E'].shape}")
    return Plant(*(jnp.asarray(mats[k]) for k in ("A", "B", "C", "E"))), d


def to_control(plant):
    """A ``control.StateSpace`` of the plant with inputs ``[u, w]`` and outputs ``y``.

    Raises:
        ImportError: python-control is not installed (it is optional).
    """
    try:
        import control
    except ImportError as e:
        raise ImportError("jaxplat.io.to_control needs the optional package python-control "
                          "(pip install control)") from e
    a = _plant_arrays(plant)
    m, q, p = a["B"].shape[1], a["E"].shape[1], a["C"].shape[0]
    return control.ss(a["A"], np.hstack([a["B"], a["E"]]), a["C"], np.zeros((p, m + q)),
                      inputs=[f"u{i + 1}" for i in range(m)] + [f"w{i + 1}" for i in range(q)],
                      outputs=[f"y{i + 1}" for i in range(p)], name="jaxplat_platform")


def loop_to_control(fs, comp, z_names=None) -> dict:
    """The realistic loop at the fast rate as python-control objects (the loop jaxplat designed).

    ``fs`` is a :class:`~jaxplat.control.sampling.FastSystem` (the evaluation plant sampled at
    ``Delta``), ``comp`` a time-invariant :class:`~jaxplat.control.compensator.Compensator` **as it
    runs** (the computation delay inside: ``delay_compensator(c, delay)``).  Every object is
    discrete with ``dt = Delta``, in balanced coordinates (the sampling's, then a diagonal
    similarity per object, LAPACK's balancing: the same transfer functions, entries of moderate
    size for python-control's algorithms).  Signal names carry their
    units: ``u1_V`` .. (actuator voltages), ``y1_V`` .. (the sensor signal the compensator
    reads), ``w1`` .. (the disturbance input of ``fs``: forces in N when sampled without the
    shaping filter, the filter's white noise otherwise) and the ``z`` rows (``sensor_1_V`` ..,
    ``rwa_x_m`` .., ``base_fx_N`` ..).

    Returns:
        dict ``plant`` (inputs ``u, w``; outputs ``y, z``), ``compensator`` (inputs ``y``, outputs
        ``u``: jaxplat's positive feedback ``u = K y``), ``loop`` (the loop broken at the plant
        input in python-control's negative-feedback convention, ``L = -K P_yu``: its
        ``control.disk_margins``, ``nyquist_plot`` and ``feedback(L)`` are those of the loop), and
        ``closed_loop`` (inputs ``w``; outputs ``z, u``).

    Raises:
        ImportError: python-control is not installed (it is optional).
        ConfigError: a periodic compensator (POF: no LTI form at the fast rate).
    """
    import scipy.linalg as sla

    try:
        import control
    except ImportError as e:
        raise ImportError("jaxplat.io.loop_to_control needs the optional package python-control "
                          "(pip install control)") from e
    Ac, Bc, Cc, Dc = (np.asarray(x, dtype=np.float64) for x in (comp.Ac, comp.Bc, comp.Cc, comp.Dc))
    if Ac.shape[0] > 1 and not all(np.allclose(x, x[:1], rtol=0.0, atol=0.0) for x in (Ac, Bc, Cc, Dc)):
        raise ConfigError("loop_to_control needs a time-invariant compensator (a periodic one, such as the POF, "
                          "has no LTI form at the fast rate)")
    ak, bk, ck, dk = Ac[0], Bc[0], Cc[0], Dc[0]
    sc = np.ones(np.asarray(fs.Phi).shape[0]) if fs.scale is None else np.asarray(fs.scale, dtype=np.float64)
    phi = np.asarray(fs.Phi) * sc[None, :] / sc[:, None]
    gam, gw = np.asarray(fs.Gamma) / sc[:, None], np.asarray(fs.Gamma_w) / sc[:, None]
    c, cz = np.asarray(fs.C) * sc[None, :], np.asarray(fs.Cz) * sc[None, :]
    dzu, dzw = np.asarray(fs.Dzu), np.asarray(fs.Dzw)
    dt = float(fs.delta)
    m, q, p, r = gam.shape[1], gw.shape[1], c.shape[0], cz.shape[0]
    if z_names is None:
        z_names = [f"sensor_{i + 1}_V" for i in range(r - 6)] + ["rwa_x_m", "rwa_y_m", "rwa_z_m", "base_fx_N",
                                                                "base_fy_N", "base_fz_N"]
    u_n, y_n, w_n = [f"u{i + 1}_V" for i in range(m)], [f"y{i + 1}_V" for i in range(p)], [f"w{i + 1}" for i in range(q)]
    def ss(a, b, c_, d, **kw):
        # a diagonal similarity balancing a (LAPACK gebal, powers of 2, exact): with every mode and the
        # AA filter the sampling's coordinates still leave entries up to ~1e11, and python-control's
        # frequency responses of such a realisation were measured 7 % off
        if a.shape[0]:
            t = sla.matrix_balance(a, permute=False, separate=True)[1][0]
            a, b, c_ = a * t[None, :] / t[:, None], b / t[:, None], c_ * t[None, :]
        return control.ss(a, b, c_, d, dt, **kw)

    plant = ss(phi, np.hstack([gam, gw]), np.vstack([c, cz]), np.block([[np.zeros((p, m + q))], [dzu, dzw]]),
               inputs=u_n + w_n, outputs=y_n + list(z_names), name="platform")
    comp_ss = ss(ak, bk, ck, dk, inputs=y_n, outputs=u_n, name="compensator")
    # L = -K P_yu on [x; xc]: x+ = phi x + gam v, xc+ = ac xc + bc c x, output -(ck xc + dk c x)
    nk = ak.shape[0]
    al = np.block([[phi, np.zeros((phi.shape[0], nk))], [bk @ c, ak]])
    loop = ss(al, np.vstack([gam, np.zeros((nk, m))]), -np.hstack([dk @ c, ck]), np.zeros((m, m)), inputs=u_n,
              outputs=[f"{x}_fed_back" for x in u_n], name="loop_at_plant_input")
    a = np.block([[phi + gam @ dk @ c, gam @ ck], [bk @ c, ak]])
    b = np.vstack([gw, np.zeros((nk, q))])
    cu = np.hstack([dk @ c, ck])
    cc = np.vstack([np.hstack([cz, np.zeros((r, nk))]) + dzu @ cu, cu])
    closed = ss(a, b, cc, np.vstack([dzw, np.zeros((m, q))]), inputs=w_n, outputs=list(z_names) + u_n,
                name="closed_loop")
    return dict(plant=plant, compensator=comp_ss, loop=loop, closed_loop=closed)
