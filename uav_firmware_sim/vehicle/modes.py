"""Flight modes, reported the PX4 way (MAV_AUTOPILOT_PX4 custom modes).

PX4 encoding: ``custom_mode = main_mode << 16 | sub_mode << 24``. MAVSDK and MAVProxy
decode these names. ``GUIDED`` is an alias of OFFBOARD and ``AUTO`` of MISSION.
"""

from __future__ import annotations

MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 5, 6, 7
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6

# canonical name -> (main, sub)
MODES: dict[str, tuple[int, int]] = {
    "POSCTL": (MAIN_POSCTL, 0),
    "OFFBOARD": (MAIN_OFFBOARD, 0),
    "TAKEOFF": (MAIN_AUTO, SUB_TAKEOFF),
    "LOITER": (MAIN_AUTO, SUB_LOITER),
    "MISSION": (MAIN_AUTO, SUB_MISSION),
    "RTL": (MAIN_AUTO, SUB_RTL),
    "LAND": (MAIN_AUTO, SUB_LAND),
}
ALIASES = {"GUIDED": "OFFBOARD", "AUTO": "MISSION", "HOLD": "LOITER", "ALTCTL": "POSCTL", "MANUAL": "POSCTL",
           "STABILIZED": "POSCTL"}
# main modes accepted over MAVLink but flown as position control
_MAIN_FALLBACK = {MAIN_MANUAL: "POSCTL", MAIN_ALTCTL: "POSCTL", MAIN_STABILIZED: "POSCTL", MAIN_POSCTL: "POSCTL",
                  MAIN_OFFBOARD: "OFFBOARD"}


def canonical(name: str) -> str:
    """Canonical mode name of ``name`` (case-insensitive, aliases resolved); KeyError if unknown."""
    n = name.strip().upper()
    n = ALIASES.get(n, n)
    if n not in MODES:
        raise KeyError(name)
    return n


def custom_mode(name: str) -> int:
    main, sub = MODES[canonical(name)]
    return (main << 16) | (sub << 24)


def from_custom_mode(custom: int) -> str | None:
    """Mode name of a PX4 custom_mode value (from DO_SET_MODE param2/param3 or SET_MODE)."""
    main = (int(custom) >> 16) & 0xFF
    sub = (int(custom) >> 24) & 0xFF
    return from_main_sub(main, sub)


def from_main_sub(main: int, sub: int) -> str | None:
    if main == MAIN_AUTO:
        for name, (m, s) in MODES.items():
            if m == MAIN_AUTO and s == sub:
                return name
        return "LOITER" if sub == SUB_READY else None
    return _MAIN_FALLBACK.get(main)
