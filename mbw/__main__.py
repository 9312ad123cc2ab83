"""``python -m mbw``: see :mod:`mbw.cli`."""

import sys

from mbw.cli import main

if __name__ == "__main__":
    sys.exit(main())
