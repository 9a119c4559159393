"""``python -m l2world``: the same command line as ``l2world``."""

import sys

from l2world.cli import main

sys.exit(main())
