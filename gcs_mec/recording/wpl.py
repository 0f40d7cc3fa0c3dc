"""QGroundControl WPL 110 waypoint files (``detours/<sysid>_<round>.waypoints``), written and
read by pymavlink's ``mavwp.MAVWPLoader`` (the format is never hand-written here).

Item 0 is the home position (frame 0, MAV_FRAME_GLOBAL) as QGC writes it; the detour
waypoints follow in MAV_FRAME_GLOBAL_RELATIVE_ALT (3) with MAV_CMD_NAV_WAYPOINT (16).
"""

from __future__ import annotations

from pathlib import Path

from uav_firmware_sim.dialect import mavlink_module

FRAME_GLOBAL = 0
FRAME_GLOBAL_RELATIVE_ALT = 3
CMD_NAV_WAYPOINT = 16


def _loader():
    mavlink_module()  # MAVLink 2 and the dialect registered before pymavlink's mavwp loads
    from pymavlink import mavwp

    return mavwp.MAVWPLoader()


def _item(mav, seq: int, frame: int, lat: float, lon: float, alt: float, current: int = 0):
    return mav.MAVLink_mission_item_message(0, 0, seq, frame, CMD_NAV_WAYPOINT, current, 1, 0, 0, 0, 0,
                                            float(lat), float(lon), float(alt))


def write_wpl(path: str | Path, home, waypoints) -> Path:
    """``home`` (lat, lon, amsl alt) and waypoints (lat, lon, relative alt) as a WPL 110 file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mav = mavlink_module()
    wp = _loader()
    wp.add(_item(mav, 0, FRAME_GLOBAL, *home, current=1))
    for i, (lat, lon, alt) in enumerate(waypoints, start=1):
        wp.add(_item(mav, i, FRAME_GLOBAL_RELATIVE_ALT, lat, lon, alt))
    wp.save(str(path))
    return path


def read_wpl(path: str | Path) -> list[tuple[int, int, int, float, float, float]]:
    """``(seq, frame, command, lat, lon, alt)`` rows of a WPL file; ValueError if malformed."""
    wp = _loader()
    try:
        wp.load(str(path))
    except Exception as exc:  # mavwp raises on a bad header or a short line
        raise ValueError(f"{path}: not a readable QGC WPL file ({exc})") from None
    return [(int(w.seq), int(w.frame), int(w.command), float(w.x), float(w.y), float(w.z)) for w in wp.wpoints]
