"""Entry point: ``python -m uav_firmware_sim``."""

from missions.cli import exit_now

from .cli import main

exit_now(main())  # os._exit once main closed the host and its files: no numba / Zenoh teardown
