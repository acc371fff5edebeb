"""``python -m tdcr_planner.cli``: the same as the ``tdcr-planner`` command."""

import sys

from . import main

sys.exit(main())
