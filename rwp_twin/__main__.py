"""``python -m rwp_twin`` is the ``rwp-twin`` command."""

import sys

from rwp_twin.cli import main

sys.exit(main())
