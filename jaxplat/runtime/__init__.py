"""Process and execution runtime: threads, batching, multi-process runs, provenance.

* :mod:`~jaxplat.runtime.process` -- BLAS threads, progress bar, watchdog (entry-point helpers);
* :mod:`~jaxplat.runtime.xla` -- ``configure()``: the one-thread XLA pool (vmap LAPACK deadlock);
* :mod:`~jaxplat.runtime.batching` -- ``run_batched`` over samples and devices;
* :mod:`~jaxplat.runtime.distributed` -- ``join()`` a multi-process (``jax.distributed``) run;
* :mod:`~jaxplat.runtime.provenance` -- the versions and git revision of a run.

Imports nothing of the numerical core.  ``jaxplat.runtime`` was one module before the
layered packages; its names (:func:`set_blas_threads`, :func:`blas_threads`,
:class:`Progress`, :class:`Watchdog`, :func:`exit_on_hang`) stay importable from here,
loaded from :mod:`~jaxplat.runtime.process` on first use.
"""

from __future__ import annotations

import importlib

_PROCESS = ("set_blas_threads", "blas_threads", "blas_thread_counts", "Progress", "Watchdog", "exit_on_hang")

__all__ = list(_PROCESS)


def __getattr__(name):
    if name in _PROCESS:
        value = getattr(importlib.import_module(f"{__name__}.process"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_PROCESS))
