"""SimVehicle: a lightweight simulated quadrotor autopilot speaking MAVLink 2 (PX4 flavour).

The vehicle is driven by its host: ``on_readable(link)`` for incoming datagrams and
``tick()`` at the host rate (flight, protocol timeouts, app, telemetry). Kinematics run
in sim time (``clock.now_s()``), telemetry rates in wall time.

App-facing API (see :mod:`.app` and docs/vehicles.md): ``sysid``, ``rng``, ``clock``,
``now_s``, ``mission``, ``params``, ``position_m`` (ENU (2,)), ``position3_m``, ``cell``,
``mode``, ``set_mode(name)``, ``armed``, ``arm()``, ``disarm()``, ``takeoff()``, ``land()``,
``set_position_target_m(x, y)``, ``upload_mission_local(waypoints_m)``, ``send(msg)``,
``send_to(msg, link)``, ``links``, ``leak_d_m``, ``measure_leak_m()``.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from typing import Any

import numpy as np

from ..dialect import LEAK_NAME
from . import commands, kinematics, modes
from .app import NullApp
from .convert import MissionItem, item_from_local, mav
from .link import UdpLink
from .mission_server import MissionServer
from .params import ParamStore, mission_params
from .telemetry import BUILDERS, StreamScheduler, prefill_global

log = logging.getLogger(__name__)

LAND_SPEED_M_S = 1.5
ON_GROUND_M = 0.02
_HOLD_MODES = frozenset(("LOITER", "POSCTL", "OFFBOARD"))  # fly straight to target3_m and stay there
_ON_GROUND, _IN_AIR = mav.MAV_LANDED_STATE_ON_GROUND, mav.MAV_LANDED_STATE_IN_AIR
MISSION_STATE_NO_MISSION, MISSION_STATE_NOT_STARTED, MISSION_STATE_ACTIVE, MISSION_STATE_COMPLETE = 1, 2, 3, 5


class SimVehicle:
    """One simulated vehicle (system id ``sysid``, component 1)."""

    def __init__(self, sysid: int, mission, clock, rng: np.random.Generator, links: dict[str, UdpLink],
                 start_m=(0.0, 0.0), app: Any = None, sensor_rng: np.random.Generator | None = None,
                 gate: Any = None) -> None:
        self.sysid = int(sysid)
        self.compid = mav.MAV_COMP_ID_AUTOPILOT1
        self.mission = mission
        self.grid = mission.grid
        self.origin = mission.config.geodetic_origin
        self.clock = clock
        self.rng = rng
        self.sensor_rng = sensor_rng if sensor_rng is not None else np.random.default_rng(self.sysid)
        self.links = links
        self.gate = gate
        self.app = app if app is not None else NullApp()
        self.params = ParamStore(mission_params(mission.config, self.sysid))
        self.streams = StreamScheduler(phase_s=(self.sysid % 10) * 0.01)
        self.missions = MissionServer(self.sysid, self.origin, self._on_mission_installed,
                                      retries=None if getattr(clock, "lockstep", False) else 5)
        self.counters: Counter[str] = Counter()
        self.position3_m = np.array([float(start_m[0]), float(start_m[1]), 0.0])
        self.velocity3_m_s = np.zeros(3)
        self._still = False  # velocity3_m_s was zeroed by a holding tick (see _fly)
        self._premoved: np.ndarray | None = None  # fly_many's new position for this tick's _move
        self._premoved_reached = False  # and whether it reaches target3_m (fly_many's vectorised test)
        self.geodetic_cache: tuple | None = None  # (position as list, (lat, lon, alt)) of telemetry._global
        self.home_m = self.position3_m.copy()
        self.target3_m = self.position3_m.copy()
        self.yaw_rad = 0.0
        self.armed = False
        self.mode = "LOITER"
        self._announced_mode = self.mode  # the mode of the last HEARTBEAT: a change sends one at once
        self.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
        self.cruise_alt_m = float(self.params["MIS_TAKEOFF_ALT"])
        self.mission_seq = 0
        self.mission_state = MISSION_STATE_NO_MISSION
        self._rtl_phase = 0
        self._hold_until_s: float | None = None
        self._last_now_s = clock.now_s()
        self._next_leak_s = 0.0
        self.leak_broadcast = True  # per-iteration NAMED_VALUE_FLOAT LEAK_D (off for dialect swarm vehicles)
        self.leak_d_m = math.nan
        self._sensing = None

    # -- app-facing properties ----------------------------------------------------------
    @property
    def now_s(self) -> float:
        return self.clock.now_s()

    @property
    def position_m(self) -> np.ndarray:
        return self.position3_m[:2].copy()

    @property
    def altitude_m(self) -> float:
        return float(self.position3_m[2])

    @property
    def cell(self) -> np.ndarray:
        return self.grid.cell_of(self.position3_m[:2])

    @property
    def airborne(self) -> bool:
        return self.position3_m[2] > ON_GROUND_M

    @property
    def speed_m_s(self) -> float:
        return float(self.params["VMAX_M"]) / float(self.params["ITER_S"])

    # -- app-facing actions -------------------------------------------------------------
    def set_mode(self, name: str) -> bool:
        """Switch flight mode (PX4 names or aliases GUIDED/AUTO/HOLD); False if unknown/refused."""
        try:
            new = modes.canonical(name)
        except KeyError:
            return False
        if new == "TAKEOFF":
            return self.takeoff()
        if new == "MISSION" and not self.missions.items:
            return False
        old, self.mode = self.mode, new
        if new in ("LOITER", "POSCTL") or (new == "OFFBOARD" and old != "OFFBOARD"):
            self._hold_here()
        elif new == "RTL":
            self._rtl_phase = 0
        elif new == "MISSION":
            self._start_item(self.mission_seq if self.mission_seq < len(self.missions.items) else 0)
        if old != new:
            log.info("sys %d: mode %s -> %s", self.sysid, old, new)
        return True

    def arm(self) -> bool:
        self.armed = True
        if self.mode == "MISSION" and self.missions.items:
            self._start_item(self.mission_seq)
        return True

    def disarm(self, force: bool = False) -> bool:
        if self.airborne and not force:
            return False
        self.armed = False
        self.velocity3_m_s[:] = 0.0
        return True

    def takeoff(self, altitude_m: float | None = None) -> bool:
        """Climb to ``altitude_m`` (default MIS_TAKEOFF_ALT) over the current position, then hold."""
        if not self.armed:
            return False
        alt = float(self.params["MIS_TAKEOFF_ALT"] if altitude_m is None else altitude_m)
        self.cruise_alt_m = alt
        self.target3_m = np.array([self.position3_m[0], self.position3_m[1], alt])
        self.mode = "TAKEOFF"
        return True

    def land(self) -> bool:
        self.mode = "LAND"
        return True

    def set_position_target_m(self, x_m: float, y_m: float, altitude_m: float | None = None) -> None:
        """Fly straight to local ENU (x_m, y_m) at ``altitude_m`` (default: hold the cruise altitude)."""
        if altitude_m is not None:
            self.cruise_alt_m = float(altitude_m)
        self.target3_m = np.array([float(x_m), float(y_m), self.cruise_alt_m])

    def upload_mission_local(self, waypoints_m, start: bool = True) -> list[MissionItem]:
        """Replace the mission with NAV_WAYPOINTs at local (x, y[, up]) metres; fly it in AUTO if ``start``."""
        pts = np.atleast_2d(np.asarray(waypoints_m, float))
        items = []
        for i, p in enumerate(pts):
            up = float(p[2]) if p.shape[0] > 2 else self.cruise_alt_m
            items.append(item_from_local(i, mav.MAV_CMD_NAV_WAYPOINT, (p[0], p[1], up), self.origin))
        self.missions.install(items)
        if start and items:
            self.mission_seq = 0
            self.set_mode("MISSION")
        return items

    def send(self, msg) -> None:
        """Send to the primary (MEC) link."""
        link = self.links.get("mec") or next(iter(self.links.values()), None)
        if link is not None:
            link.send(msg)

    def send_to(self, msg, link: str | UdpLink) -> None:
        (self.links[link] if isinstance(link, str) else link).send(msg)

    def broadcast(self, msg) -> None:
        for link in self.links.values():
            link.send(msg)

    def measure_leak_m(self) -> float:
        """One LEAK_D reading (brain.sensing.measure_distance_m, the vehicle's sensor RNG)."""
        if self._sensing is None:
            try:
                from ..brain import sensing
            except ImportError:  # brain not installed yet: no leak sensor
                self._sensing = False
                log.warning("uav_firmware_sim.brain.sensing unavailable: no LEAK_D readings")
                return math.nan
            self._sensing = sensing
        if self._sensing is False:
            return math.nan
        d = self._sensing.measure_distance_m(self.cell, self.mission.leak_cell, self.grid.resolution_m,
                                             float(self.params["SENS_NOISE_M"]), self.sensor_rng)
        self.leak_d_m = float(d)
        return self.leak_d_m

    def obstacle_distance_m(self) -> float:
        """Range to the first occupied cell along the heading (<= OBST_RANGE_M)."""
        rng_m = float(self.params["OBST_RANGE_M"])
        step = self.grid.resolution_m / 2.0
        d = np.arange(step, rng_m + 1e-9, step)
        u = np.array([math.sin(self.yaw_rad), math.cos(self.yaw_rad)])
        pts = self.position3_m[:2] + d[:, None] * u
        blocked = ~self.grid.is_free(self.grid.cell_of(pts))
        return float(d[np.argmax(blocked)]) if blocked.any() else rng_m

    # -- host-facing ----------------------------------------------------------------
    def on_readable(self, link: UdpLink, max_datagrams: int | None = None) -> bool:
        """Read ``link`` (up to ``max_datagrams``) and dispatch every accepted message; True
        when datagrams may be left."""
        msgs = link.poll(self.clock.wall_s()) if max_datagrams is None else link.poll(self.clock.wall_s(), max_datagrams)
        for msg in msgs:
            try:
                self.handle(msg, link)
            except Exception:  # a bad message must never kill the host loop
                self.counters["handler_errors"] += 1
                log.exception("sys %d: error handling %s", self.sysid, msg.get_type())
        return not link.drained

    def handle(self, msg, link: UdpLink) -> None:
        tgt = getattr(msg, "target_system", 0)
        if tgt not in (0, self.sysid) or getattr(msg, "target_component", 0) not in (0, self.compid):
            self.counters["rx_not_for_us"] += 1  # another system, or a camera/gimbal/... component of ours
            return
        reply = link.send
        if self.missions.handle(msg, reply, self.clock.wall_s()):
            return
        if commands.handle(self, msg, link):
            return
        if not self.app.on_message(self, msg):
            self.counters["rx_unhandled"] += 1

    def tick(self, wall_s: float | None = None, now_s: float | None = None) -> None:
        """Advance flight, protocol timeouts, the app and telemetry to the clock's now (the host
        reads its clock once per tick for all its vehicles and passes ``wall_s`` / ``now_s``)."""
        if wall_s is None or now_s is None:
            wall_s, now_s = self.clock.wall_s(), self.clock.now_s()
        dt = self.begin_tick(wall_s, now_s)
        self.fly_step(dt, now_s)
        self.end_tick(wall_s, now_s)

    def begin_tick(self, wall_s: float, now_s: float) -> float:
        """First part of :meth:`tick` (protocol timeouts); returns the flight step dt (sim s)."""
        dt = max(0.0, now_s - self._last_now_s)
        self._last_now_s = now_s
        self.missions.tick(wall_s)
        return dt

    def end_tick(self, wall_s: float, now_s: float) -> None:
        """Last part of :meth:`tick`, after the flight step: the app, LEAK_D, telemetry."""
        self.app.on_tick(self, now_s)
        if self.leak_broadcast and now_s >= self._next_leak_s:
            self._next_leak_s = now_s + float(self.params["ITER_S"])
            d = self.measure_leak_m()
            if math.isfinite(d):
                self.broadcast(mav.MAVLink_named_value_float_message(int(wall_s * 1000) & 0xFFFFFFFF,
                                                                     LEAK_NAME.encode(), d))
        if self.mode != self._announced_mode:  # HEARTBEAT on a mode change (the MEC's ready waits for GUIDED)
            self._announced_mode = self.mode
            self.streams.send_now(mav.MAVLINK_MSG_ID_HEARTBEAT)
        if wall_s >= self.streams.earliest_s:  # else nothing is due (StreamScheduler.due's own first test)
            for mid in self.streams.due(wall_s):
                self.broadcast(BUILDERS[mid](self))

    def counters_summary(self) -> dict[str, int]:
        """Vehicle + per-link counters (rx_malformed, rx_unknown_id, rx_flood_dropped, ...)."""
        out = dict(self.counters)
        for name, link in self.links.items():
            for k, v in link.counters.items():
                out[f"{name}.{k}"] = int(v)
        return out

    # -- mission execution ----------------------------------------------------------
    def _on_mission_installed(self, items: list[MissionItem]) -> None:
        self.mission_seq = 0
        self.mission_state = MISSION_STATE_NOT_STARTED if items else MISSION_STATE_NO_MISSION
        if self.mode == "MISSION":
            if items:
                self._start_item(0)
            else:
                self.set_mode("LOITER")
        hook = getattr(self.app, "on_mission_uploaded", None)
        if hook is not None:
            hook(self, items)

    def set_mission_current(self, seq: int) -> bool:
        if not 0 <= seq < len(self.missions.items):
            return False
        self.mission_seq = seq
        if self.mode == "MISSION":
            self._start_item(seq)
        self.broadcast(BUILDERS[mav.MAVLINK_MSG_ID_MISSION_CURRENT](self))
        return True

    def _start_item(self, seq: int) -> None:
        self.mission_seq = seq
        self._hold_until_s = None
        self._rtl_phase = 0
        if self.armed:
            self.mission_state = MISSION_STATE_ACTIVE
        item = self.missions.items[seq] if seq < len(self.missions.items) else None
        if item is None or item.local_m is None:
            return
        x, y, up = item.local_m
        if math.isnan(x) or math.isnan(y):
            x, y = self.position3_m[0], self.position3_m[1]
        if math.isnan(up):
            up = self.cruise_alt_m
        elif item.command != mav.MAV_CMD_NAV_LAND:
            self.cruise_alt_m = up
        if item.command == mav.MAV_CMD_NAV_LAND:
            up = max(self.position3_m[2], self.cruise_alt_m)
        if item.command == mav.MAV_CMD_NAV_TAKEOFF:
            x, y = self.position3_m[0], self.position3_m[1]
        self.target3_m = np.array([x, y, up])

    def _item_done(self) -> None:
        seq = self.mission_seq
        self.broadcast(mav.MAVLink_mission_item_reached_message(seq))
        if seq + 1 < len(self.missions.items):
            self._start_item(seq + 1)
            self.broadcast(BUILDERS[mav.MAVLINK_MSG_ID_MISSION_CURRENT](self))
            return
        self.mission_state = MISSION_STATE_COMPLETE
        self.broadcast(BUILDERS[mav.MAVLINK_MSG_ID_MISSION_CURRENT](self))
        log.info("sys %d: mission finished", self.sysid)
        self.app.on_mission_finished(self)
        if self.mode == "MISSION":
            self.mode = "LOITER"
            self._hold_here()

    def _hold_here(self) -> None:
        z = self.position3_m[2] if self.airborne else 0.0
        self.target3_m = np.array([self.position3_m[0], self.position3_m[1], z])

    # -- flight ---------------------------------------------------------------------
    @property
    def _at_target(self) -> bool:
        return self.position3_m.tolist() == self.target3_m.tolist()

    def cruising(self, dt: float) -> bool:
        """This tick's flight step is a plain straight move to ``target3_m`` (armed; a
        position-hold mode, not there yet, or a MISSION item flown straight to its point):
        :func:`fly_many` can take it with others."""
        if not (dt > 0 and self.armed):
            return False
        if self.mode == "MISSION":
            return self._mission_plain_move()
        return self.mode in _HOLD_MODES and not self._at_target

    def _mission_plain_move(self) -> bool:
        """:meth:`_mission_step` moves by ``_move(self.target3_m, dt)`` this tick."""
        items = self.missions.items
        if self.mission_seq >= len(items) or self.mission_state == MISSION_STATE_COMPLETE:
            return True
        item = items[self.mission_seq]
        return item.is_nav and item.command not in (mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, mav.MAV_CMD_NAV_LAND)

    def fly_step(self, dt: float, now_s: float) -> None:
        """This tick's flight: the mode's step over ``dt`` sim seconds, velocity, yaw, landed state."""
        if dt > 0 and (not self.armed or (self.mode in _HOLD_MODES and self._at_target)):
            self.hold_still()
            return
        self._still = False
        if not dt > 0:  # no sim time passed (lockstep between rounds): the steps below change nothing
            self._update_landed()
            return
        before = self.position3_m.copy()
        if self.armed:
            self._mode_step(dt, now_s)
        self._moved_from(before, self.position3_m - before, dt)
        self._update_landed()

    def hold_still(self, hold_mode: bool = False) -> None:
        """:meth:`fly_step` of a tick that does not move the vehicle (disarmed, or holding at its
        target): the result of the general step without its numpy calls (``kinematics.fly``
        leaves the position in place, the velocity is zero). ``hold_mode``: armed in LOITER,
        POSCTL or OFFBOARD, where :meth:`_update_landed` of a still vehicle is its height test."""
        if not self._still:
            self.velocity3_m_s = np.zeros(3)
            self._still = True
        if hold_mode:
            self.landed_state = _ON_GROUND if self.position3_m[2] <= ON_GROUND_M else _IN_AIR
        else:
            self._update_landed()

    def _moved_from(self, before, step_m, dt: float) -> None:
        self.velocity3_m_s = step_m / dt
        if np.hypot(*self.velocity3_m_s[:2]) > 1e-6:
            self.yaw_rad = float(kinematics.heading_rad(self.velocity3_m_s[:2]))

    def _move(self, target, dt: float, v_z: float | None = None) -> bool:
        if self._premoved is not None and target is self.target3_m and v_z is None:
            self.position3_m, self._premoved = self._premoved, None  # fly_many's step, the same numbers
            return self._premoved_reached  # kinematics.reached of it, computed there for all at once
        else:
            vz = float(self.params["MPC_Z_VEL_MAX"]) if v_z is None else v_z
            self.position3_m = kinematics.fly(self.position3_m, target, dt, self.speed_m_s, vz)
        return bool(kinematics.reached(self.position3_m, target, 1e-3))

    def _descend(self, dt: float) -> None:
        tgt = np.array([self.position3_m[0], self.position3_m[1], 0.0])
        if self._move(tgt, dt, LAND_SPEED_M_S):
            self.position3_m[2] = 0.0
            self.armed = False  # auto-disarm on touchdown (PX4 behaviour)
            log.info("sys %d: landed, disarmed", self.sysid)

    def _mode_step(self, dt: float, now_s: float) -> None:
        m = self.mode
        if m == "TAKEOFF":
            if self._move(self.target3_m, dt):
                self.mode = "LOITER"
        elif m in ("LOITER", "POSCTL", "OFFBOARD"):
            self._move(self.target3_m, dt)
        elif m == "LAND":
            self._descend(dt)
        elif m == "RTL":
            self._rtl_step(dt)
        elif m == "MISSION":
            self._mission_step(dt, now_s)

    def _rtl_step(self, dt: float) -> bool:
        """Climb to the cruise altitude, fly home, land; True once landed."""
        alt = max(self.cruise_alt_m, self.position3_m[2])
        if self._rtl_phase == 0:
            if self._move(np.array([self.position3_m[0], self.position3_m[1], alt]), dt):
                self._rtl_phase = 1
        elif self._rtl_phase == 1:
            if self._move(np.array([self.home_m[0], self.home_m[1], self.position3_m[2]]), dt):
                self._rtl_phase = 2
        else:
            self._descend(dt)
            return not self.armed
        return False

    def _mission_step(self, dt: float, now_s: float) -> None:
        items = self.missions.items
        if self.mission_seq >= len(items) or self.mission_state == MISSION_STATE_COMPLETE:
            self._move(self.target3_m, dt)
            return
        self.mission_state = MISSION_STATE_ACTIVE
        item = items[self.mission_seq]
        cmd = item.command
        if not item.is_nav:
            self._item_done()  # DO_* / CONDITION_* items are acknowledged and skipped
        elif cmd == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            if self._rtl_step(dt):
                self._item_done()
        elif cmd == mav.MAV_CMD_NAV_LAND:
            if self._rtl_phase == 0:
                if self._move(self.target3_m, dt):
                    self._rtl_phase = 2
            else:
                self._descend(dt)
                if not self.armed:
                    self._item_done()
        elif cmd == mav.MAV_CMD_NAV_LOITER_UNLIM:
            self._move(self.target3_m, dt)
        elif self._move(self.target3_m, dt):
            if cmd == mav.MAV_CMD_NAV_LOITER_TIME or (cmd == mav.MAV_CMD_NAV_WAYPOINT and item.param1 > 0):
                if self._hold_until_s is None:
                    self._hold_until_s = now_s + max(item.param1, 0.0)
                if now_s < self._hold_until_s:
                    return
            self._item_done()

    def _update_landed(self) -> None:
        z = self.position3_m[2]
        if z <= ON_GROUND_M:
            self.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
        elif self.mode == "TAKEOFF" or (self.velocity3_m_s[2] > 0.1 and z < 2.0):
            self.landed_state = mav.MAV_LANDED_STATE_TAKEOFF
        elif self.mode == "LAND" or (self.mode in ("RTL", "MISSION") and self.velocity3_m_s[2] < -0.1 and
                                     self._rtl_phase == 2):
            self.landed_state = mav.MAV_LANDED_STATE_LANDING
        else:
            self.landed_state = mav.MAV_LANDED_STATE_IN_AIR


def fly_many(vehicles: list[SimVehicle], dts: list[float], now_s: float) -> None:
    """The flight step of many :meth:`SimVehicle.cruising` vehicles in one ``kinematics.fly``
    call over (m, 3): element by element the same floating-point operations as each one's
    :meth:`SimVehicle.fly_step`, so the same positions, velocities and yaws. A MISSION
    vehicle runs its own mission step, whose ``_move`` takes the precomputed position and
    the precomputed ``kinematics.reached`` test (the same element-wise norm)."""
    pos = np.array([v.position3_m for v in vehicles], dtype=float)
    target = np.array([v.target3_m for v in vehicles], dtype=float)
    dt = np.array(dts, dtype=float)
    values = [v.params._values for v in vehicles]
    v_h = np.array([p["VMAX_M"] / p["ITER_S"] for p in values])  # SimVehicle.speed_m_s
    v_z = np.array([p["MPC_Z_VEL_MAX"] for p in values])
    new = kinematics.fly(pos, target, dt, v_h, v_z)
    vel = (new - pos) / dt[:, None]
    turning = (np.hypot(vel[:, 0], vel[:, 1]) > 1e-6).tolist()
    yaw = kinematics.heading_rad(vel[:, :2]).tolist()
    hit = kinematics.reached(new, target, 1e-3).tolist()
    rows, vels = list(new), list(vel)  # each vehicle's own row (views of this call's fresh arrays)
    for i, v in enumerate(vehicles):
        v._still = False
        row = rows[i]
        if v.mode == "MISSION":
            v._premoved, v._premoved_reached = row, hit[i]
            v._mission_step(dts[i], now_s)
            v._premoved = None
            if v.position3_m is not row:  # the step did not take the straight move (not expected)
                v._moved_from(pos[i], v.position3_m - pos[i], float(dt[i]))
                v._update_landed()
                continue
        else:
            v.position3_m = row
        v.velocity3_m_s = vels[i]
        if turning[i]:
            v.yaw_rad = yaw[i]
        v._update_landed()


def tick_many(vehicles: list[SimVehicle], wall_s: float, now_s: float, on_error) -> None:
    """:meth:`SimVehicle.tick` of many vehicles at one clock reading, the straight moves of all
    cruising ones in one :func:`fly_many`; per vehicle the order of ``tick`` (timeouts, flight,
    app, telemetry). A vehicle whose step raises is passed to ``on_error(vehicle)`` (from an
    ``except`` block) and skipped for the rest of the tick: one vehicle's bug never stops the others."""
    cruising, dts, ok = [], [], []
    for v in vehicles:
        try:
            dt = v.begin_tick(wall_s, now_s)
            if dt > 0 and v.armed and v.mode in _HOLD_MODES:  # cruising() and fly_step() of these, one test
                if v.position3_m.tolist() == v.target3_m.tolist():
                    v.hold_still(True)  # most ticks of a swarm vehicle: holding at its cell
                    ok.append(v)
                else:
                    cruising.append(v)
                    dts.append(dt)
            elif v.cruising(dt):
                cruising.append(v)
                dts.append(dt)
            else:
                v.fly_step(dt, now_s)
                ok.append(v)
        except Exception:
            on_error(v)
    if cruising:
        try:
            fly_many(cruising, dts, now_s)
            ok.extend(cruising)
        except Exception:
            on_error(cruising[0])
    try:
        prefill_global(ok, wall_s)  # this tick's position messages: one geodetic conversion for all
    except Exception:
        log.exception("geodetic prefill failed (each message converts its own)")
    for v in ok:
        try:
            v.end_tick(wall_s, now_s)
        except Exception:
            on_error(v)
