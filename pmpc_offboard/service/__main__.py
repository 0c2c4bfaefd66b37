"""``python -m pmpc_offboard.service``: one flight (``pmpc-offboard fly``'s options and codes)."""

import sys

from pmpc_offboard.commands.fly import service_main

sys.exit(service_main())
