"""Entry point: ``python -m uav_firmware_sim``."""

import sys

from .cli import main

sys.exit(main())
