"""The one MAVLink <-> domain conversion place of the vehicle (units in names).

Local frame: ENU metres around the mission's geodetic origin, z up = height above the
home ground (the origin's altitude). NED messages map x_ned = north = y, y_ned = east = x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from missions import geodesy

from ..dialect import mavlink_module

mav = mavlink_module()

NAV_COMMANDS = {mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_NAV_LAND,
                mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, mav.MAV_CMD_NAV_LOITER_UNLIM, mav.MAV_CMD_NAV_LOITER_TIME}
GLOBAL_FRAMES = {mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT}
RELATIVE_FRAMES = {mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                   mav.MAV_FRAME_GLOBAL_TERRAIN_ALT, mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}


class ConversionError(ValueError):
    """An item or target this vehicle cannot fly (unsupported frame, non-finite values)."""


@dataclass(frozen=True)
class MissionItem:
    """A mission item: the wire fields as uploaded (echoed on download) + local metres."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int  # MISSION_ITEM_INT wire value (degE7 or m*1e4)
    y: int
    z: float
    mission_type: int
    local_m: tuple[float, float, float] | None  # (east, north, up); None = no position

    @property
    def is_nav(self) -> bool:
        return self.command in NAV_COMMANDS


def local_to_global(origin, pos_m) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_amsl_m) of a local (east, north, up) point."""
    lat, lon, alt = geodesy.local_to_geodetic(origin, pos_m[0], pos_m[1], pos_m[2])
    return float(lat), float(lon), float(alt)


_EN_CACHE: dict[tuple, tuple[float, float]] = {}
_EN_CACHE_MAX = 1 << 16


def global_to_local_en(origin, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """Local (east, north) of a WGS-84 point at the origin's height. Memoised: the MEC's
    detours reach every vehicle as waypoints on the same cell centres, so a host converts
    the same latitude / longitude again and again (~80 us per pymap3d call)."""
    key = (origin.lat_deg, origin.lon_deg, origin.alt_m, lat_deg, lon_deg)
    hit = _EN_CACHE.get(key)
    if hit is None:
        if len(_EN_CACHE) >= _EN_CACHE_MAX:
            _EN_CACHE.clear()
        e, n, _ = geodesy.geodetic_to_local(origin, lat_deg, lon_deg, origin.alt_m)
        hit = _EN_CACHE[key] = (float(e), float(n))
    return hit


def _local_of(origin, frame: int, x: float, y: float, z: float, is_int: bool) -> tuple[float, float, float] | None:
    """Local ENU of a wire position; x/y are degrees (global) or metres (local)."""
    if frame == mav.MAV_FRAME_MISSION:
        return None
    if frame in GLOBAL_FRAMES | RELATIVE_FRAMES:
        if x == 0 and y == 0:  # "here": PX4/MAVSDK convention for takeoff/land without position
            return (math.nan, math.nan, z if frame in RELATIVE_FRAMES else z - origin.alt_m)
        e, n = global_to_local_en(origin, x, y)
        up = z if frame in RELATIVE_FRAMES else z - origin.alt_m
        return (e, n, up)
    if frame in (mav.MAV_FRAME_LOCAL_ENU,):
        return (x, y, z)
    if frame in (mav.MAV_FRAME_LOCAL_NED,):
        return (y, x, -z)
    raise ConversionError(f"unsupported frame {frame}")


def item_from_mavlink(msg, origin, mission_type: int = 0) -> MissionItem:
    """MISSION_ITEM_INT or legacy MISSION_ITEM -> :class:`MissionItem`."""
    is_int = msg.get_type() == "MISSION_ITEM_INT"
    local_frame = msg.frame in (mav.MAV_FRAME_LOCAL_ENU, mav.MAV_FRAME_LOCAL_NED)
    if is_int:
        xi, yi = int(msg.x), int(msg.y)
        scale = 1e4 if local_frame else 1e7
        xf, yf = xi / scale, yi / scale
    else:
        xf, yf = float(msg.x), float(msg.y)
        if not (math.isfinite(xf) and math.isfinite(yf)):
            raise ConversionError("non-finite position")
        xi, yi = int(round(xf * (1e4 if local_frame else 1e7))), int(round(yf * (1e4 if local_frame else 1e7)))
    z = float(msg.z)
    local = _local_of(origin, msg.frame, xf, yf, z, is_int) if msg.command in NAV_COMMANDS else None
    if local is not None and not math.isfinite(local[2]):
        local = (local[0], local[1], math.nan)
    return MissionItem(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current), int(msg.autocontinue),
                       float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                       xi, yi, z, int(getattr(msg, "mission_type", mission_type)), local)


def item_from_local(seq: int, command: int, pos_m, origin) -> MissionItem:
    """A GLOBAL_RELATIVE_ALT_INT item at local (east, north, up) metres."""
    lat, lon, _ = local_to_global(origin, (pos_m[0], pos_m[1], 0.0))
    return MissionItem(seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command, int(seq == 0), 1, 0.0, 0.0, 0.0,
                       math.nan, int(round(lat * 1e7)), int(round(lon * 1e7)), float(pos_m[2]), 0,
                       (float(pos_m[0]), float(pos_m[1]), float(pos_m[2])))


def item_to_mavlink(item: MissionItem, target_system: int, target_component: int, legacy: bool = False):
    """MissionItem -> MISSION_ITEM_INT (or MISSION_ITEM for a legacy MISSION_REQUEST)."""
    if legacy:
        local_frame = item.frame in (mav.MAV_FRAME_LOCAL_ENU, mav.MAV_FRAME_LOCAL_NED)
        s = 1e4 if local_frame else 1e7
        return mav.MAVLink_mission_item_message(
            target_system, target_component, item.seq, item.frame, item.command, item.current, item.autocontinue,
            item.param1, item.param2, item.param3, item.param4, item.x / s, item.y / s, item.z, item.mission_type)
    return mav.MAVLink_mission_item_int_message(
        target_system, target_component, item.seq, item.frame, item.command, item.current, item.autocontinue,
        item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z, item.mission_type)


_IGNORE_POS = 0b111  # POSITION_TARGET_TYPEMASK_X/Y/Z_IGNORE


def target_from_local_ned(msg) -> tuple[float, float, float | None] | None:
    """SET_POSITION_TARGET_LOCAL_NED -> (east, north, up or None); None if position ignored."""
    if msg.type_mask & 0b11 == 0b11:
        return None
    if msg.coordinate_frame == mav.MAV_FRAME_LOCAL_ENU:
        e, n, up = msg.x, msg.y, msg.z
    else:  # LOCAL_NED (and LOCAL_OFFSET_NED treated as absolute)
        e, n, up = msg.y, msg.x, -msg.z
    up_v = None if msg.type_mask & 0b100 else float(up)
    vals = (float(e), float(n))
    if not all(map(math.isfinite, vals)):
        return None
    return (vals[0], vals[1], up_v if up_v is None or math.isfinite(up_v) else None)


def target_from_global_int(msg, origin) -> tuple[float, float, float | None] | None:
    """SET_POSITION_TARGET_GLOBAL_INT -> (east, north, up or None)."""
    if msg.type_mask & 0b11 == 0b11:
        return None
    e, n = global_to_local_en(origin, msg.lat_int / 1e7, msg.lon_int / 1e7)
    if msg.type_mask & 0b100:
        up = None
    elif msg.coordinate_frame in RELATIVE_FRAMES:
        up = float(msg.alt)
    else:
        up = float(msg.alt) - origin.alt_m
    return (e, n, up)


def ned_of(pos_m: np.ndarray) -> tuple[float, float, float]:
    """Local ENU (east, north, up) -> NED (north, east, down)."""
    return float(pos_m[1]), float(pos_m[0]), -float(pos_m[2])
