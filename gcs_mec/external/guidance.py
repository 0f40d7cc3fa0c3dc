"""Guidance for standard vehicles: the MEC runs the agent's PSO step and speaks common.xml.

Pure functions (numpy, any batch shape where it makes sense) and the one place where
this package converts between MAVLink and domain values for external vehicles:

- telemetry -> cell: GLOBAL_POSITION_INT (via :mod:`missions.geodesy`, mission origin)
  or LOCAL_POSITION_NED (only when the vehicle's local origin is the mission origin);
- :func:`external_step`: sync the agent state to the observed cell, take the reading
  (``brain.step.observe``) and call ``brain.step.onboard_transition`` -- never a copy;
- cell -> SET_POSITION_TARGET_GLOBAL_INT / _LOCAL_NED, detours -> MISSION_ITEM_INT
  waypoints in MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, modes -> MAV_CMD_DO_SET_MODE.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from missions import geodesy
from uav_firmware_sim.brain.state import AgentState, BrainParams, StepInputs, StepOutputs
from uav_firmware_sim.brain.step import observe, onboard_transition
from uav_firmware_sim.dialect import LEAK_NAME, mavlink_module

from . import autopilot_modes as am

mav = mavlink_module()

# position only: ignore velocity, acceleration, yaw and yaw rate
TYPE_MASK_POSITION = (mav.POSITION_TARGET_TYPEMASK_VX_IGNORE | mav.POSITION_TARGET_TYPEMASK_VY_IGNORE
                      | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mav.POSITION_TARGET_TYPEMASK_AX_IGNORE
                      | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                      | mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)


@dataclass(frozen=True)
class Fix:
    """One position fix of a vehicle in the mission's local frame (ENU metres)."""

    east_m: float
    north_m: float
    up_m: float  # height above home / the origin's ground
    t_s: float  # receive time (caller's clock)
    amsl_m: float = math.nan  # altitude above mean sea level, when the message has it


# ------------------------------------------------------------------ telemetry -> domain


def fix_from_global_int(origin, lat_e7, lon_e7, relative_alt_mm, t_s: float = math.nan,
                        alt_amsl_mm: float = math.nan) -> Fix:
    """GLOBAL_POSITION_INT fields -> :class:`Fix` around the mission origin."""
    e, n, _ = geodesy.geodetic_to_local(origin, np.asarray(lat_e7) / 1e7, np.asarray(lon_e7) / 1e7, origin.alt_m)
    return Fix(float(e), float(n), float(relative_alt_mm) / 1000.0, t_s, float(alt_amsl_mm) / 1000.0)


def fix_from_local_ned(x_north_m, y_east_m, z_down_m, t_s: float = math.nan) -> Fix:
    """LOCAL_POSITION_NED fields -> :class:`Fix` (x_ned = north, y_ned = east)."""
    return Fix(float(y_east_m), float(x_north_m), -float(z_down_m), t_s)


def fix_from_mavlink(msg, origin, t_s: float, use_local_ned: bool = False) -> Fix | None:
    """A :class:`Fix` from GLOBAL_POSITION_INT (or LOCAL_POSITION_NED if allowed), else None."""
    name = msg.get_type()
    if name == "GLOBAL_POSITION_INT":
        if msg.lat == 0 and msg.lon == 0:
            return None  # no GPS fix yet
        return fix_from_global_int(origin, msg.lat, msg.lon, msg.relative_alt, t_s, msg.alt)
    if name == "LOCAL_POSITION_NED" and use_local_ned:
        return fix_from_local_ned(msg.x, msg.y, msg.z, t_s)
    return None


def leak_reading_m(msg) -> float | None:
    """Distance reading of a NAMED_VALUE_FLOAT ``LEAK_D`` (metres), else None."""
    if msg.get_type() != "NAMED_VALUE_FLOAT":
        return None
    name = msg.name.decode("ascii", "replace") if isinstance(msg.name, (bytes, bytearray)) else str(msg.name)
    if name.rstrip("\x00") != LEAK_NAME:
        return None
    d = float(msg.value)
    return d if math.isfinite(d) and d >= 0 else None


def cells_of(grid, east_m, north_m) -> np.ndarray:
    """Grid cells ``(..., 2)`` of local positions."""
    return grid.cell_of(np.stack([np.asarray(east_m, float), np.asarray(north_m, float)], axis=-1))


# ------------------------------------------------------------------ the PSO step


def external_observe(state: AgentState, observed_cell, d_m, params: BrainParams) -> AgentState:
    """Sync the agent to where the vehicle really is, then take its reading (``brain.step.observe``)."""
    synced = replace(state, pos=np.asarray(observed_cell, dtype=np.int64).copy())
    return observe(synced, d_m, params)


def external_step(state: AgentState, observed_cell, d_m, inputs: StepInputs, rng: np.random.Generator,
                  params: BrainParams) -> tuple[AgentState, StepOutputs]:
    """One Algorithm-1 iteration run by the MEC on a vehicle's behalf.

    The agent's position is what the vehicle reports (``observed_cell``), the reading is
    its LEAK_D; then the very same ``observe`` + ``onboard_transition`` as onboard.
    """
    return onboard_transition(external_observe(state, observed_cell, d_m, params), inputs, rng, params)


# ------------------------------------------------------------------ domain -> setpoints


def setpoint_global(origin, grid, cells, altitude_m):
    """(lat_e7, lon_e7, relative_alt_m) of cell centres (vectorised)."""
    c = grid.center_m(np.asarray(cells))
    lat, lon, _ = geodesy.local_to_geodetic(origin, c[..., 0], c[..., 1], 0.0)
    lat_e7 = np.round(np.asarray(lat) * 1e7).astype(np.int64)
    lon_e7 = np.round(np.asarray(lon) * 1e7).astype(np.int64)
    return lat_e7, lon_e7, np.broadcast_to(np.asarray(altitude_m, float), lat_e7.shape)


def setpoint_local_ned(grid, cells, altitude_m):
    """(x_north_m, y_east_m, z_down_m) of cell centres (vectorised)."""
    c = grid.center_m(np.asarray(cells))
    return c[..., 1], c[..., 0], -np.broadcast_to(np.asarray(altitude_m, float), c.shape[:-1])


def detour_waypoints(origin, grid, cells, altitude_m, autopilot: int) -> list[tuple[float, float, float]]:
    """Mission waypoints (lat_deg, lon_deg, rel_alt_m) for a detour ``(K, 2)`` cells.

    ArduPilot treats mission item 0 as home and never flies it, so a placeholder at
    the first waypoint is prepended for it; PX4 flies item 0.
    """
    lat_e7, lon_e7, alt = setpoint_global(origin, grid, np.asarray(cells).reshape(-1, 2), altitude_m)
    pts = [(int(a) / 1e7, int(b) / 1e7, float(h)) for a, b, h in zip(lat_e7, lon_e7, alt)]
    if autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA and pts:
        pts = [pts[0]] + pts
    return pts


def to_setpoint_global_int(target_system: int, target_component: int, lat_e7: int, lon_e7: int,
                           relative_alt_m: float, time_boot_ms: int = 0):
    """SET_POSITION_TARGET_GLOBAL_INT, position only, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT."""
    return mav.MAVLink_set_position_target_global_int_message(
        time_boot_ms & 0xFFFFFFFF, target_system, target_component, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        TYPE_MASK_POSITION, int(lat_e7), int(lon_e7), float(relative_alt_m), 0, 0, 0, 0, 0, 0, 0, 0)


def to_setpoint_local_ned(target_system: int, target_component: int, x_north_m: float, y_east_m: float,
                          z_down_m: float, time_boot_ms: int = 0):
    """SET_POSITION_TARGET_LOCAL_NED, position only, MAV_FRAME_LOCAL_NED."""
    return mav.MAVLink_set_position_target_local_ned_message(
        time_boot_ms & 0xFFFFFFFF, target_system, target_component, mav.MAV_FRAME_LOCAL_NED, TYPE_MASK_POSITION,
        float(x_north_m), float(y_east_m), float(z_down_m), 0, 0, 0, 0, 0, 0, 0, 0)


def to_command_long(target_system: int, target_component: int, command: int, *params: float, confirmation: int = 0):
    p = [float(v) for v in params] + [0.0] * (7 - len(params))
    return mav.MAVLink_command_long_message(target_system, target_component, command, confirmation & 0xFF, *p[:7])


def to_set_mode(target_system: int, target_component: int, request: am.ModeRequest, confirmation: int = 0):
    """MAV_CMD_DO_SET_MODE for a :class:`~.autopilot_modes.ModeRequest`."""
    return to_command_long(target_system, target_component, mav.MAV_CMD_DO_SET_MODE, request.base_mode,
                           request.param2, request.param3, confirmation=confirmation)


def to_set_mode_legacy(target_system: int, request: am.ModeRequest):
    """Deprecated SET_MODE message (for autopilots that ignore DO_SET_MODE)."""
    return mav.MAVLink_set_mode_message(target_system, request.base_mode, request.custom_mode)


def to_arm(target_system: int, target_component: int, arm: bool = True, confirmation: int = 0):
    return to_command_long(target_system, target_component, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0,
                           confirmation=confirmation)


def takeoff_param7_m(autopilot: int, altitude_m: float, fix: Fix | None) -> float:
    """NAV_TAKEOFF param7: ArduPilot takes metres above home, PX4 (and MAVSDK) AMSL metres."""
    if autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA or fix is None or not math.isfinite(fix.amsl_m):
        return float(altitude_m)
    return float(fix.amsl_m - fix.up_m + altitude_m)


def to_takeoff(target_system: int, target_component: int, altitude_m: float, confirmation: int = 0):
    """MAV_CMD_NAV_TAKEOFF here, to ``altitude_m`` (param7; see :func:`takeoff_param7_m`)."""
    return to_command_long(target_system, target_component, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan,
                           math.nan, math.nan, altitude_m, confirmation=confirmation)


def to_message_interval(target_system: int, target_component: int, msg_id: int, interval_s: float):
    """MAV_CMD_SET_MESSAGE_INTERVAL (microseconds on the wire)."""
    return to_command_long(target_system, target_component, mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id,
                           interval_s * 1e6)


__all__ = [
    "Fix", "LEAK_NAME", "TYPE_MASK_POSITION", "cells_of", "detour_waypoints", "external_observe", "external_step",
    "fix_from_global_int", "fix_from_local_ned", "fix_from_mavlink", "leak_reading_m", "setpoint_global",
    "setpoint_local_ned", "takeoff_param7_m", "to_arm", "to_command_long", "to_message_interval", "to_set_mode",
    "to_set_mode_legacy", "to_setpoint_global_int", "to_setpoint_local_ned", "to_takeoff",
]
