"""NumPy array files: ``save_npz``/``load_npz`` and the state-space plant format (docs/export.md)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..plant.statespace import Plant
from .files import replace_atomically
from .runfiles import MAX_NPZ_BYTES, read_npz, regular_file

__all__ = ["save_npz", "load_npz", "save_statespace", "load_statespace", "to_control"]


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
