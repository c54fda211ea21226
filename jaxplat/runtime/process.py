"""Process-level helpers that entry points (the CLI, the studies, benchmarks) enter.

Nothing in the numerical core uses this module.  Each helper changes process state
only inside a context manager (or for the lifetime of an object the caller owns):

* :func:`blas_threads` -- pin the thread count of every loaded OpenBLAS;
* :class:`Progress` -- the one progress bar of the package (stderr; plain lines and
  no ``\\r``/ANSI codes when the stream is not a terminal);
* :class:`Watchdog` -- reports a phase that runs too long and, only when the caller
  asked for it with ``exit_on_timeout=True`` (the CLI does), dumps every thread's
  traceback and ends the process with status 124: an XLA computation cannot be
  interrupted from Python, so this is the only way out of a hung batched call.

The name is public (``runtime``, not ``_runtime``) because the studies and the
benchmarks, which live outside this module, use it.
"""

from __future__ import annotations

import contextlib
import contextvars
import ctypes
import faulthandler
import logging
import os
import sys
import threading
import time

__all__ = ["set_blas_threads", "blas_threads", "blas_thread_counts", "Progress", "Watchdog", "exit_on_hang"]

_EXIT_ON_HANG = contextvars.ContextVar("jaxplat_exit_on_hang", default=False)


@contextlib.contextmanager
def exit_on_hang(enabled: bool = True):
    """Inside the block, every :class:`Watchdog` created without an explicit
    ``exit_on_timeout`` ends the process (status 124) when a phase passes its
    ``timeout_s``.  Entered by the CLI only; library code never ends the process."""
    token = _EXIT_ON_HANG.set(bool(enabled))
    try:
        yield
    finally:
        _EXIT_ON_HANG.reset(token)

log = logging.getLogger("jaxplat")

_BLAS_SETTERS = ("scipy_openblas_set_num_threads", "scipy_openblas_set_num_threads64_",
                 "openblas_set_num_threads", "openblas_set_num_threads64_")
_BLAS_GETTERS = ("scipy_openblas_get_num_threads", "scipy_openblas_get_num_threads64_",
                 "openblas_get_num_threads", "openblas_get_num_threads64_")


def _openblas_libraries():
    try:
        with open("/proc/self/maps") as f:
            paths = {ln.split()[-1] for ln in f if "/" in ln and "openblas" in ln.rsplit("/", 1)[-1].lower()}
    except OSError:
        return []
    libs = []
    for path in sorted(paths):
        try:
            libs.append((path, ctypes.CDLL(path)))
        except OSError:
            continue
    return libs


def _call_first(lib, names, *args):
    for sym in names:
        fn = getattr(lib, sym, None)
        if fn is not None:
            return sym, fn(*args)
    return None, None


def set_blas_threads(n: int = 1) -> list:
    """Set the thread count of every loaded OpenBLAS (NumPy's and SciPy's) at run time.

    jaxlib's CPU LAPACK kernels (Cholesky, eigh, LU, ...) call SciPy's OpenBLAS.  On a
    small, oversubscribed machine (2 cores shared with other jobs) its worker threads
    stall for ~140 ms per call (measured: a 144 x 144 LU took 0.16 ms with 1 thread and a
    140-ms median with the default) -- a Monte Carlo over many small problems wants 1
    thread.  Equivalent to starting the process with ``OPENBLAS_NUM_THREADS=1``.
    Linux only (finds the libraries in ``/proc/self/maps``); elsewhere returns ``[]``.
    Prefer :func:`blas_threads`, which restores the previous counts.

    Returns:
        The ``library:symbol`` pairs that were called.
    """
    done = []
    for path, lib in _openblas_libraries():
        sym, _ = _call_first(lib, _BLAS_SETTERS, ctypes.c_int(int(n)))
        if sym is not None:
            done.append(f"{os.path.basename(path)}:{sym}")
    return done


def blas_thread_counts() -> dict:
    """``{library file name: threads}`` of every OpenBLAS loaded in this process (Linux;
    read-only; elsewhere ``{}``)."""
    out = {}
    for path, lib in _openblas_libraries():
        sym, count = _call_first(lib, _BLAS_GETTERS)
        if sym is not None:
            out[os.path.basename(path)] = int(count)
    return out


@contextlib.contextmanager
def blas_threads(n: int | None):
    """Pin every loaded OpenBLAS to ``n`` threads inside the block (``None`` or 0: leave it).

    The previous count of each library is restored on exit.
    """
    if not n:
        yield []
        return
    # load the OpenBLAS builds the block will call before pinning them: NumPy's, and SciPy's
    # (which jaxlib's CPU LAPACK kernels call too); one not yet mapped could not be pinned, and
    # the block would run it with its default thread count (another summation order).
    import numpy.linalg  # noqa: F401
    import scipy.linalg  # noqa: F401

    before = []
    for _path, lib in _openblas_libraries():
        _, count = _call_first(lib, _BLAS_GETTERS)
        before.append((lib, count))
    done = set_blas_threads(int(n))
    try:
        yield done
    finally:
        for lib, count in before:
            if count:
                _call_first(lib, _BLAS_SETTERS, ctypes.c_int(int(count)))


class Progress:
    """A one-line progress bar on stderr (no dependency); silent when disabled.

    On a terminal the line is rewritten in place (``\\r``); otherwise (a log file, CI)
    each update is one plain line, at most one per ``min_interval`` seconds, and no
    control characters are written.

    Args:
        total: number of steps.
        label: prefix of the line.
        enabled: ``False`` writes nothing.
        stream: default ``sys.stderr``.
        min_interval: seconds between two updates (the last step is always shown).
    """

    def __init__(self, total: int, label: str, enabled: bool = True, stream=None, min_interval: float = 0.2):
        self.total, self.label, self.enabled = max(int(total), 1), label, bool(enabled)
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.min_interval = float(min_interval) if self.tty else max(float(min_interval), 5.0)
        self.t0 = time.perf_counter()
        self._last = -1e9
        self._open = False

    def update(self, done: int, note: str = "", force: bool = False):
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and done < self.total and now - self._last < self.min_interval:
            return
        self._last = now
        frac = min(done / self.total, 1.0)
        width = 24
        fill = int(round(frac * width))
        el = now - self.t0
        rate = done / el if el > 0 else 0.0
        eta = f"ETA {(self.total - done) / rate:.0f} s" if rate > 0 else "ETA ? s"
        line = (f"{self.label} [{'#' * fill}{'.' * (width - fill)}] {done}/{self.total} "
                f"{el:.1f} s {eta} {note}").rstrip()
        if self.tty:
            self.stream.write("\r" + line + "\033[K")
            self._open = True
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self):
        if self.enabled and self.tty and self._open:
            self.stream.write("\n")
            self.stream.flush()
        self._open = False


class Watchdog:
    """Reports a phase that runs longer than ``warn_s``; optionally ends a hung process.

    Call :meth:`phase` with a name when a phase starts (``None`` when idle) and
    :meth:`close` at the end (or use it as a context manager).  With ``timeout_s`` and
    ``exit_on_timeout=True`` a phase past ``timeout_s`` dumps every thread's traceback
    to stderr and ends the process with status 124 -- only an entry point may ask for
    that (``exit_on_timeout=None`` takes the setting of :func:`exit_on_hang`, off by
    default); without it the timeout is logged as an error and the run goes on.
    """

    def __init__(self, warn_s: float | None, timeout_s: float | None, label: str, *,
                 exit_on_timeout: bool | None = None):
        self.warn_s, self.timeout_s, self.label = warn_s, timeout_s, label
        self.exit_on_timeout = _EXIT_ON_HANG.get() if exit_on_timeout is None else bool(exit_on_timeout)
        self._phase, self._t0, self._warned, self._timed_out = None, None, 0, False
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = None
        if warn_s or timeout_s:
            self._thread = threading.Thread(target=self._run, name="jaxplat-watchdog", daemon=True)
            self._thread.start()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def phase(self, name: str | None):
        with self._lock:
            self._phase, self._t0, self._warned, self._timed_out = name, time.perf_counter(), 0, False

    def _run(self):
        while not self._stop.wait(0.5):
            with self._lock:
                name, t0, warned, timed_out = self._phase, self._t0, self._warned, self._timed_out
            if name is None:
                continue
            el = time.perf_counter() - t0
            if self.timeout_s and el > self.timeout_s and not timed_out:
                if self.exit_on_timeout:
                    sys.stderr.write(f"\njaxplat: {self.label}: {name} exceeded timeout_s={self.timeout_s:g} s; "
                                     "dumping tracebacks and exiting (status 124). A batched XLA computation "
                                     "at 0% CPU is the LAPACK hang of docs/batching.md.\n")
                    sys.stderr.flush()
                    faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
                    os._exit(124)
                log.error("%s: %s exceeded timeout_s=%g s (still waiting; the library never ends the process)",
                          self.label, name, self.timeout_s)
                with self._lock:
                    if self._phase == name:
                        self._timed_out = True
            if self.warn_s and el > self.warn_s * (warned + 1):
                log.warning("%s: %s still running after %.0f s (watchdog; if the CPU is idle this is "
                            "the batched-LAPACK hang of docs/batching.md)", self.label, name, el)
                with self._lock:
                    if self._phase == name:
                        self._warned = warned + 1

    def close(self):
        self._stop.set()
