"""``python -m rtctl`` is the ``rtctl`` command (the same interpreter, no console script needed)."""

import sys

from rtctl.cli import main

sys.exit(main())
