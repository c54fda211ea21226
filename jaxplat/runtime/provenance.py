"""Provenance of a run: package versions, Python, platform, git revision, timestamp."""

from __future__ import annotations

import datetime as _dt
import os
import platform
import re
import subprocess
import sys
from pathlib import Path

__all__ = ["run_metadata"]

_PACKAGES = ("jax", "jaxlib", "numpy", "scipy", "optax", "matplotlib", "jaxplat")


def _git_revision() -> str | None:
    if os.environ.get("JAXPLAT_NO_GIT"):
        return None
    try:
        here = Path(__file__).resolve().parent
        r = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                           timeout=5, check=False)
        rev = r.stdout.strip()
        return rev if r.returncode == 0 and re.fullmatch(r"[0-9a-f]{7,64}", rev) else None
    except (OSError, subprocess.SubprocessError, ValueError):
        return None


def _git_dirty() -> bool | None:
    """True when the package's work tree has uncommitted changes (None: no git or no repository)."""
    if os.environ.get("JAXPLAT_NO_GIT"):
        return None
    try:
        here = Path(__file__).resolve().parent
        r = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "."], cwd=here,
                           capture_output=True, text=True, timeout=5, check=False)
        return bool(r.stdout.strip()) if r.returncode == 0 else None
    except (OSError, subprocess.SubprocessError, ValueError):
        return None


def run_metadata() -> dict:
    """Provenance of a run: package versions, Python, platform, git revision, timestamp.

    The git revision comes from ``git rev-parse HEAD`` in the package directory and
    is ``None`` when git or a repository is not available (or when the environment
    variable ``JAXPLAT_NO_GIT`` is set).
    """
    from importlib import metadata

    versions = {}
    for name in _PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    meta = {
        "timestamp": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "python": sys.version.split()[0],
        "python_implementation": platform.python_implementation(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "packages": versions,
        "git_revision": _git_revision(),
        "git_dirty": _git_dirty(),
        "argv": list(sys.argv),
    }
    try:
        import jax

        meta["jax_backend"] = jax.default_backend()
        meta["jax_devices"] = [str(d) for d in jax.devices()]
        meta["jax_enable_x64"] = bool(jax.config.jax_enable_x64)
    except Exception:  # pragma: no cover - metadata must never fail a run
        pass
    return meta
