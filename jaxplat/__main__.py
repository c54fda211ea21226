"""``python -m jaxplat``: the command line (:mod:`jaxplat.cli`)."""

import sys

from jaxplat.cli import main

if __name__ == "__main__":
    sys.exit(main())
