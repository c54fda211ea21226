"""Validated readers of the files jaxplat reads back from disk.

A file read back (a ``--from`` run's ``controller.npz``, ``design.json``,
``config.json``, ``summary.json``, a previous ``run.json``) is outside data, checked like
a configuration before any expensive work starts:

* it is a regular file (a link to one is followed) no larger than its limit, checked on
  the file system before a byte is read (:data:`MAX_JSON_BYTES`, :data:`MAX_NPZ_BYTES`);
* JSON is strict (no ``NaN``/``Infinity``, no key given twice) and at most
  :data:`MAX_JSON_DEPTH` levels deep;
* an ``.npz`` is a zip of ``.npy`` members whose declared sizes, summed, stay below
  :data:`MAX_ARRAY_BYTES` (a small file that inflates to gigabytes is refused before it is
  inflated); each member's header (dtype, shape) is read and checked against what the
  reader expects before its data are, and no object array is ever loaded (no pickle);
* values are checked by the caller's rules (:func:`controller_from_arrays`: shapes against
  the platform's transducer count, one period, the sampling period's limits).

Every refusal is a :class:`~jaxplat.errors.ConfigError` whose one line names the file,
the key and the value.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import stat
import struct
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ..errors import ConfigError

__all__ = ["MAX_JSON_BYTES", "MAX_JSON_DEPTH", "MAX_NPZ_BYTES", "MAX_ARRAY_BYTES", "ArraySpec", "read_json",
           "read_npz", "CONTROLLER_SPEC", "controller_from_arrays", "MAX_CONTROLLER_STATES", "TAU_MAX",
           "MAX_PERIOD_STEPS", "MAX_DELAY_STEPS", "regular_file"]

#: Largest JSON file read back, bytes.
MAX_JSON_BYTES = 16 << 20
#: Deepest nesting of JSON arrays and objects read back.
MAX_JSON_DEPTH = 64
#: Largest ``.npz`` file read back, bytes.
MAX_NPZ_BYTES = 512 << 20
#: Largest total of the arrays of one ``.npz`` once inflated, bytes.
MAX_ARRAY_BYTES = 1 << 30
#: Most states of a compensator read back (the LQG on every mode has about 240).
MAX_CONTROLLER_STATES = 4096
#: Most fast steps per output period ``N`` (the configuration's ``controller.N`` limit).
MAX_PERIOD_STEPS = 64
#: Most fast delay steps inside a compensator (the configuration's ``delay_steps`` limit).
MAX_DELAY_STEPS = 64
#: Longest output sampling period ``tau``, s (the platform's modes start at about 46 Hz).
TAU_MAX = 1.0
#: Shortest output sampling period, s (the configuration's ``controller.tau`` limit).
TAU_MIN = 1e-9


def regular_file(path: Path, what: str, limit: int) -> int:
    """The size of ``path`` when it is a regular file of at most ``limit`` bytes (else a ConfigError)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise ConfigError(f"{what}: no such file") from None
    except OSError as e:
        raise ConfigError(f"{what}: cannot read: {e.strerror or e}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(f"{what}: not a regular file")
    if st.st_size > limit:
        raise ConfigError(f"{what}: {st.st_size} bytes is too large (at most {limit >> 20} MiB)")
    return st.st_size


_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')


def _depth(text: str) -> int:
    """Deepest nesting of ``[``/``{`` outside JSON strings."""
    depth = best = 0
    for ch in re.findall(r"[\[\]{}]", _STRING.sub("", text)):
        depth += 1 if ch in "[{" else -1
        best = max(best, depth)
    return best


def read_json(path, what: str | None = None, *, max_bytes: int = MAX_JSON_BYTES):
    """The strict JSON value of the file ``path`` (module docstring).

    Args:
        path: the file.
        what: how messages name it (default: the path).
        max_bytes: size limit.

    Raises:
        ConfigError: missing, not a regular file, too large, not UTF-8, not strict JSON,
            or nested deeper than :data:`MAX_JSON_DEPTH`.
    """
    path = Path(path)
    what = what or str(path)
    regular_file(path, what, max_bytes)
    try:
        with open(path, "rb") as f:
            raw = f.read(max_bytes + 1)
    except OSError as e:
        raise ConfigError(f"{what}: cannot read: {e.strerror or e}") from None
    if len(raw) > max_bytes:
        raise ConfigError(f"{what}: too large (at most {max_bytes >> 20} MiB)")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{what}: not a JSON file: not UTF-8 text") from None
    if _depth(text) > MAX_JSON_DEPTH:
        raise ConfigError(f"{what}: not a usable JSON file: nested more than {MAX_JSON_DEPTH} levels deep")

    def pairs(items):
        out = {}
        for k, v in items:
            if k in out:
                raise ConfigError(f"{what}: key {k!r} is given twice in one object")
            out[k] = v
        return out

    def constant(name):
        raise ConfigError(f"{what}: {name} is not a JSON value")

    try:
        return json.loads(text, object_pairs_hook=pairs, parse_constant=constant)
    except json.JSONDecodeError as e:
        raise ConfigError(f"{what}: not a valid JSON file: {e}") from None
    except RecursionError:
        raise ConfigError(f"{what}: not a usable JSON file: nested too deeply") from None


@dataclasses.dataclass(frozen=True)
class ArraySpec:
    """What one array of an ``.npz`` must be.

    Attributes:
        kinds: accepted NumPy dtype kinds (``"f"`` float, ``"i"``/``"u"`` integer, ``"b"``
            bool, ``"U"`` text); complex and object arrays are never accepted unless named.
        ndim: the number of dimensions (None: any).
        required: whether the array must be there.
    """

    kinds: str = "fiu"
    ndim: int | None = None
    required: bool = True


def _member_header(zf: zipfile.ZipFile, info: zipfile.ZipInfo):
    with zf.open(info) as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            return np.lib.format.read_array_header_1_0(f)
        if version == (2, 0):
            return np.lib.format.read_array_header_2_0(f)
        return None  # version 3.0 (UTF-8 field names) is never written by jaxplat


def read_npz(path, spec: dict | None, what: str | None = None, *, max_bytes: int = MAX_NPZ_BYTES,
             max_array_bytes: int = MAX_ARRAY_BYTES) -> dict:
    """The arrays of the ``.npz`` file ``path`` named in ``spec``, checked (module docstring).

    Args:
        path: the file.
        spec: ``{name: ArraySpec}``; arrays not named are not loaded (None: every array of
            the file, of any dtype but object).
        what: how messages name the file (default: the path).

    Returns:
        ``{name: numpy array}`` of the arrays present.

    Raises:
        ConfigError: naming the file, the array and what is wrong with it.
    """
    path = Path(path)
    what = what or str(path)
    regular_file(path, what, max_bytes)
    try:
        with zipfile.ZipFile(path) as zf:
            infos = {i.filename[:-4]: i for i in zf.infolist() if i.filename.endswith(".npy")}
            total = sum(i.file_size for i in infos.values())
            if total > max_array_bytes:
                raise ConfigError(f"{what}: its arrays would take {total} bytes once inflated (at most "
                                  f"{max_array_bytes >> 20} MiB)")
            if spec is None:  # every array, any plain dtype
                spec = {k: ArraySpec("biufcUS") for k in infos}
            missing = [k for k, s in spec.items() if s.required and k not in infos]
            if missing:
                raise ConfigError(f"{what}: no array {missing[0]!r} in it")
            out = {}
            for name, s in spec.items():
                if name not in infos:
                    continue
                out[name] = _read_member(zf, infos[name], s, f"{what}: {name}")
            return out
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, NotImplementedError, struct.error,
            OverflowError) as e:
        raise ConfigError(f"{what}: not a readable .npz file ({type(e).__name__}: {' '.join(str(e).split())})") \
            from None


def _read_member(zf, info, s: ArraySpec, where: str) -> np.ndarray:
    header = _member_header(zf, info)
    if header is None:
        raise ConfigError(f"{where}: not a .npy array")
    shape, fortran, dtype = header
    if dtype.hasobject:
        raise ConfigError(f"{where}: an object array (it would need pickle; never loaded)")
    if dtype.kind not in s.kinds:
        want = "floating-point numbers" if s.kinds == "f" else "an integer" if s.kinds == "iu" else "numbers"
        raise ConfigError(f"{where}: dtype {dtype} (expected {want})")
    if s.ndim is not None and len(shape) != s.ndim:
        raise ConfigError(f"{where}: shape {tuple(shape)} (expected {s.ndim} dimension(s))")
    nbytes = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
    if nbytes > info.file_size:
        raise ConfigError(f"{where}: shape {tuple(shape)} needs {nbytes} bytes, the file holds {info.file_size}")
    with zf.open(info) as f:
        return np.lib.format.read_array(f, allow_pickle=False)


#: The arrays of a ``controller.npz`` written by ``jaxplat run controllers`` / ``robust``
#: (docs/export.md): the compensator as it runs, the delay inside.
CONTROLLER_SPEC = {
    "Ac": ArraySpec("f", 3), "Bc": ArraySpec("f", 3), "Cc": ArraySpec("f", 3), "Dc": ArraySpec("f", 3),
    "tau": ArraySpec("f", 0), "delay_steps_inside": ArraySpec("iu", 0, required=False),
}


def controller_from_arrays(arrs: dict, n_transducers: int, what: str) -> tuple[dict, int]:
    """Check a compensator's arrays (:data:`CONTROLLER_SPEC`) against the platform.

    Args:
        arrs: the arrays read by :func:`read_npz`.
        n_transducers: the platform's sensor/actuator pairs (``p = m``).
        what: how messages name the file.

    Returns:
        ``({"Ac", "Bc", "Cc", "Dc": float64 arrays, "tau": float}, delay_steps_inside)``.

    Raises:
        ConfigError: a shape that is not ``Ac (N, nc, nc)``, ``Bc (N, nc, p)``,
            ``Cc (N, m, nc)``, ``Dc (N, m, p)`` with ``p = m = n_transducers``,
            ``1 <= N <= 64`` and ``nc <= 4096``; ``tau`` outside ``[1e-9, 1]`` s or not finite;
            ``delay_steps_inside`` outside ``0..64``; a non-finite entry.
    """
    Ac, Bc, Cc, Dc = (arrs[k] for k in ("Ac", "Bc", "Cc", "Dc"))
    N, nc = Ac.shape[0], Ac.shape[1]
    p = m = int(n_transducers)
    if not 1 <= N <= MAX_PERIOD_STEPS:
        raise ConfigError(f"{what}: Ac has {N} fast steps per period (expected 1..{MAX_PERIOD_STEPS})")
    if nc > MAX_CONTROLLER_STATES:
        raise ConfigError(f"{what}: Ac has {nc} states (at most {MAX_CONTROLLER_STATES})")
    for name, a, want in (("Ac", Ac, (N, nc, nc)), ("Bc", Bc, (N, nc, p)), ("Cc", Cc, (N, m, nc)),
                          ("Dc", Dc, (N, m, p))):
        if tuple(a.shape) != want:
            raise ConfigError(f"{what}: {name} has shape {tuple(a.shape)}, expected {want} (N = {N} fast steps, "
                              f"{nc} states, {p} sensor/actuator pairs of the run's platform)")
        if not np.all(np.isfinite(a)):
            raise ConfigError(f"{what}: {name} holds non-finite values")
    tau = float(arrs["tau"])
    if not (np.isfinite(tau) and TAU_MIN <= tau <= TAU_MAX):
        raise ConfigError(f"{what}: tau = {tau!r} s (expected a sampling period in [{TAU_MIN:g}, {TAU_MAX:g}] s)")
    inside = arrs.get("delay_steps_inside")
    d = 0 if inside is None else int(inside)
    if not 0 <= d <= MAX_DELAY_STEPS or (d > 0 and d * m > nc):
        raise ConfigError(f"{what}: delay_steps_inside = {d} (expected 0..{MAX_DELAY_STEPS}, each step {m} of "
                          f"the {nc} states)")
    return dict(Ac=np.asarray(Ac, np.float64), Bc=np.asarray(Bc, np.float64), Cc=np.asarray(Cc, np.float64),
                Dc=np.asarray(Dc, np.float64), tau=tau), d
