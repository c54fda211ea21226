"""Safe file writing shared by every writer of the package.

Every file jaxplat writes goes through :func:`write_text` / :func:`write_bytes` (or
:func:`replace_atomically`): the content goes to a temporary file beside the target
and is moved over it with ``os.replace``, so a crash or a full disk never leaves a
truncated file in place of a good one.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["json_safe", "write_text", "write_bytes", "replace_atomically", "as_float", "generator_version"]


def json_safe(obj):
    """A result tree made strict-JSON safe: non-finite floats (an unstable loop's inf RMS)
    become ``None`` and NumPy scalars become Python numbers; dicts, lists and tuples recurse."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


@contextlib.contextmanager
def replace_atomically(path):
    """Yield a temporary path beside ``path``; on success it replaces ``path`` atomically.

    On an exception the temporary file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    if str(path.parent) and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file + ``os.replace``)."""
    path = Path(path)
    with replace_atomically(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    return path


def write_text(path, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return write_bytes(path, text.encode("utf-8"))


def as_float(x) -> float:
    """A scalar array or number as a Python float (float64)."""
    return float(np.asarray(x, dtype=np.float64))


def generator_version() -> str:
    """``jaxplat``'s version string (for the ``generator`` field of exports)."""
    from importlib import metadata

    try:
        return metadata.version("jaxplat")
    except metadata.PackageNotFoundError:  # pragma: no cover - running from a source tree
        return "0+unknown"
