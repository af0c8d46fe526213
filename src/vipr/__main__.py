import sys

from vipr.orchestration.cli import main

sys.exit(main())
