"""The MEC's one MAVLink <-> domain conversion: ``from_mavlink`` and the ``to_*`` builders.

Everything above this module (registry, coordinator, mission client) sees frozen
dataclasses in local metres; everything below it (endpoint) sees pymavlink messages
of the generated ``swarm_dt`` dialect. Nothing is hand-packed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from uav_firmware_sim.dialect import LOCATED_NAME, MEC_COMPID, MEC_SYSID, mavlink_module

mav = mavlink_module()

FLAG_CONVERGED = mav.SWARM_STATE_FLAG_CONVERGED
FLAG_TRAPPED = mav.SWARM_STATE_FLAG_TRAPPED
FLAG_ON_DETOUR = mav.SWARM_STATE_FLAG_ON_DETOUR
FLAG_RANDOM_WALK = mav.SWARM_STATE_FLAG_RANDOM_WALK
FLAG_RETRY = mav.SWARM_STATE_FLAG_RETRY


@dataclass(frozen=True)
class StateReport:
    """SWARM_STATE: one uplink (or p2p) transmission of (p_i^t, d_i^t)."""

    sysid: int
    round: int
    x_m: float
    y_m: float
    distance_m: float
    pbest_x_m: float
    pbest_y_m: float
    pbest_distance_m: float
    flags: int
    target: int = MEC_SYSID

    @property
    def retry(self) -> bool:
        return bool(self.flags & FLAG_RETRY)

    @property
    def converged(self) -> bool:
        return bool(self.flags & FLAG_CONVERGED)


@dataclass(frozen=True)
class GbestReport:
    """SWARM_GBEST: the global best of a round (downlink or peer-derived)."""

    sysid: int
    round: int
    x_m: float
    y_m: float
    distance_m: float
    estimate_x_m: float = math.nan
    estimate_y_m: float = math.nan


@dataclass(frozen=True)
class AssistRequest:
    """SWARM_ASSIST_REQUEST: trapped agent asks for a detour."""

    sysid: int
    round: int
    x_m: float
    y_m: float
    candidate_x_m: float
    candidate_y_m: float
    reason: int


@dataclass(frozen=True)
class Heartbeat:
    sysid: int
    compid: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int


@dataclass(frozen=True)
class MissionRequest:
    sysid: int
    seq: int
    mission_type: int


@dataclass(frozen=True)
class MissionAck:
    sysid: int
    result: int
    mission_type: int


@dataclass(frozen=True)
class CommandAck:
    sysid: int
    command: int
    result: int


@dataclass(frozen=True)
class MissionProgress:
    """MISSION_ITEM_REACHED / MISSION_CURRENT from a vehicle flying a detour."""

    sysid: int
    seq: int
    finished: bool


@dataclass(frozen=True)
class LocatedBeacon:
    """NAMED_VALUE_INT ``SW_LOCATED`` = round: the agent has located the leak and stopped uploading."""

    sysid: int
    round: int


# Lockstep round control (docs/sitl.md, "Lockstep"): MEC -> vehicle NAMED_VALUE_INT = round.
RETRY_NAME = "SW_RETRY"  # your upload of this round was dropped: send it again (dt2/rw2)
END_NAME = "SW_END"  # this round's exchange is settled: decide with what arrived
DONE_NAME = "SW_DONE"  # vehicle -> MEC DEBUG_VECT: decided (time_usec = round, x, y = new cell centre, z = moved)


@dataclass(frozen=True)
class RoundDone:
    """DEBUG_VECT ``SW_DONE``: the agent's transition of ``round`` is done (lockstep)."""

    sysid: int
    round: int
    x_m: float
    y_m: float
    moved: bool


@dataclass(frozen=True)
class Other:
    """Any other frame: kept by name for counting and for plug-ins (external vehicles)."""

    sysid: int
    name: str
    msg: Any


def _text(v) -> str:
    return (v.decode("ascii", "replace") if isinstance(v, bytes) else str(v)).rstrip("\x00")


def from_mavlink(msg) -> object:
    """Convert one parsed frame to a domain object (``Other`` for the rest)."""
    sysid = msg.get_srcSystem()
    name = msg.get_type()
    if name == "SWARM_STATE":
        return StateReport(sysid, int(msg.round), float(msg.x), float(msg.y), float(msg.distance),
                           float(msg.pbest_x), float(msg.pbest_y), float(msg.pbest_distance), int(msg.flags),
                           int(msg.target_system))
    if name == "SWARM_GBEST":
        return GbestReport(sysid, int(msg.round), float(msg.x), float(msg.y), float(msg.distance),
                           float(msg.estimate_x), float(msg.estimate_y))
    if name == "SWARM_ASSIST_REQUEST":
        return AssistRequest(sysid, int(msg.round), float(msg.x), float(msg.y),
                             float(msg.candidate_x), float(msg.candidate_y), int(msg.reason))
    if name == "HEARTBEAT":
        return Heartbeat(sysid, msg.get_srcComponent(), msg.type, msg.autopilot, msg.base_mode,
                         msg.custom_mode, msg.system_status)
    if name in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
        return MissionRequest(sysid, int(msg.seq), int(getattr(msg, "mission_type", 0)))
    if name == "MISSION_ACK":
        return MissionAck(sysid, int(msg.type), int(getattr(msg, "mission_type", 0)))
    if name == "COMMAND_ACK":
        return CommandAck(sysid, int(msg.command), int(msg.result))
    if name == "NAMED_VALUE_INT" and _text(msg.name) == LOCATED_NAME:
        return LocatedBeacon(sysid, int(msg.value))
    if name == "DEBUG_VECT" and _text(msg.name) == DONE_NAME:
        return RoundDone(sysid, int(msg.time_usec), float(msg.x), float(msg.y), bool(msg.z > 0.5))
    if name == "MISSION_ITEM_REACHED":
        return MissionProgress(sysid, int(msg.seq), False)
    return Other(sysid, name, msg)


# ---------------------------------------------------------------- to_mavlink builders


def to_gbest(target: int, round_: int, x_m: float, y_m: float, distance_m: float,
             lat_deg: float, lon_deg: float, estimate_m=(math.nan, math.nan)):
    """SWARM_GBEST for one agent."""
    return mav.MAVLink_swarm_gbest_message(
        target, 1, round_ & 0xFFFFFFFF, float(x_m), float(y_m), float(distance_m),
        int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), float(estimate_m[0]), float(estimate_m[1]))


def to_round_tick(sim_time_s: float, wall_time_s: float):
    """SYSTEM_TIME: the MEC's round clock (time_boot_ms = MEC sim time at round start)."""
    return mav.MAVLink_system_time_message(int(wall_time_s * 1e6), int(round(sim_time_s * 1000.0)) & 0xFFFFFFFF)


def to_round_control(name: str, round_: int, count: int = 0):
    """Lockstep control (``RETRY_NAME`` / ``END_NAME``) for ``round_``; p2p END: ``count`` (in
    time_boot_ms) = the peer copies delivered to the agent, so it decides once it holds them all."""
    return mav.MAVLink_named_value_int_message(int(count), name.encode(), int(round_))


def to_heartbeat():
    return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3)


def to_mission_count(target: int, count: int):
    return mav.MAVLink_mission_count_message(target, 1, count, mav.MAV_MISSION_TYPE_MISSION)


def to_mission_item(target: int, seq: int, lat_deg: float, lon_deg: float, rel_alt_m: float, hold_s: float = 0.0):
    """MISSION_ITEM_INT, MAV_CMD_NAV_WAYPOINT in MAV_FRAME_GLOBAL_RELATIVE_ALT_INT."""
    return mav.MAVLink_mission_item_int_message(
        target, 1, seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_WAYPOINT,
        1 if seq == 0 else 0, 1, float(hold_s), 0.0, 0.0, math.nan,
        int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), float(rel_alt_m), mav.MAV_MISSION_TYPE_MISSION)


def to_mission_start(target: int):
    """COMMAND_LONG MAV_CMD_MISSION_START (first item .. last item)."""
    return mav.MAVLink_command_long_message(target, 1, mav.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0)


MISSION_ACCEPTED = mav.MAV_MISSION_ACCEPTED
