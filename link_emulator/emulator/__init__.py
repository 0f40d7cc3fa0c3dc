"""The Zenoh link emulator: UDP MAVLink in, Zenoh across, lossy and delayed UDP out.

``LinkEmulator(config, mission).start()`` runs a vehicle-side edge, a base-station edge
or both (see ``docs/link-emulator.md``); ``stats()`` returns the counters and ``stop()``
flushes them.
"""

from .config import EmulatorConfig, Role, UnknownTruth
from .emulator import LinkEmulator

__all__ = ["EmulatorConfig", "LinkEmulator", "Role", "UnknownTruth"]
