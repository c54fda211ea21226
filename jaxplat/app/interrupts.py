"""SIGINT, SIGTERM, SIGHUP and SIGQUIT end a command-line run cleanly (entered by the CLI only).

Two stages, both for the console script and ``python -m jaxplat`` (:mod:`jaxplat.__main__`):

* From the entry point's first instruction, before the command line imports JAX (about
  2 s), :func:`exit_on_signals` makes each signal end the process at once: one line
  (:data:`LINES`) and exit status ``128 + signal``.  Nothing has been written then, and an
  exception raised inside those imports would end in a C++ ``terminate``, a
  ``KeyboardInterrupt`` traceback, or be dropped by a callback (exit 0).
* Inside :func:`signals_end_the_run` each signal raises :class:`Interrupted` in the main
  thread, so that ``jaxplat run`` can record the run as ``interrupted`` in ``run.json`` and
  exit with ``128 + signal`` (130, 143, 129, 131).

A signal that the process inherited as *ignored* (``nohup`` ignores SIGHUP, a background
job of a non-interactive shell ignores SIGINT) stays ignored in both stages.

* A signal is raised until the CLI acknowledges its :class:`Interrupted`
  (:func:`acknowledge`); later ones are recorded and ignored (a second Ctrl-C cannot
  interrupt the writing of ``run.json``).  If the exception is lost (raised inside a
  callback whose exceptions are dropped, such as JAX's garbage-collector callback), a
  watcher thread raises it again (:func:`_redeliver`).
* Inside :func:`deferred` a signal is only recorded; it is raised when the outermost
  :func:`deferred` block ends (or at the next :func:`check`), never inside it.
* Python runs signal handlers in the main thread between bytecodes: while the main
  thread is inside one long XLA call the signal takes effect when that call returns.

After an interrupted run the console script leaves with ``os._exit`` once
``run.json`` is final (:func:`jaxplat.app.cli.main`): ending the interpreter normally while
XLA's threads may still be running work that the interrupted main thread dispatched
crashes the process in its teardown (exit 139, measured: 6 of 9 tries of
``jaxplat run paper`` interrupted 1-17 s after its start).
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import sys
import threading
import time

from ..errors import (  # re-exported: the signals that end a run, their exception
    SIGNALS,
    Interrupted,
)
from ..errors import signal_reason as reason

__all__ = ["Interrupted", "signals_end_the_run", "exit_on_signals", "deferred", "check", "acknowledge",
           "unacknowledged", "received", "bounded_call", "say", "line", "SIGNALS", "LINES", "REDELIVER_S", "reason"]



#: What the command line says after ``jaxplat: `` when a signal ended a command, by :func:`reason`.
LINES = {"SIGINT (Ctrl-C)": "interrupted", "SIGTERM": "terminated (SIGTERM)", "SIGHUP": "hung up (SIGHUP)",
         "SIGQUIT": "quit (SIGQUIT)"}


def line(signum: int) -> str:
    """The one line on stderr for a command that signal ``signum`` ended (with its newline)."""
    why = reason(signum)
    return f"jaxplat: {LINES.get(why, why)}\n"


def _exit_now(signum, frame):  # noqa: ARG001 - signal API
    """End the process: one line, status ``128 + signum``, no interpreter teardown (nothing to save)."""
    try:
        sys.stdout.flush()
    except BaseException:  # noqa: BLE001 - a closed pipe, or a write that the signal interrupted
        pass
    try:
        os.write(2, line(signum).encode())
    except OSError:
        pass
    os._exit(128 + signum)


def exit_on_signals() -> None:
    """Make each signal of :data:`SIGNALS` end the process at once: one line and ``128 + signal``.

    For the console script's entry point only (:func:`jaxplat.__main__.main`), as its first
    instruction: it stays for the life of the process, outside :func:`signals_end_the_run`
    (before it, while the command line is imported, and after it, in the interpreter's
    teardown).  A signal inherited as ignored stays ignored.  Does nothing outside the main
    thread.
    """
    if threading.current_thread() is not threading.main_thread():
        return
    for sig in SIGNALS:
        try:
            if signal.getsignal(sig) is not signal.SIG_IGN:
                signal.signal(sig, _exit_now)
        except (ValueError, OSError):  # pragma: no cover - not the main interpreter
            continue


#: Seconds after which a signal whose :class:`Interrupted` has not reached the CLI is raised again.
REDELIVER_S = 3.0


class _State:
    depth = 0  # nesting of deferred()
    pending = None  # the first signal received
    acked = False  # the CLI caught the Interrupted: later signals are only recorded
    last_raise = 0.0  # time.monotonic() of the last raise


_state = _State()
_FIELDS = ("depth", "pending", "acked", "last_raise")


def _raise():
    _state.last_raise = time.monotonic()
    raise Interrupted(_state.pending)


def _handler(signum, frame):  # noqa: ARG001 - signal API
    if _state.pending is None:
        _state.pending = signum
    if _state.depth or _state.acked:
        return
    _raise()


def check() -> None:
    """Raise the recorded signal now (outside :func:`deferred`, until :func:`acknowledge`)."""
    if _state.pending is not None and not _state.depth and not _state.acked:
        _raise()


def acknowledge() -> None:
    """The caller has caught the :class:`Interrupted` (or ends the run itself): from now on
    signals are only recorded, and nothing is raised again."""
    _state.acked = True


def unacknowledged() -> int | None:
    """A signal received whose :class:`Interrupted` has not been acknowledged, else ``None``
    (the exception may have been swallowed, or turned into another one, by code that Python
    called back from C++ when the handler ran there)."""
    return None if _state.acked else _state.pending


@contextlib.contextmanager
def deferred(raise_after: bool = True):
    """Hold the signals for the duration of the block (module docstring).

    ``raise_after=False``: a signal received inside is only recorded and counts as
    acknowledged (the caller is already ending the run).
    """
    _state.depth += 1
    try:
        yield
    finally:
        _state.depth -= 1
    if raise_after:
        check()
    elif _state.pending is not None:
        acknowledge()


def _redeliver(stop: threading.Event) -> None:
    """Raise a signal again in the main thread while its :class:`Interrupted` has not been
    acknowledged.  The handler runs wherever the main thread is, also inside a callback
    that the interpreter or C++ calls and whose exceptions are printed and dropped: JAX's
    garbage-collector callback (``_xla_gc_callback``) lost 1 of 6 SIGTERMs of
    ``jaxplat run paper`` before this (the run went on to finish ``ok``).  Such a lost
    exception is raised again at the next tick (:func:`_unraisable_hook`), any other after
    :data:`REDELIVER_S` seconds."""
    import _thread

    main_id = threading.main_thread().ident
    while not stop.wait(0.5):
        st = _state
        if (st.pending is not None and not st.acked and not st.depth
                and time.monotonic() - st.last_raise > REDELIVER_S):
            st.last_raise = time.monotonic()
            if hasattr(signal, "pthread_kill"):  # a real signal to the main thread: it also ends a sleep
                signal.pthread_kill(main_id, st.pending)
            else:  # pragma: no cover - not POSIX
                _thread.interrupt_main(st.pending)


def _unraisable_hook(previous):
    """``sys.unraisablehook`` that takes a lost :class:`Interrupted` back (no traceback): it is
    raised again at the watcher's next tick, outside the callback that swallowed it."""

    def hook(unraisable):
        if isinstance(unraisable.exc_value, Interrupted):
            _state.last_raise = float("-inf")
            return
        previous(unraisable)

    return hook


@contextlib.contextmanager
def signals_end_the_run():
    """Install the raising handlers of :data:`SIGNALS` for the block; restore the previous ones after.

    A watcher thread raises again a signal whose :class:`Interrupted` was lost
    (:func:`_redeliver`).  Does nothing outside the main thread (``signal.signal`` works
    only there).  Nested blocks keep the state of the outer one.
    """
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in SIGNALS:
            try:
                old = signal.getsignal(sig)
                if old is signal.SIG_IGN:
                    continue
                signal.signal(sig, _handler)
                previous[sig] = old
            except (ValueError, OSError):  # pragma: no cover - not the main interpreter
                continue
    outer = {k: getattr(_state, k) for k in _FIELDS}
    _state.depth, _state.pending, _state.acked, _state.last_raise = 0, None, False, 0.0
    stop = threading.Event()
    watcher = None
    old_hook = sys.unraisablehook
    if previous:
        sys.unraisablehook = _unraisable_hook(old_hook)
        watcher = threading.Thread(target=_redeliver, args=(stop,), name="jaxplat-signals", daemon=True)
        watcher.start()
    try:
        yield
    finally:
        stop.set()
        sys.unraisablehook = old_hook
        if watcher is not None:
            watcher.join(timeout=2.0)
        for sig, old in previous.items():
            with contextlib.suppress(ValueError, OSError, TypeError):
                signal.signal(sig, old if old is not None else signal.SIG_DFL)
        for k, v in outer.items():
            setattr(_state, k, v)


def received() -> int | None:
    """The first signal received inside :func:`signals_end_the_run` (``None``: none)."""
    return _state.pending


def bounded_call(fn, timeout_s, message: str):
    """``fn()`` in the main thread; past ``timeout_s`` (or on a signal) a watcher thread writes
    one line and ends the process (status 2, or 128 + signal): ``fn`` is a C++ call that
    Python cannot interrupt, and that ends in an abort of its own."""
    if timeout_s is None:
        return fn()
    r, w = os.pipe()
    os.set_blocking(w, False)
    try:
        old_fd = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    except ValueError:  # not the main thread: no signal wake-up, only the timeout
        old_fd = None
    done = threading.Event()

    def watch():
        deadline = time.monotonic() + float(timeout_s)
        while not done.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                say(f"jaxplat: error: {message}\n")
                os._exit(2)
            ready, _, _ = select.select([r], [], [], min(left, 0.5))
            if ready and not done.is_set():
                data = os.read(r, 16)
                sigs = [b for b in data if b in SIGNALS]
                if sigs:
                    say(f"jaxplat: {reason(sigs[0])} while joining the run; nothing was written\n")
                    os._exit(128 + sigs[0])

    t = threading.Thread(target=watch, name="jaxplat-join-watch", daemon=True)
    t.start()
    try:
        return fn()
    finally:
        done.set()
        if old_fd is not None:
            signal.set_wakeup_fd(old_fd)
        t.join(timeout=2.0)
        os.close(r)
        os.close(w)


def say(text: str) -> None:
    """Write ``text`` to stderr, ignoring a closed terminal (SIGHUP) or pipe."""
    try:
        sys.stderr.write(text)
        sys.stderr.flush()
    except (OSError, ValueError):
        pass
