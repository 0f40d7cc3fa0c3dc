"""Custom flight modes of standard autopilots, as data, chosen by HEARTBEAT.autopilot.

The MEC needs only a few *roles* of a vehicle it guides: ``guided`` (flies position
setpoints), ``mission`` (flies an uploaded mission), ``hold``, ``rtl``, ``land``.
Each autopilot names and encodes them differently:

- ArduPilot (MAV_AUTOPILOT_ARDUPILOTMEGA = 3): ``custom_mode`` is the mode number of
  the vehicle family (Copter GUIDED 4, AUTO 3, LOITER 5, RTL 6, LAND 9, ...).
  MAV_CMD_DO_SET_MODE: param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = number.
- PX4 (MAV_AUTOPILOT_PX4 = 12): ``custom_mode = main << 16 | sub << 24``
  (OFFBOARD = main 6; AUTO = main 4 with sub READY 1, TAKEOFF 2, LOITER 3, MISSION 4,
  RTL 5, LAND 6). MAV_CMD_DO_SET_MODE: param1 = flag, param2 = main, param3 = sub.
- MAV_AUTOPILOT_GENERIC (0): MAVSDK's autopilot server components (ActionServer)
  report GENERIC but decode and report modes the PX4 way, so GENERIC uses the PX4 table.
"""

from __future__ import annotations

from dataclasses import dataclass

MAV_AUTOPILOT_GENERIC = 0
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1

ROLES = ("guided", "mission", "hold", "rtl", "land", "takeoff")

# ArduPilot mode numbers per vehicle family (ArduCopter/Plane/Rover mode.h).
ARDUPILOT_COPTER: dict[str, int] = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
    "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14, "AUTOTUNE": 15, "POSHOLD": 16,
    "BRAKE": 17, "THROW": 18, "AVOID_ADSB": 19, "GUIDED_NOGPS": 20, "SMART_RTL": 21,
    "FLOWHOLD": 22, "FOLLOW": 23, "ZIGZAG": 24, "SYSTEMID": 25, "AUTOROTATE": 26, "AUTO_RTL": 27,
}
ARDUPILOT_PLANE: dict[str, int] = {
    "MANUAL": 0, "CIRCLE": 1, "STABILIZE": 2, "TRAINING": 3, "ACRO": 4, "FBWA": 5, "FBWB": 6,
    "CRUISE": 7, "AUTOTUNE": 8, "AUTO": 10, "RTL": 11, "LOITER": 12, "TAKEOFF": 13, "GUIDED": 15,
    "QSTABILIZE": 17, "QHOVER": 18, "QLOITER": 19, "QLAND": 20, "QRTL": 21,
}
ARDUPILOT_ROVER: dict[str, int] = {
    "MANUAL": 0, "ACRO": 1, "STEERING": 3, "HOLD": 4, "LOITER": 5, "FOLLOW": 6, "SIMPLE": 7,
    "AUTO": 10, "RTL": 11, "SMART_RTL": 12, "GUIDED": 15,
}
_ARDU_ROLES = {
    "copter": {"guided": "GUIDED", "mission": "AUTO", "hold": "LOITER", "rtl": "RTL", "land": "LAND", "takeoff": "GUIDED"},
    "plane": {"guided": "GUIDED", "mission": "AUTO", "hold": "LOITER", "rtl": "RTL", "land": "QLAND", "takeoff": "TAKEOFF"},
    "rover": {"guided": "GUIDED", "mission": "AUTO", "hold": "HOLD", "rtl": "RTL", "land": "HOLD", "takeoff": "GUIDED"},
}
_ARDU_TABLES = {"copter": ARDUPILOT_COPTER, "plane": ARDUPILOT_PLANE, "rover": ARDUPILOT_ROVER}

# PX4 (px4_custom_mode.h): main modes and AUTO sub-modes.
PX4_MAIN: dict[str, int] = {
    "MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6, "STABILIZED": 7,
    "RATTITUDE": 8, "SIMPLE": 9, "TERMINATION": 10,
}
PX4_AUTO_SUB: dict[str, int] = {
    "READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6, "FOLLOW_TARGET": 8,
    "PRECLAND": 9, "VTOL_TAKEOFF": 10,
}
_PX4_ROLES = {"guided": ("OFFBOARD", None), "mission": ("AUTO", "MISSION"), "hold": ("AUTO", "LOITER"),
              "rtl": ("AUTO", "RTL"), "land": ("AUTO", "LAND"), "takeoff": ("AUTO", "TAKEOFF")}

# MAV_TYPE values grouped into ArduPilot families
_PLANE_TYPES = {1, 16, 19, 20, 21, 22, 23, 24, 25}  # FIXED_WING, FLAPPING_WING, VTOL_*
_ROVER_TYPES = {10, 11, 12}  # GROUND_ROVER, SURFACE_BOAT, SUBMARINE (Sub has its own table; rare here)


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


def ardupilot_family(mav_type: int) -> str:
    """``copter`` / ``plane`` / ``rover`` from HEARTBEAT.type."""
    if mav_type in _PLANE_TYPES:
        return "plane"
    if mav_type in _ROVER_TYPES:
        return "rover"
    return "copter"


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode of (main, sub): ``main << 16 | sub << 24``."""
    return ((int(main) & 0xFF) << 16) | ((int(sub) & 0xFF) << 24)


def px4_main_sub(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 custom_mode."""
    return (int(custom_mode) >> 16) & 0xFF, (int(custom_mode) >> 24) & 0xFF


_PX4_LIKE = (MAV_AUTOPILOT_PX4, MAV_AUTOPILOT_GENERIC)


def supports(autopilot: int) -> bool:
    """True for autopilots with a custom-mode table (ArduPilot, PX4, generic/MAVSDK)."""
    return autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA or autopilot in _PX4_LIKE


def mode_request(autopilot: int, name: str, mav_type: int = 2) -> ModeRequest:
    """Request for a mode given by name (``GUIDED``, ``AUTO``, ``OFFBOARD``, ``AUTO.MISSION``)."""
    n = name.strip().upper()
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        table = _ARDU_TABLES[ardupilot_family(mav_type)]
        if n not in table:
            raise ModeError(autopilot, name, f"not an ArduPilot {ardupilot_family(mav_type)} mode")
        num = table[n]
        return ModeRequest(n, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, num, float(num), 0.0)
    if autopilot in _PX4_LIKE:
        main_name, _, sub_name = n.partition(".")
        if main_name not in PX4_MAIN:
            raise ModeError(autopilot, name, "not a PX4 main mode")
        sub = 0
        if sub_name:
            if main_name != "AUTO" or sub_name not in PX4_AUTO_SUB:
                raise ModeError(autopilot, name, "not a PX4 AUTO sub-mode")
            sub = PX4_AUTO_SUB[sub_name]
        main = PX4_MAIN[main_name]
        return ModeRequest(n, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4_custom_mode(main, sub), float(main), float(sub))
    raise ModeError(autopilot, name, "no custom-mode table for this autopilot")


def role_request(autopilot: int, role: str, mav_type: int = 2) -> ModeRequest:
    """Request for a role (``guided``, ``mission``, ``hold``, ``rtl``, ``land``, ``takeoff``)."""
    if role not in ROLES:
        raise ModeError(autopilot, role, f"unknown role; expected one of {', '.join(ROLES)}")
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return mode_request(autopilot, _ARDU_ROLES[ardupilot_family(mav_type)][role], mav_type)
    if autopilot in _PX4_LIKE:
        main, sub = _PX4_ROLES[role]
        return mode_request(autopilot, main + (f".{sub}" if sub else ""), mav_type)
    raise ModeError(autopilot, role, "no custom-mode table for this autopilot")


def mode_name(autopilot: int, custom_mode: int, mav_type: int = 2) -> str | None:
    """Name of a HEARTBEAT custom_mode (``GUIDED``, ``AUTO.MISSION``, ``OFFBOARD``), None if unknown."""
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        table = _ARDU_TABLES[ardupilot_family(mav_type)]
        return next((k for k, v in table.items() if v == int(custom_mode)), None)
    if autopilot in _PX4_LIKE:
        main, sub = px4_main_sub(custom_mode)
        main_name = next((k for k, v in PX4_MAIN.items() if v == main), None)
        if main_name == "AUTO":
            sub_name = next((k for k, v in PX4_AUTO_SUB.items() if v == sub), None)
            return f"AUTO.{sub_name}" if sub_name else "AUTO"
        return main_name
    return None


def in_role(autopilot: int, custom_mode: int, role: str, mav_type: int = 2) -> bool:
    """True when a HEARTBEAT's custom_mode is the mode of ``role`` on this autopilot."""
    try:
        want = role_request(autopilot, role, mav_type)
    except ModeError:
        return False
    if autopilot in _PX4_LIKE:
        return px4_main_sub(custom_mode) == px4_main_sub(want.custom_mode)
    return int(custom_mode) == want.custom_mode


__all__ = [
    "ARDUPILOT_COPTER", "ARDUPILOT_PLANE", "ARDUPILOT_ROVER", "MAV_AUTOPILOT_ARDUPILOTMEGA", "MAV_AUTOPILOT_GENERIC",
    "MAV_AUTOPILOT_PX4",
    "PX4_AUTO_SUB", "PX4_MAIN", "ROLES", "ModeError", "ModeRequest", "ardupilot_family", "in_role", "mode_name",
    "mode_request", "px4_custom_mode", "px4_main_sub", "role_request", "supports",
]
