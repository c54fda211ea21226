"""``python -m jaxplat``: the command line (:mod:`jaxplat.app.cli`)."""

import sys

from jaxplat.app.cli import main

if __name__ == "__main__":
    sys.exit(main())
