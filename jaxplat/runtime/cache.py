"""A persistent XLA compilation cache for the command line (a process-wide setting).

Every ``jaxplat`` command compiles the same programs for the same shapes: without a
persistent cache each call pays that again (docs/performance.md, "Start-up").  The CLI
enters :func:`compilation_cache` around a command: JAX then keeps every compiled program
under :func:`cache_dir` and the next process loads it instead of compiling.  Off with
``--no-cache`` or ``JAXPLAT_NO_CACHE=1``; a ``JAX_COMPILATION_CACHE_DIR`` of the user's own
is left alone.

Two runs may share the directory.  JAX (0.10) writes an entry in place, not atomically, and
a process that reads a torn or half-written entry fails to decompress it, warns, and
compiles instead: a shared cache can cost a compilation, never a wrong program.  That one
warning is silenced inside the context.  The directory grows without bound (JAX's eviction
needs the ``filelock`` package); deleting it is always safe.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from pathlib import Path

__all__ = ["DISABLE_ENV", "DIR_ENV", "cache_dir", "cache_disabled", "compilation_cache"]

#: ``JAXPLAT_NO_CACHE=1`` (any value but ``""``, ``0``, ``false``, ``no``) turns the cache off.
DISABLE_ENV = "JAXPLAT_NO_CACHE"
#: ``JAXPLAT_CACHE_DIR`` chooses the directory.
DIR_ENV = "JAXPLAT_CACHE_DIR"


def cache_disabled() -> bool:
    """Whether the environment turns the cache off (:data:`DISABLE_ENV`)."""
    return os.environ.get(DISABLE_ENV, "").strip().lower() not in ("", "0", "false", "no")


def cache_dir() -> Path:
    """The cache directory: :data:`DIR_ENV`, else ``$XDG_CACHE_HOME/jaxplat/xla`` (``~/.cache``
    when unset), one subdirectory per jax and jaxlib version."""
    import jax
    import jaxlib

    base = os.environ.get(DIR_ENV) or os.path.join(os.environ.get("XDG_CACHE_HOME") or
                                                   os.path.join(os.path.expanduser("~"), ".cache"), "jaxplat", "xla")
    return Path(base) / f"jax-{jax.__version__}-jaxlib-{jaxlib.__version__}"


@contextlib.contextmanager
def compilation_cache(enabled: bool = True):
    """Keep compiled programs in :func:`cache_dir` while the context is open (entry points only).

    Does nothing when ``enabled`` is false, the environment disables it, a cache is already
    configured (``JAX_COMPILATION_CACHE_DIR``, ``jax_compilation_cache_dir``), or the directory
    cannot be created (a read-only home: the
    command runs uncached).  Every program is cached (``jax_persistent_cache_min_compile_time_secs
    = 0``: the CLI's many small programs are what a warm start saves).  The previous settings
    come back on exit.
    """
    import jax

    if (not enabled or cache_disabled() or os.environ.get("JAX_COMPILATION_CACHE_DIR")
            or jax.config.jax_compilation_cache_dir):  # a cache of the caller's own (or of a test session)
        yield None
        return
    path = cache_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        yield None
        return
    keys = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
            "jax_persistent_cache_min_entry_size_bytes")
    old = {k: getattr(jax.config, k) for k in keys}
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    try:
        with warnings.catch_warnings():
            # a torn entry (another run writing it): JAX compiles instead (module docstring)
            warnings.filterwarnings("ignore", message="Error reading persistent compilation cache entry")
            yield path
    finally:
        for k, v in old.items():
            jax.config.update(k, v)
