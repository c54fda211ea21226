"""The ``jaxplat`` console script and ``python -m jaxplat``: the command line (:mod:`jaxplat.app.cli`).

:func:`main` installs the signal handling (:func:`jaxplat.app.interrupts.exit_on_signals`)
before it imports the command line, which imports JAX: a signal in those first seconds
ends the process with one line and status ``128 + signal``.
"""

import sys


def main() -> int:
    """Entry point of the console script; returns the exit status of :func:`jaxplat.app.cli.main`."""
    from .app import interrupts

    interrupts.exit_on_signals()
    from .app.cli import main as cli_main

    return cli_main()


if __name__ == "__main__":
    sys.exit(main())
