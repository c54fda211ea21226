"""Every exception class of jaxplat, in one module.

The boundary errors (:class:`ConfigError`, :class:`DesignError`, :class:`SamplingError`,
:class:`NonFiniteError`, :class:`UserError`) are what the CLI maps to one line and exit
status 2 (with ``OSError`` on the user's files); any other exception is an internal error
(exit 1, ``--debug`` for the traceback).  The ``ValueError`` subclasses keep
``except ValueError`` working.

The others are raised by the library for a programming error of its caller
(:class:`LyapunovInputError`, :class:`XlaRuntimeError`) or are control flow of the
command line (:class:`Interrupted`).  The modules that raise them re-export them
(``jaxplat.kernels.linalg.LyapunovInputError``, ``jaxplat.runtime.xla.XlaRuntimeError``,
``jaxplat.app.cli.UserError``).
"""

from __future__ import annotations

import signal

__all__ = ["ConfigError", "DesignError", "SamplingError", "NonFiniteError", "UserError", "LyapunovInputError", "RiccatiInputError",
           "XlaRuntimeError", "Interrupted", "RunConflict", "ProcessLost"]


class ConfigError(ValueError):
    """A bad configuration value, file or command-line argument.

    The message is one line naming the source (file, ``--set`` or the option), the
    dotted key and the bad value.
    """


class RunConflict(ConfigError):
    """The commit of a run found ``--out`` changed under the run; nothing there was touched
    (:mod:`jaxplat.app.rundir`)."""


class DesignError(ValueError):
    """A :class:`jaxplat.design.Design` that is not physically valid (names the leaf and value)."""


class SamplingError(ConfigError):
    """A sampling that cannot work for the plant: an output-sampling choice (``tau``, ``N``)
    that is pathological or below the controllability index, or a fast-rate discretisation
    that came out non-finite (:func:`jaxplat.control.loop.sample_fast`).

    A configuration error: the sampling comes from ``[controller]`` (exit status 2).
    """


class NonFiniteError(ValueError):
    """A result that came out NaN or infinite where a number was expected.

    Raised instead of writing ``NaN``, ``Infinity`` or a silent ``null``; the message
    names the first offending entries (e.g. ``summary.attenuation_db[0] = nan``).
    """


class UserError(Exception):
    """An error that is the user's to fix outside the configuration (an unknown export
    format, a multi-process run that cannot join): reported as one line, exit status 2."""


class ProcessLost(UserError):
    """A process of a multi-process run ended before the others could compare with it
    (:func:`jaxplat.runtime.distributed.agree`): the run cannot go on.  The CLI leaves without
    the interpreter's teardown, where JAX's shutdown barrier would wait for the lost process
    and then abort with a C++ stack."""


class LyapunovInputError(ValueError):
    """A Lyapunov solver was given arrays of the wrong shape."""


class RiccatiInputError(ValueError):
    """A Riccati solver (:mod:`jaxplat.control.riccati`) was given arrays of inconsistent shapes."""


class XlaRuntimeError(ValueError):
    """A runtime setting was given a bad value."""


#: The signals that end a run (:mod:`jaxplat.app.interrupts`), with what ``run.json`` records.
SIGNALS = {signal.SIGINT: "SIGINT (Ctrl-C)", signal.SIGTERM: "SIGTERM", signal.SIGHUP: "SIGHUP", signal.SIGQUIT: "SIGQUIT"}


def signal_reason(signum: int) -> str:
    """What ``run.json`` records for signal ``signum``."""
    try:
        return SIGNALS.get(signum) or signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


class Interrupted(BaseException):
    """Raised in the main thread by a signal of :data:`SIGNALS` (a ``BaseException``, like
    ``KeyboardInterrupt``, so that ``except Exception`` does not swallow it); the handlers are
    :mod:`jaxplat.app.interrupts`'."""

    def __init__(self, signum: int):
        super().__init__(signal_reason(signum))
        self.signum = int(signum)

    @property
    def exit_status(self) -> int:
        """``128 + signal``: 130 (SIGINT), 143 (SIGTERM), 129 (SIGHUP), 131 (SIGQUIT)."""
        return 128 + self.signum

    @property
    def reason(self) -> str:
        return signal_reason(self.signum)


