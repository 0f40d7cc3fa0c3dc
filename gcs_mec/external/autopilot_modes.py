"""Custom flight modes of standard autopilots, through pymavlink's mode tables.

The MEC needs only a few *roles* of a vehicle it guides: ``guided`` (flies position
setpoints), ``mission`` (flies an uploaded mission), ``hold``, ``rtl``, ``land``,
``takeoff``. The mode names and numbers are pymavlink's (the tables MAVProxy shows), never
copied here; this module only says which mode plays which role:

- ArduPilot (MAV_AUTOPILOT_ARDUPILOTMEGA): ``custom_mode`` is the mode number of the
  vehicle family, ``mavutil.mode_mapping_bynumber(HEARTBEAT.type)`` (Copter GUIDED 4,
  AUTO 3, ...). MAV_CMD_DO_SET_MODE: param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
  param2 = number.
- PX4 (MAV_AUTOPILOT_PX4): ``custom_mode = main << 16 | sub << 24``; names and (main, sub)
  from ``mavutil.px4_map``, decoded by ``mavutil.interpret_px4_mode`` (OFFBOARD, MISSION,
  LOITER, RTL, LAND, TAKEOFF, ...). MAV_CMD_DO_SET_MODE: param1 = flag, param2 = main,
  param3 = sub.
- MAV_AUTOPILOT_GENERIC: MAVSDK's autopilot server components (ActionServer) report
  GENERIC but decode and report modes the PX4 way, so GENERIC uses the PX4 table.
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink import mavutil

from uav_firmware_sim.dialect import mavlink_module
from uav_firmware_sim.vehicle.modes import px4_custom_mode, px4_mode_name

_mav = mavlink_module()

ROLES = ("guided", "mission", "hold", "rtl", "land", "takeoff")

# which mode of a pymavlink ArduPilot table plays each role (keyed by the table itself)
_ARDU_ROLES = (
    (mavutil.mode_mapping_acm, "copter",
     {"guided": "GUIDED", "mission": "AUTO", "hold": "LOITER", "rtl": "RTL", "land": "LAND", "takeoff": "GUIDED"}),
    (mavutil.mode_mapping_apm, "plane",
     {"guided": "GUIDED", "mission": "AUTO", "hold": "LOITER", "rtl": "RTL", "land": "QLAND", "takeoff": "TAKEOFF"}),
    (mavutil.mode_mapping_rover, "rover",
     {"guided": "GUIDED", "mission": "AUTO", "hold": "HOLD", "rtl": "RTL", "land": "HOLD", "takeoff": "GUIDED"}),
)
_PX4_ROLES = {"guided": "OFFBOARD", "mission": "MISSION", "hold": "LOITER", "rtl": "RTL", "land": "LAND",
              "takeoff": "TAKEOFF"}
_PX4_LIKE = (_mav.MAV_AUTOPILOT_PX4, _mav.MAV_AUTOPILOT_GENERIC)


class ModeError(ValueError):
    """A mode or role this autopilot does not have (carries autopilot and name)."""

    def __init__(self, autopilot: int, name: str, problem: str) -> None:
        self.autopilot = autopilot
        self.name = name
        super().__init__(f"autopilot {autopilot}: mode {name!r}: {problem}")


@dataclass(frozen=True)
class ModeRequest:
    """How to switch one vehicle into a mode: DO_SET_MODE params and SET_MODE's custom_mode."""

    name: str
    base_mode: int
    custom_mode: int  # HEARTBEAT / SET_MODE encoding
    param2: float  # MAV_CMD_DO_SET_MODE param2
    param3: float  # MAV_CMD_DO_SET_MODE param3


def ardupilot_modes(mav_type: int) -> dict[int, str]:
    """pymavlink's ArduPilot number -> name table for HEARTBEAT.type (Copter's if the type is unknown)."""
    return mavutil.mode_mapping_bynumber(mav_type) or mavutil.mode_mapping_acm


def ardupilot_family(mav_type: int) -> str:
    """``copter`` / ``plane`` / ``rover`` (or ``other``: no role table) from HEARTBEAT.type."""
    table = ardupilot_modes(mav_type)
    return next((family for t, family, _ in _ARDU_ROLES if t is table), "other")


def supports(autopilot: int) -> bool:
    """True for autopilots with a custom-mode table (ArduPilot, PX4, generic/MAVSDK)."""
    return autopilot == _mav.MAV_AUTOPILOT_ARDUPILOTMEGA or autopilot in _PX4_LIKE


def mode_request(autopilot: int, name: str, mav_type: int = _mav.MAV_TYPE_QUADROTOR) -> ModeRequest:
    """Request for a mode given by name (``GUIDED``, ``AUTO``, ``OFFBOARD``, ``MISSION``; PX4 also ``AUTO.MISSION``)."""
    n = name.strip().upper()
    flag = _mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if autopilot == _mav.MAV_AUTOPILOT_ARDUPILOTMEGA:
        number = {v: k for k, v in ardupilot_modes(mav_type).items()}.get(n)
        if number is None:
            raise ModeError(autopilot, name, f"not an ArduPilot {ardupilot_family(mav_type)} mode")
        return ModeRequest(n, flag, number, float(number), 0.0)
    if autopilot in _PX4_LIKE:
        n = n.removeprefix("AUTO.")  # QGC-style AUTO.MISSION = pymavlink's MISSION
        if n not in mavutil.px4_map:
            raise ModeError(autopilot, name, "not a PX4 mode")
        _, main, sub = mavutil.px4_map[n]
        return ModeRequest(n, flag, px4_custom_mode(main, sub), float(main), float(sub))
    raise ModeError(autopilot, name, "no custom-mode table for this autopilot")


def role_request(autopilot: int, role: str, mav_type: int = _mav.MAV_TYPE_QUADROTOR) -> ModeRequest:
    """Request for a role (``guided``, ``mission``, ``hold``, ``rtl``, ``land``, ``takeoff``)."""
    if role not in ROLES:
        raise ModeError(autopilot, role, f"unknown role; expected one of {', '.join(ROLES)}")
    if autopilot == _mav.MAV_AUTOPILOT_ARDUPILOTMEGA:
        table = ardupilot_modes(mav_type)
        roles = next((r for t, _, r in _ARDU_ROLES if t is table), None)
        if roles is None:
            raise ModeError(autopilot, role, f"no role table for ArduPilot MAV_TYPE {mav_type}")
        return mode_request(autopilot, roles[role], mav_type)
    if autopilot in _PX4_LIKE:
        return mode_request(autopilot, _PX4_ROLES[role], mav_type)
    raise ModeError(autopilot, role, "no custom-mode table for this autopilot")


def mode_name(autopilot: int, custom_mode: int, mav_type: int = _mav.MAV_TYPE_QUADROTOR) -> str | None:
    """Name of a HEARTBEAT custom_mode (``GUIDED``, ``MISSION``, ``OFFBOARD``), None if unknown."""
    if autopilot == _mav.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ardupilot_modes(mav_type).get(int(custom_mode))
    if autopilot in _PX4_LIKE:
        return px4_mode_name(custom_mode)
    return None


def in_role(autopilot: int, custom_mode: int, role: str, mav_type: int = _mav.MAV_TYPE_QUADROTOR) -> bool:
    """True when a HEARTBEAT's custom_mode is the mode of ``role`` on this autopilot."""
    try:
        want = role_request(autopilot, role, mav_type)
    except ModeError:
        return False
    return mode_name(autopilot, custom_mode, mav_type) == want.name


__all__ = [
    "ROLES", "ModeError", "ModeRequest",
    "ardupilot_family", "ardupilot_modes", "in_role", "mode_name", "mode_request", "role_request", "supports",
]
