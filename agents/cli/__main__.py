"""``python -m agents.cli``: the ``risknav`` command line."""

import sys

from agents.cli import main

sys.exit(main())
