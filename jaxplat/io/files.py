"""Safe file writing shared by every writer of the package.

Every file jaxplat writes goes through :func:`write_text` / :func:`write_bytes` (or
:func:`replace_atomically`): the content goes to a temporary file beside the target
and is moved over it with ``os.replace``, so a crash or a full disk never leaves a
truncated file in place of a good one.
"""

from __future__ import annotations

import numpy as np

from ..errors import NonFiniteError
from .atomic import replace_atomically, write_bytes, write_text  # noqa: F401 - re-exported

__all__ = ["json_safe", "strict_json", "write_text", "write_bytes", "replace_atomically", "as_float", "generator_version"]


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


def strict_json(obj, undefined: dict | None = None, *, name: str = "result"):
    """``obj`` made strict-JSON safe, refusing hidden non-finite values.

    NumPy scalars and arrays become Python numbers and lists.  A non-finite float is
    allowed only under a key path that starts with one of the ``undefined`` prefixes
    (``{prefix: reason}``, e.g. ``{"attenuation_db_full_order": "closed loop unstable"}``);
    it becomes ``null`` and the path is listed with its reason in the returned dict's
    ``"undefined"`` entry (only for a dict ``obj``).  Any other non-finite value raises.

    Raises:
        NonFiniteError: naming the first offending paths and values.
    """
    undefined = dict(undefined or {})
    bad, nulls = [], {}

    def walk(x, path):
        if isinstance(x, dict):
            return {k: walk(v, f"{path}.{k}" if path else str(k)) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [walk(v, f"{path}[{i}]") for i, v in enumerate(x)]
        if isinstance(x, np.ndarray):
            return walk(x.tolist(), path)
        if isinstance(x, (np.floating, np.integer, np.bool_)):
            x = x.item()
        if isinstance(x, float) and not np.isfinite(x):
            reason = next((r for pre, r in undefined.items() if path == pre or path.startswith(pre + ".")
                           or path.startswith(pre + "[")), None)
            if reason is None:
                bad.append(f"{name}.{path} = {x}")
                return None
            nulls[path] = reason
            return None
        return x

    out = walk(obj, "")
    if bad:
        more = f" (and {len(bad) - 3} more)" if len(bad) > 3 else ""
        raise NonFiniteError(f"non-finite result: {', '.join(bad[:3])}{more}")
    if isinstance(out, dict) and nulls:
        out["undefined"] = nulls
    return out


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
