"""``python -m vipr``: the ``vipr`` command."""

import sys

from vipr.orchestration.cli import main

if __name__ == "__main__":
    sys.exit(main())
