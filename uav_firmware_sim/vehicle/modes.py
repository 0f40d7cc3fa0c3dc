"""Flight modes, reported the PX4 way (MAV_AUTOPILOT_PX4 custom modes), through pymavlink.

PX4 encoding: ``custom_mode = main_mode << 16 | sub_mode << 24``. Names and (main, sub)
are pymavlink's ``mavutil.px4_map``; decoding is ``mavutil.interpret_px4_mode`` (the one
PX4 decoder of the project: the MEC's ``gcs_mec.external.autopilot_modes`` calls
:func:`px4_mode_name` too). MAVSDK and MAVProxy show the same names. This vehicle flies
the modes in :data:`FLOWN`; the aliases map other names (and PX4 main modes it flies as
position control) onto them.
"""

from __future__ import annotations

from pymavlink import mavutil

# the PX4 modes this simulated vehicle flies (pymavlink's px4_map names)
FLOWN = ("POSCTL", "OFFBOARD", "TAKEOFF", "LOITER", "MISSION", "RTL", "LAND")
ALIASES = {"GUIDED": "OFFBOARD", "AUTO": "MISSION", "HOLD": "LOITER", "ALTCTL": "POSCTL", "MANUAL": "POSCTL",
           "STABILIZED": "POSCTL", "READY": "LOITER"}
_AUTO_READY = (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_READY)


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode of (main, sub): ``main << 16 | sub << 24`` (pymavlink decodes, never encodes)."""
    return ((int(main) & 0xFF) << 16) | ((int(sub) & 0xFF) << 24)


def px4_mode_name(custom: int) -> str | None:
    """pymavlink's name of a PX4 custom_mode (``OFFBOARD``, ``MISSION``, ``READY``), None if unknown."""
    custom = int(custom) & 0xFFFFFFFF
    name = mavutil.interpret_px4_mode(0, custom)
    if name != "UNKNOWN":
        return name
    main_sub = ((custom >> 16) & 0xFF, (custom >> 24) & 0xFF)
    return "READY" if main_sub == _AUTO_READY else None  # AUTO.READY: interpret_px4_mode has no name for it


def canonical(name: str) -> str:
    """Canonical mode name of ``name`` (case-insensitive, aliases resolved); KeyError if unknown."""
    n = name.strip().upper()
    n = ALIASES.get(n, n)
    if n not in FLOWN:
        raise KeyError(name)
    return n


def custom_mode(name: str) -> int:
    """HEARTBEAT custom_mode of a flown mode (or alias)."""
    _, main, sub = mavutil.px4_map[canonical(name)]
    return px4_custom_mode(main, sub)


def base_mode(name: str) -> int:
    """HEARTBEAT base_mode flags of a flown mode (pymavlink's px4_map; SAFETY_ARMED is the caller's)."""
    return int(mavutil.px4_map[canonical(name)][0])


def from_custom_mode(custom: int) -> str | None:
    """Flown mode of a PX4 custom_mode value (SET_MODE), None if this vehicle does not fly it."""
    name = px4_mode_name(custom)
    try:
        return canonical(name) if name is not None else None
    except KeyError:
        return None


def from_main_sub(main: int, sub: int) -> str | None:
    """Flown mode of DO_SET_MODE's (param2 main, param3 sub)."""
    return from_custom_mode(px4_custom_mode(main, sub))
