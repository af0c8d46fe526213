import sys

from vipr.cli import main

sys.exit(main())
