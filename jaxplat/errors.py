"""Typed errors raised at jaxplat's boundaries.

Both are :class:`ValueError` subclasses, so ``except ValueError`` keeps working.  The
CLI maps exactly these (and ``OSError`` on the user's files) to one line and exit
status 2; any other exception is an internal error (exit 1, ``--debug`` for the
traceback).
"""

from __future__ import annotations

__all__ = ["ConfigError", "DesignError", "SamplingError", "NonFiniteError"]


class ConfigError(ValueError):
    """A bad configuration value, file or command-line argument.

    The message is one line naming the source (file, ``--set`` or the option), the
    dotted key and the bad value.
    """


class DesignError(ValueError):
    """A :class:`jaxplat.design.Design` that is not physically valid (names the leaf and value)."""


class SamplingError(ConfigError):
    """An output-sampling choice (``tau``, ``N``) that cannot work for the plant
    (pathological sampling, ``N`` below the controllability index, ...)."""


class NonFiniteError(ValueError):
    """A result that came out NaN or infinite where a number was expected.

    Raised instead of writing ``NaN``, ``Infinity`` or a silent ``null``; the message
    names the first offending entries (e.g. ``summary.attenuation_db[0] = nan``).
    """
