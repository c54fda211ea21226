"""The studies behind ``jaxplat run NAME``: thin drivers over the library.

Each study module (``paper``, ``optimize``, ``rwa``, ``montecarlo``) exports ``FIELDS``
(the keys of its own configuration section, :mod:`jaxplat.app.studies.fields`) and
``run(cfg, out_dir, quiet=False) -> dict`` (the summary it wrote).  This package's
``__init__`` imports none of them (reading a configuration must not pull in numerical
code); :func:`runner` imports the one asked for.
"""

from __future__ import annotations

import importlib

from ..schema import KINDS

__all__ = ["KINDS", "runner"]


def runner(kind: str):
    """``run`` of the study for experiment ``kind`` (imported on demand)."""
    if kind not in KINDS:
        raise KeyError(f"no study for experiment kind {kind!r} (available: {', '.join(KINDS)})")
    return importlib.import_module(f"{__name__}.{kind}").run
