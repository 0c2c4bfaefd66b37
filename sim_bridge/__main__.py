"""``python -m sim_bridge``: same as the ``sim-bridge`` command."""

import sys

from .cli import main

sys.exit(main())
