"""``python -m bagnold``: the same command line as ``bagnold``."""

import sys

from bagnold.cli import main

if __name__ == "__main__":
    sys.exit(main())
