"""``python -m atvsnet``: the ``atvsnet`` command line."""

import sys

from atvsnet.cli import main

if __name__ == "__main__":
    sys.exit(main())
