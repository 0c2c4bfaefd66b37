"""``python -m pmpc_offboard.service``: one flight (the options of ``pmpc-offboard fly``)."""

import sys

from pmpc_offboard.service.runner import main

sys.exit(main())
