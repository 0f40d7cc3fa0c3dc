"""The onboard application interface (the swarm brain adapter plugs in here).

An app is any object with these methods (all called from the host's loop thread)::

    class VehicleApp(Protocol):
        def on_message(self, vehicle, msg) -> bool: ...    # SWARM_* and unhandled messages; True = consumed
        def on_tick(self, vehicle, now_s: float) -> None: ...  # every host tick, sim seconds
        def on_mission_finished(self, vehicle) -> None: ...  # AUTO mission (e.g. a detour) flown to its end

Optional: ``on_mission_uploaded(vehicle, items)`` after a ground upload completes (items
are :class:`~uav_firmware_sim.vehicle.convert.MissionItem`, local metres in ``local_m``).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable


@runtime_checkable
class VehicleApp(Protocol):
    def on_message(self, vehicle: Any, msg: Any) -> bool: ...

    def on_tick(self, vehicle: Any, now_s: float) -> None: ...

    def on_mission_finished(self, vehicle: Any) -> None: ...


class NullApp:
    """No onboard application: the vehicle is a plain autopilot."""

    def on_message(self, vehicle: Any, msg: Any) -> bool:
        return False

    def on_tick(self, vehicle: Any, now_s: float) -> None:
        return None

    def on_mission_finished(self, vehicle: Any) -> None:
        return None
