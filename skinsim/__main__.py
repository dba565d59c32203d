"""``python -m skinsim``: the same as the ``skinsim`` command (:mod:`skinsim.cli`)."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
