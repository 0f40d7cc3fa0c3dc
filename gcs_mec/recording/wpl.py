"""QGroundControl WPL 110 waypoint files (``detours/<sysid>_<round>.waypoints``).

Format: first line ``QGC WPL 110``, then one tab-separated line per item:
``seq current frame command p1 p2 p3 p4 lat lon alt autocontinue``. Item 0 is the home
position (frame 0, MAV_FRAME_GLOBAL) as QGC writes it; the detour waypoints follow in
MAV_FRAME_GLOBAL_RELATIVE_ALT (3) with MAV_CMD_NAV_WAYPOINT (16).
"""

from __future__ import annotations

from pathlib import Path

FRAME_GLOBAL = 0
FRAME_GLOBAL_RELATIVE_ALT = 3
CMD_NAV_WAYPOINT = 16


def format_wpl(home: tuple[float, float, float], waypoints: list[tuple[float, float, float]]) -> str:
    """WPL 110 text: ``home`` (lat, lon, amsl alt) and waypoints (lat, lon, relative alt)."""
    lines = ["QGC WPL 110"]
    lat, lon, alt = home
    lines.append(f"0\t1\t{FRAME_GLOBAL}\t{CMD_NAV_WAYPOINT}\t0\t0\t0\t0\t{lat:.8f}\t{lon:.8f}\t{alt:.3f}\t1")
    for i, (lat, lon, alt) in enumerate(waypoints, start=1):
        lines.append(f"{i}\t0\t{FRAME_GLOBAL_RELATIVE_ALT}\t{CMD_NAV_WAYPOINT}\t0\t0\t0\t0\t{lat:.8f}\t{lon:.8f}\t{alt:.3f}\t1")
    return "\n".join(lines) + "\n"


def write_wpl(path: str | Path, home, waypoints) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(format_wpl(home, waypoints))
    return path


def read_wpl(path: str | Path) -> list[tuple[int, int, int, float, float, float]]:
    """Parse a WPL 110 file into ``(seq, frame, command, lat, lon, alt)`` rows; ValueError if malformed."""
    lines = Path(path).read_text().splitlines()
    if not lines or not lines[0].startswith("QGC WPL 110"):
        raise ValueError(f"{path}: not a QGC WPL 110 file")
    rows = []
    for n, line in enumerate(lines[1:], start=2):
        f = line.split("\t")
        if len(f) != 12:
            raise ValueError(f"{path}:{n}: expected 12 tab-separated fields, got {len(f)}")
        rows.append((int(f[0]), int(f[2]), int(f[3]), float(f[8]), float(f[9]), float(f[10])))
    return rows
