"""``python -m vitrail``: the command line (see :mod:`vitrail.cli`)."""
import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
