"""Incoming commands: COMMAND_LONG / COMMAND_INT (always answered with COMMAND_ACK),
SET_MODE, PARAM_*, SET_POSITION_TARGET_*, MISSION_SET_CURRENT, TIMESYNC."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

from . import modes
from .convert import RELATIVE_FRAMES, global_to_local_en, mav, target_from_global_int, target_from_local_ned
from .telemetry import BUILDERS

if TYPE_CHECKING:  # pragma: no cover
    from .link import UdpLink
    from .vehicle import SimVehicle

log = logging.getLogger(__name__)

ACCEPTED, DENIED, UNSUPPORTED, FAILED = (mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED,
                                         mav.MAV_RESULT_UNSUPPORTED, mav.MAV_RESULT_FAILED)
TEMP_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
FORCE_MAGIC = 21196


@dataclass(frozen=True)
class Command:
    """COMMAND_LONG and COMMAND_INT as one domain object (x/y in degrees for COMMAND_INT)."""

    command: int
    params: tuple[float, ...]  # param1..param7
    frame: int | None  # None for COMMAND_LONG
    src: tuple[int, int]

    @classmethod
    def from_mavlink(cls, msg) -> "Command":
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.get_type() == "COMMAND_INT":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z)
            return cls(int(msg.command), tuple(float(v) for v in p), int(msg.frame), src)
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        return cls(int(msg.command), tuple(float(v) for v in p), None, src)


def handle(v: "SimVehicle", msg, link: "UdpLink") -> bool:
    """Handle a command-like message; False if it is none of ours."""
    kind = msg.get_type()
    fn = _HANDLERS.get(kind)
    if fn is None:
        return False
    fn(v, msg, link)
    return True


# -- COMMAND_LONG / COMMAND_INT -------------------------------------------------------
def _on_command(v: "SimVehicle", msg, link) -> None:
    cmd = Command.from_mavlink(msg)
    fn = _COMMANDS.get(cmd.command)
    try:
        result = fn(v, cmd, link) if fn is not None else UNSUPPORTED
    except (ValueError, OverflowError) as exc:  # NaN/inf params and the like
        log.info("sys %d: command %d failed: %s", v.sysid, cmd.command, exc)
        result = FAILED
    follow = ()
    if isinstance(result, tuple):  # (result, messages to send after the ACK)
        result, follow = result
    if result == UNSUPPORTED:
        v.counters["cmd_unsupported"] += 1
    link.send(mav.MAVLink_command_ack_message(cmd.command, result, 0, 0, cmd.src[0], cmd.src[1]))
    for m in follow:
        link.send(m)


def _arm(v, c: Command, link):
    if c.params[0] >= 0.5:
        return ACCEPTED if v.arm() else DENIED
    return ACCEPTED if v.disarm(force=int(c.params[1]) == FORCE_MAGIC) else DENIED


def _takeoff_alt(v, p7: float) -> float | None:
    """param7: NaN/0 -> MIS_TAKEOFF_ALT; above the home AMSL -> AMSL (PX4); else relative."""
    if not math.isfinite(p7) or p7 == 0:
        return None
    return p7 - v.origin.alt_m if p7 > v.origin.alt_m else p7


def _takeoff(v, c: Command, link):
    if not v.armed:
        return TEMP_REJECTED
    alt = _takeoff_alt(v, c.params[6])
    if c.frame is not None and c.frame in RELATIVE_FRAMES and math.isfinite(c.params[6]) and c.params[6] > 0:
        alt = c.params[6]
    return ACCEPTED if v.takeoff(alt) else DENIED


def _land(v, c, link):
    return ACCEPTED if v.land() else DENIED


def _rtl(v, c, link):
    return ACCEPTED if v.set_mode("RTL") else DENIED


def _set_mode(v, c: Command, link):
    base = int(c.params[0]) if math.isfinite(c.params[0]) else 0
    if not base & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return UNSUPPORTED
    name = modes.from_main_sub(int(c.params[1]), int(c.params[2]) if math.isfinite(c.params[2]) else 0)
    if name is None:
        return UNSUPPORTED
    return ACCEPTED if v.set_mode(name) else DENIED


def _mission_start(v, c: Command, link):
    if not v.missions.items:
        return DENIED
    first = int(c.params[0]) if math.isfinite(c.params[0]) else 0
    v.mission_seq = first if 0 <= first < len(v.missions.items) else 0
    return ACCEPTED if v.set_mode("MISSION") else DENIED


def _set_interval(v, c: Command, link):
    return ACCEPTED if v.streams.set_interval(int(c.params[0]), c.params[1]) else UNSUPPORTED


def _get_interval(v, c: Command, link):
    mid = int(c.params[0])
    return ACCEPTED, [mav.MAVLink_message_interval_message(mid, v.streams.interval_us(mid))]


def _request_message(v, c: Command, link):
    mid = int(c.params[0])
    if mid == mav.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
        return _get_interval(v, Command(c.command, (c.params[1],) + c.params[1:], c.frame, c.src), link)
    builder = BUILDERS.get(mid)
    if builder is None:
        return UNSUPPORTED
    return ACCEPTED, [builder(v)]


def _capabilities(v, c, link):
    return ACCEPTED, [BUILDERS[mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION](v)]


def _home(v, c, link):
    return ACCEPTED, [BUILDERS[mav.MAVLINK_MSG_ID_HOME_POSITION](v)]


def _set_home(v, c: Command, link):
    if c.params[0] >= 0.5:
        v.home_m = v.position3_m.copy()
        v.home_m[2] = 0.0
        return ACCEPTED
    return UNSUPPORTED


def _reposition(v, c: Command, link):
    lat, lon, alt = c.params[4], c.params[5], c.params[6]
    if not v.airborne:
        return TEMP_REJECTED
    x, y = v.position3_m[0], v.position3_m[1]
    if math.isfinite(lat) and math.isfinite(lon) and not (lat == 0 and lon == 0):
        x, y = global_to_local_en(v.origin, lat, lon)
    up = None
    if math.isfinite(alt):
        rel = c.frame is not None and c.frame in RELATIVE_FRAMES
        up = alt if rel else alt - v.origin.alt_m
    v.mode = "LOITER"
    v.set_position_target_m(x, y, up)
    return ACCEPTED


def _loiter(v, c, link):
    return ACCEPTED if v.set_mode("LOITER") else DENIED


def _change_speed(v, c, link):
    return ACCEPTED  # speed stays at VMAX_M per ITER_S (the paper's motion model)


def _set_mission_current(v, c: Command, link):
    return ACCEPTED if v.set_mission_current(int(c.params[0])) else DENIED


_COMMANDS = {
    mav.MAV_CMD_COMPONENT_ARM_DISARM: _arm,
    mav.MAV_CMD_NAV_TAKEOFF: _takeoff,
    mav.MAV_CMD_NAV_LAND: _land,
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: _rtl,
    mav.MAV_CMD_DO_SET_MODE: _set_mode,
    mav.MAV_CMD_MISSION_START: _mission_start,
    mav.MAV_CMD_SET_MESSAGE_INTERVAL: _set_interval,
    mav.MAV_CMD_GET_MESSAGE_INTERVAL: _get_interval,
    mav.MAV_CMD_REQUEST_MESSAGE: _request_message,
    mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _capabilities,
    mav.MAV_CMD_GET_HOME_POSITION: _home,
    mav.MAV_CMD_DO_SET_HOME: _set_home,
    mav.MAV_CMD_DO_REPOSITION: _reposition,
    mav.MAV_CMD_DO_CHANGE_SPEED: _change_speed,
    mav.MAV_CMD_NAV_LOITER_UNLIM: _loiter,
    mav.MAV_CMD_DO_SET_MISSION_CURRENT: _set_mission_current,
}


# -- other messages ---------------------------------------------------------------------
def _on_set_mode(v, msg, link) -> None:
    if msg.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        name = modes.from_custom_mode(msg.custom_mode)
        if name is not None:
            v.set_mode(name)


def _param_value(v, name: str):
    return mav.MAVLink_param_value_message(name.encode(), v.params[name], mav.MAV_PARAM_TYPE_REAL32, len(v.params),
                                           v.params.index(name))


def _on_param_request_list(v, msg, link) -> None:
    for name in v.params.names():
        link.send(_param_value(v, name))


def _on_param_request_read(v, msg, link) -> None:
    name = v.params.by_index(msg.param_index) if msg.param_index >= 0 else msg.param_id
    if name in v.params:
        link.send(_param_value(v, name))
    else:
        v.counters["param_unknown"] += 1


def _on_param_set(v, msg, link) -> None:
    name = msg.param_id
    if name not in v.params:
        v.counters["param_unknown"] += 1
        return
    v.params.set(name, float(msg.param_value))
    link.send(_param_value(v, name))


def _offboard_ok(v) -> bool:
    if v.mode not in ("OFFBOARD",):
        v.counters["position_target_ignored"] += 1
        return False
    return True


def _on_target_local(v, msg, link) -> None:
    tgt = target_from_local_ned(msg)
    if tgt is not None and _offboard_ok(v):
        v.set_position_target_m(tgt[0], tgt[1], tgt[2])


def _on_target_global(v, msg, link) -> None:
    tgt = target_from_global_int(msg, v.origin)
    if tgt is not None and _offboard_ok(v):
        v.set_position_target_m(tgt[0], tgt[1], tgt[2])


def _on_mission_set_current(v, msg, link) -> None:
    v.set_mission_current(int(msg.seq))


def _on_timesync(v, msg, link) -> None:
    if msg.tc1 == 0:
        link.send(mav.MAVLink_timesync_message(time.monotonic_ns(), msg.ts1))


_HANDLERS = {
    "COMMAND_LONG": _on_command,
    "COMMAND_INT": _on_command,
    "SET_MODE": _on_set_mode,
    "PARAM_REQUEST_LIST": _on_param_request_list,
    "PARAM_REQUEST_READ": _on_param_request_read,
    "PARAM_SET": _on_param_set,
    "SET_POSITION_TARGET_LOCAL_NED": _on_target_local,
    "SET_POSITION_TARGET_GLOBAL_INT": _on_target_global,
    "MISSION_SET_CURRENT": _on_mission_set_current,
    "TIMESYNC": _on_timesync,
}
