"""Telemetry: outgoing message builders (to_mavlink) and per-message stream intervals.

Intervals are wall-clock seconds (what a ground station expects); they are set with
MAV_CMD_SET_MESSAGE_INTERVAL and reported with MESSAGE_INTERVAL.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable

import numpy as np

from . import modes
from missions.geodesy import local_to_geodetic

from .convert import local_to_global, mav, ned_of

if TYPE_CHECKING:  # pragma: no cover
    from .vehicle import SimVehicle

MAX_RATE_HZ = 50.0

# message id -> default interval in wall seconds (0 = not streamed unless requested)
DEFAULT_INTERVALS_S: dict[int, float] = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.25,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.25,
    mav.MAVLINK_MSG_ID_ATTITUDE: 0.25,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mav.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: 2.0,
    mav.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    mav.MAVLINK_MSG_ID_VFR_HUD: 1.0,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    mav.MAVLINK_MSG_ID_DISTANCE_SENSOR: 0.5,
    mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: 0.0,
    mav.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: 0.0,  # LEAK_D is sent once per sim iteration
}

CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mav.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)

_SENSORS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
            | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mav.MAV_SYS_STATUS_SENSOR_GPS
            | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mav.MAV_SYS_STATUS_SENSOR_BATTERY | mav.MAV_SYS_STATUS_PREARM_CHECK)


def _ms(v: "SimVehicle") -> int:
    return int(v.clock.wall_s() * 1000) & 0xFFFFFFFF


def heartbeat(v: "SimVehicle"):
    base = modes.base_mode(v.mode)
    if v.armed:
        base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
    status = mav.MAV_STATE_ACTIVE if v.armed else mav.MAV_STATE_STANDBY
    return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base,
                                         modes.custom_mode(v.mode), status, 3)


def sys_status(v: "SimVehicle"):
    return mav.MAVLink_sys_status_message(_SENSORS, _SENSORS, _SENSORS, 50, 16000, 100, 90, 0, 0, 0, 0, 0, 0)


def _global(v: "SimVehicle"):
    """(lat, lon, alt) of the vehicle, converted again only when its position changed (a
    hovering vehicle reports the same fix; the geodetic conversion is the costliest part of
    a position message)."""
    key = v.position3_m.tolist()
    hit = v.geodetic_cache
    if hit is None or hit[0] != key:
        hit = v.geodetic_cache = (key, local_to_global(v.origin, v.position3_m))
    return hit[1]


_GEODETIC_STREAMS = (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mav.MAVLINK_MSG_ID_GPS_RAW_INT)


def prefill_global(vehicles, wall_s: float) -> None:
    """Fill the geodetic cache of every vehicle whose GLOBAL_POSITION_INT / GPS_RAW_INT is due
    at ``wall_s`` (and whose cache is stale) in one vectorised conversion per origin: the host
    calls it once a tick, before the vehicles' telemetry, instead of one pymap3d call per
    message (~80 us each, about as much as for ten points at once). pymap3d's numpy formulas
    are element-wise, so each point gets the numbers its own call gives."""
    groups: dict[int, list] = {}
    for v in vehicles:
        if wall_s >= v.streams.earliest_s and v.streams.any_due(_GEODETIC_STREAMS, wall_s):
            hit = v.geodetic_cache
            key = v.position3_m.tolist()
            if hit is None or hit[0] != key:
                groups.setdefault(id(v.origin), []).append((v, key))
    for due in groups.values():
        if len(due) < 2:
            continue  # one vehicle: its own call (_global) is as cheap
        pos = np.array([key for _, key in due], dtype=float)
        lat, lon, alt = local_to_geodetic(due[0][0].origin, pos[:, 0], pos[:, 1], pos[:, 2])
        for (v, key), a, b, c in zip(due, lat.tolist(), lon.tolist(), alt.tolist()):
            v.geodetic_cache = (key, (a, b, c))


def global_position_int(v: "SimVehicle"):
    lat, lon, alt = _global(v)
    vn, ve, vd = ned_of(v.velocity3_m_s)
    hdg = int(round(math.degrees(v.yaw_rad) % 360 * 100)) % 36000
    return mav.MAVLink_global_position_int_message(
        _ms(v), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
        int(round(v.position3_m[2] * 1000)), int(vn * 100), int(ve * 100), int(vd * 100), hdg)


def gps_raw_int(v: "SimVehicle"):
    lat, lon, alt = _global(v)
    spd = float(np.hypot(*v.velocity3_m_s[:2]))
    return mav.MAVLink_gps_raw_int_message(int(v.clock.wall_s() * 1e6), mav.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)),
                                           int(round(lon * 1e7)), int(round(alt * 1000)), 80, 120,
                                           int(spd * 100), 65535, 12)


def local_position_ned(v: "SimVehicle"):
    x, y, z = ned_of(v.position3_m)
    vx, vy, vz = ned_of(v.velocity3_m_s)
    return mav.MAVLink_local_position_ned_message(_ms(v), x, y, z, vx, vy, vz)


def attitude(v: "SimVehicle"):
    return mav.MAVLink_attitude_message(_ms(v), 0.0, 0.0, v.yaw_rad, 0.0, 0.0, 0.0)


def extended_sys_state(v: "SimVehicle"):
    return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_UNDEFINED, v.landed_state)


def home_position(v: "SimVehicle"):
    lat, lon, alt = local_to_global(v.origin, v.home_m)
    x, y, z = ned_of(v.home_m)
    return mav.MAVLink_home_position_message(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                                             x, y, z, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(v.clock.wall_s() * 1e6))


def battery_status(v: "SimVehicle"):
    cells = [4000] * 4 + [65535] * 6
    return mav.MAVLink_battery_status_message(0, mav.MAV_BATTERY_FUNCTION_ALL, mav.MAV_BATTERY_TYPE_LIPO, 2500,
                                              cells, 100, -1, -1, 90)


def mission_current(v: "SimVehicle"):
    n = len(v.missions.items)
    return mav.MAVLink_mission_current_message(min(v.mission_seq, max(n - 1, 0)), n, v.mission_state, 0)


def vfr_hud(v: "SimVehicle"):
    spd = float(np.hypot(*v.velocity3_m_s[:2]))
    hdg = int(round(math.degrees(v.yaw_rad))) % 360
    return mav.MAVLink_vfr_hud_message(spd, spd, hdg, 50 if v.armed else 0, float(v.position3_m[2]),
                                       float(v.velocity3_m_s[2]))


def distance_sensor(v: "SimVehicle"):
    rng_m = v.params.get("OBST_RANGE_M", 5.0)
    d_m = v.obstacle_distance_m()
    cur = int(round(min(d_m, rng_m) * 100))
    return mav.MAVLink_distance_sensor_message(_ms(v), 10, int(rng_m * 100), cur, mav.MAV_DISTANCE_SENSOR_LASER, 0,
                                               mav.MAV_SENSOR_ROTATION_NONE, 0)


def autopilot_version(v: "SimVehicle"):
    return mav.MAVLink_autopilot_version_message(CAPABILITIES, (1 << 24) | (15 << 16), 0, 0, 0, [0] * 8, [0] * 8,
                                                 [0] * 8, 0, 0, 0x5357_0000 + v.sysid)


BUILDERS: dict[int, Callable[["SimVehicle"], object]] = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    mav.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    mav.MAVLINK_MSG_ID_ATTITUDE: attitude,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    mav.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    mav.MAVLINK_MSG_ID_MISSION_CURRENT: mission_current,
    mav.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    mav.MAVLINK_MSG_ID_DISTANCE_SENSOR: distance_sensor,
    mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version,
}


class StreamScheduler:
    """Which streamed messages are due; intervals are wall seconds (<= 0: off)."""

    def __init__(self, phase_s: float = 0.0) -> None:
        self.intervals_s = dict(DEFAULT_INTERVALS_S)
        self._next_s = {mid: phase_s for mid in self.intervals_s}
        # no stream is due before this (due() returns at once); callers may test it to skip the call
        self.earliest_s = -math.inf

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: -1 off, 0 default, else microseconds."""
        if msg_id not in BUILDERS:
            return False
        if interval_us < 0:
            self.intervals_s[msg_id] = 0.0
        elif interval_us == 0:
            self.intervals_s[msg_id] = DEFAULT_INTERVALS_S.get(msg_id, 0.0)
        else:
            self.intervals_s[msg_id] = max(float(interval_us) * 1e-6, 1.0 / MAX_RATE_HZ)
        self._next_s[msg_id] = 0.0
        self.earliest_s = -math.inf
        return True

    def send_now(self, msg_id: int) -> None:
        """Make ``msg_id`` due at the next :meth:`due` call (then one interval on from there):
        a HEARTBEAT at once on a mode change, as PX4 and ArduPilot send one."""
        if self.intervals_s.get(msg_id, 0.0) > 0:
            self._next_s[msg_id] = -math.inf
            self.earliest_s = -math.inf

    def interval_us(self, msg_id: int) -> int:
        if msg_id not in BUILDERS:
            return 0
        s = self.intervals_s.get(msg_id, 0.0)
        return -1 if s <= 0 else int(round(s * 1e6))

    def any_due(self, msg_ids, wall_s: float) -> bool:
        """Whether :meth:`due` at ``wall_s`` would return one of ``msg_ids`` (nothing changed)."""
        if wall_s < self.earliest_s:
            return False
        iv, nxt = self.intervals_s, self._next_s
        return any(iv.get(mid, 0.0) > 0 and wall_s >= nxt.get(mid, 0.0) for mid in msg_ids)

    def due(self, wall_s: float) -> list[int]:
        """Streams due at ``wall_s`` (each rescheduled one interval on); called every host tick,
        so the earliest next due time is kept and a tick with nothing due costs one compare."""
        if wall_s < self.earliest_s:
            return []
        out = []
        earliest = math.inf
        for mid, iv in self.intervals_s.items():
            if iv <= 0:
                continue
            nxt = self._next_s.get(mid, 0.0)
            if wall_s >= nxt:
                nxt += iv
                nxt = nxt if nxt > wall_s else wall_s + iv
                self._next_s[mid] = nxt
                out.append(mid)
            earliest = min(earliest, nxt)
        self.earliest_s = earliest
        return out
