"""Per-vehicle guidance of a standard autopilot (no swarm dialect): a sans-IO state machine.

The MEC registry creates one :class:`ExternalAgent` per vehicle whose HEARTBEAT shows no
dialect (it never sent SWARM_STATE). The agent is fed every frame of its vehicle
(``on_message``) and polled (``poll``); it sends through an injected ``send(msg)``.

Phases: ``init`` (wait for heartbeat and position) -> ``takeoff`` (optional: arm, take
off) -> ``engage`` (stream setpoints, switch to the guided role) -> ``guiding`` (one PSO
iteration per arrival + fresh LEAK_D reading) <-> ``detour`` (a mission upload flown in
the mission role) ; ``paused`` when the operator takes over (mode changed by someone else;
the MEC then sends nothing until the vehicle is put back in its guided mode); ``failed``
with a reason. Each iteration's observation is reported as a
:class:`gcs_mec.mec.messages.StateReport`, just like a dialect vehicle's SWARM_STATE.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from gcs_mec.mec import messages as mm
from gcs_mec.mec.mission_client import MissionUploader, UploadOutcome
from gcs_mec.twin.small_fleet import SmallFleetConfig
from uav_firmware_sim.brain.sensing import measure_distance_m
from uav_firmware_sim.brain.state import BrainParams, StepInputs, init_agents
from uav_firmware_sim.brain.step import onboard_transition

from . import autopilot_modes as am
from . import guidance as g

log = logging.getLogger(__name__)

GbestSource = Callable[[mm.StateReport], tuple[np.ndarray, float, bool]]
SmallFleetHook = Callable[[mm.StateReport, np.ndarray, bool], object]  # -> external.small_fleet.Move | None
PHASES = ("init", "takeoff", "engage", "guiding", "detour", "paused", "failed")
_ACK_OK = (g.mav.MAV_RESULT_ACCEPTED, g.mav.MAV_RESULT_IN_PROGRESS)
GUIDING_PHASES = ("takeoff", "engage", "guiding", "detour")  # the MEC flies the vehicle


@dataclass(frozen=True)
class GuidanceConfig:
    """How the MEC guides external vehicles (wall-clock seconds)."""

    obstacle_twin: bool = True  # DT modes: trapped agents get detour missions
    altitude_m: float = 10.0
    setpoint_rate_hz: float = 4.0  # PX4 offboard needs > 2 Hz
    position_interval_s: float = 0.1  # GLOBAL_POSITION_INT rate requested with SET_MESSAGE_INTERVAL
    arrive_tol_m: float | None = None  # default: 0.75 x grid resolution
    iteration_timeout_s: float = 20.0
    command_retry_s: float = 1.0
    mode_tries: int = 8
    override_grace_s: float = 3.0
    auto_takeoff: bool = True
    virtual_sensor: bool = False  # SITL only: synthesise LEAK_D from the mission's leak
    setpoint_frame: str = "global"  # "global" (GLOBAL_INT, any autopilot) or "local_ned"
    use_local_ned: bool = False  # trust LOCAL_POSITION_NED (only if its origin is the mission origin)
    small_fleet: SmallFleetConfig | None = None  # fewer vehicles than PSO needs: fly to the estimate (None: off)


@dataclass(frozen=True)
class AgentStatus:
    """Per-vehicle outcome/status (JSON-ready via ``__dict__``)."""

    sysid: int
    autopilot: int
    phase: str
    reason: str
    iterations: int
    detours_uploaded: int
    detours_failed: int
    mode: str | None


class ExternalAgent:
    """The MEC's stand-in brain + guidance for one standard vehicle."""

    def __init__(self, sysid: int, mission, params: BrainParams, rng: np.random.Generator,
                 send: Callable[[object], None], now: Callable[[], float], config: GuidanceConfig = GuidanceConfig(),
                 planner=None, gbest_source: GbestSource | None = None, compid: int = 1,
                 on_detour: Callable[[int, int, list], None] | None = None,
                 small_fleet: SmallFleetHook | None = None) -> None:
        self.sysid, self.compid = int(sysid), int(compid)
        self.mission = mission
        self.origin = mission.config.geodetic_origin
        self.grid = mission.grid
        self.params = params
        self.rng = rng
        self.send = send
        self.now = now
        self.cfg = config
        self.planner = planner
        self.gbest_source = gbest_source
        self.on_detour = on_detour  # (sysid, round, [(lat_deg, lon_deg, rel_alt_m)]) e.g. a WPL writer
        self.small_fleet = small_fleet  # (report, cell, located) -> Move | None (gcs_mec.external.small_fleet)
        self.tol_m = config.arrive_tol_m if config.arrive_tol_m is not None else 0.75 * self.grid.resolution_m
        self.phase = "init"
        self.reason = ""
        self.autopilot: int | None = None
        self.mav_type = g.mav.MAV_TYPE_QUADROTOR
        self.custom_mode = 0
        self.armed = False
        self.fix: g.Fix | None = None
        self.leak: tuple[float, float] | None = None  # (t_s, d_m)
        self.state = None
        self.target_cell: np.ndarray | None = None
        self.round = 0
        self.detours_uploaded = self.detours_failed = 0
        self.uploader = MissionUploader(lambda _sysid, msg: self.send(msg), now)
        self._gbest = (np.zeros(2, np.int64), math.inf, False)
        self._next_cmd_s = 0.0
        self._tries = 0
        self._next_sp_s = 0.0
        self._target_s = 0.0
        self._arrived_s: float | None = None
        self._requested_s = -math.inf  # last time we asked for a mode change
        self._detour_end_s = -math.inf  # when our last detour ended (the vehicle may still report its mission mode)
        self._hb_s = -math.inf  # when the last HEARTBEAT (mode) arrived
        self._detour_last_seq = -1
        self._detour_goal: np.ndarray | None = None
        self._streams_requested = False

    # ------------------------------------------------------------------ inputs
    def on_message(self, msg) -> None:
        """Feed one accepted frame from this vehicle."""
        now = self.now()
        name = msg.get_type()
        if name == "HEARTBEAT":
            if msg.get_srcComponent() != self.compid:
                return
            self.autopilot, self.mav_type = int(msg.autopilot), int(msg.type)
            self.custom_mode = int(msg.custom_mode)
            self._hb_s = now
            self.armed = bool(msg.base_mode & g.mav.MAV_MODE_FLAG_SAFETY_ARMED)
            return
        fix = g.fix_from_mavlink(msg, self.origin, now, self.cfg.use_local_ned)
        if fix is not None:
            self.fix = fix
            return
        d = g.leak_reading_m(msg)
        if d is not None:
            self.leak = (now, d)
            return
        dom = mm.from_mavlink(msg)
        if isinstance(dom, mm.MissionRequest):
            self.uploader.on_request(dom)
        elif isinstance(dom, mm.MissionAck):
            outcome = self.uploader.on_ack(dom)
            if outcome is not None:
                self._on_upload(outcome)
        elif isinstance(dom, mm.MissionProgress) and self.phase == "detour" and dom.seq >= self._detour_last_seq >= 0:
            self._detour_finished("last detour item reached")
        elif isinstance(dom, mm.CommandAck) and dom.result not in _ACK_OK:
            log.info("vehicle %d: command %d answered MAV_RESULT %d", self.sysid, dom.command, dom.result)

    def set_gbest(self, cell, d_m: float, has: bool = True) -> None:
        """Latest global best from the MEC's twins (used when no ``gbest_source``)."""
        self._gbest = (np.asarray(cell, np.int64), float(d_m), bool(has))

    def plan_detour(self, goal_cell) -> bool:
        """Plan and upload a detour toward ``goal_cell`` now (guiding phase only)."""
        if self.phase != "guiding" or self.fix is None:
            return False
        return self._start_detour(self._cell(), np.asarray(goal_cell, np.int64))

    # ------------------------------------------------------------------ outputs
    def status(self) -> AgentStatus:
        mode = am.mode_name(self.autopilot, self.custom_mode, self.mav_type) if self.autopilot is not None else None
        return AgentStatus(self.sysid, -1 if self.autopilot is None else self.autopilot, self.phase, self.reason,
                           self.round, self.detours_uploaded, self.detours_failed, mode)

    def poll(self) -> mm.StateReport | None:
        """Advance the state machine; returns this iteration's observation report, if any."""
        now = self.now()
        for outcome in self.uploader.poll():
            self._on_upload(outcome)
        if self.phase == "failed" or self.autopilot is None:
            return None
        if not am.supports(self.autopilot):
            return self._fail(f"no custom-mode table for MAV_AUTOPILOT {self.autopilot}")
        if not self._streams_requested:
            self._streams_requested = True
            self.send(g.to_message_interval(self.sysid, self.compid, g.mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                             self.cfg.position_interval_s))
        if self.fix is None:
            return None
        handler = getattr(self, f"_phase_{self.phase}")
        return handler(now)

    # ------------------------------------------------------------------ phases
    def _phase_init(self, now: float) -> None:
        if self.state is None:
            self.state = init_agents(self._cell(), self.params.detour_slots)
        airborne = self.armed and self.fix.up_m >= 0.5 * self.cfg.altitude_m
        if airborne:
            self._enter("engage", now)
        elif self.cfg.auto_takeoff:
            self._enter("takeoff", now)
        elif now >= self._next_cmd_s:
            self._next_cmd_s = now + 10.0
            log.info("vehicle %d on the ground; waiting for the operator to take off", self.sysid)

    def _phase_takeoff(self, now: float) -> None:
        if self.armed and self.fix.up_m >= 0.9 * self.cfg.altitude_m:
            self._enter("engage", now)
            return
        if now < self._next_cmd_s:
            return
        self._next_cmd_s = now + self.cfg.command_retry_s
        self._tries += 1
        if self._tries > 4 * self.cfg.mode_tries:
            self._fail("takeoff did not complete")
            return
        ap = self.autopilot == g.mav.MAV_AUTOPILOT_ARDUPILOTMEGA
        if ap and not self._in("guided"):
            self._request_role("guided", now)
        elif not self.armed:
            self.send(g.to_arm(self.sysid, self.compid, True))
        elif self._tries % 3 == 1 or self.fix.up_m < 0.1:
            p7 = g.takeoff_param7_m(self.autopilot, self.cfg.altitude_m, self.fix)
            self.send(g.to_takeoff(self.sysid, self.compid, p7))

    def _phase_engage(self, now: float) -> None:
        if self.target_cell is None:
            self.target_cell = self._cell()
        self._stream_setpoint(now)
        if self._in("guided") and self._hb_s > self._detour_end_s:  # a mode seen before a detour's end is stale
            self._enter("guiding", now)
            self._target_s = now
            return
        if now >= self._next_cmd_s:
            self._tries += 1
            if self._tries > self.cfg.mode_tries:
                self._fail("vehicle did not enter its guided mode")
                return
            self._next_cmd_s = now + self.cfg.command_retry_s
            self._request_role("guided", now)

    def _phase_paused(self, now: float) -> None:
        if self._in("guided"):
            log.info("vehicle %d back in its guided mode: MEC guidance resumes", self.sysid)
            self.target_cell = self._cell()
            self._enter("guiding", now)
            self._target_s = now

    def _phase_detour(self, now: float) -> None:
        if self.uploader.active:
            return
        if not (self._in("mission") or self._in("guided")) and now - self._requested_s > self.cfg.override_grace_s:
            self._pause(now)
            return
        if self._in("mission"):
            return
        if now >= self._next_cmd_s and now - self._requested_s > self.cfg.command_retry_s:
            self._next_cmd_s = now + self.cfg.command_retry_s
            self._request_role("mission", now)

    def _phase_guiding(self, now: float) -> mm.StateReport | None:
        if not self._in("guided"):
            if self._in("mission") and now - self._detour_end_s < 10.0:
                pass  # our own detour's mission mode, reported late (HEARTBEAT 1 Hz): not the pilot
            elif now - self._requested_s > self.cfg.override_grace_s:
                self._pause(now)
            return None
        self._stream_setpoint(now)
        arrived = self._distance_to_target_m() <= self.tol_m
        if arrived and self._arrived_s is None:
            self._arrived_s = now
        reading = self._reading(now)  # None: not there yet, or no fresh LEAK_D (hold; logged per timeout)
        return None if reading is None else self._iterate(now, reading)

    # ------------------------------------------------------------------ the iteration
    def _reading(self, now: float) -> float | None:
        if self._arrived_s is None and now - self._target_s <= self.cfg.iteration_timeout_s:
            return None
        since = self._arrived_s if self._arrived_s is not None else self._target_s
        if self.cfg.virtual_sensor:
            return float(measure_distance_m(self._cell(), self.mission.leak_cell, self.grid.resolution_m,
                                            self.mission.config.sensor.distance_noise_m, self.rng))
        if self.leak is not None and self.leak[0] > since:
            return self.leak[1]
        if now - self._target_s > self.cfg.iteration_timeout_s and now >= self._next_cmd_s:
            self._next_cmd_s = now + self.cfg.iteration_timeout_s
            log.warning("vehicle %d: no fresh NAMED_VALUE_FLOAT LEAK_D; holding position", self.sysid)
        return None

    def _iterate(self, now: float, d_m: float) -> mm.StateReport:
        cell = self._cell()
        self.state = g.external_observe(self.state, cell, d_m, self.params)
        report = self._report(cell, d_m)
        gcell, gd, has = self.gbest_source(report) if self.gbest_source is not None else self._gbest
        if not has:  # no twin yet: the agent's own pbest is the best it knows
            gcell, gd, has = self.state.pbest, float(self.state.pbest_d), True
        self.round += 1
        move = self.small_fleet(report, cell, bool(self.state.located)) if self.small_fleet is not None else None
        if move is not None:  # a small fleet: the MEC's estimate or pattern, not PSO
            if not (move.detour and self._start_detour(cell, move.goal)):
                self._set_target(move.step, now)
            return report
        if self.cfg.obstacle_twin and bool(self.state.assist_pending) and self._start_detour(cell, gcell):
            self.state = replace(self.state, assist_pending=np.asarray(False))
            return report
        inputs = StepInputs(got_gbest=np.asarray(has), gbest=np.asarray(gcell, np.int64), gbest_d=np.asarray(gd),
                            may_request_assist=self.cfg.obstacle_twin)
        self.state, _ = onboard_transition(self.state, inputs, self.rng, self.params)
        self._set_target(self.state.pos, now)
        return report

    def _report(self, cell, d_m: float) -> mm.StateReport:
        c = self.grid.center_m(cell)
        pb = self.grid.center_m(self.state.pbest)
        flags = (mm.FLAG_CONVERGED if bool(self.state.located) else 0) | (mm.FLAG_ON_DETOUR if self.phase == "detour" else 0)
        return mm.StateReport(self.sysid, self.round, float(c[0]), float(c[1]), float(d_m), float(pb[0]), float(pb[1]),
                              float(self.state.pbest_d), flags)

    def _start_detour(self, cell, goal) -> bool:
        if self.planner is None:
            return False
        path = self.planner.plan(cell, goal)
        if path is None or len(path) == 0:
            self.detours_failed += 1
            log.info("vehicle %d: no detour from %s to %s", self.sysid, cell.tolist(), np.asarray(goal).tolist())
            return False
        pts = g.detour_waypoints(self.origin, self.grid, path, self.cfg.altitude_m, self.autopilot)
        self._detour_last_seq = len(pts) - 1
        self._detour_goal = np.asarray(path, np.int64)[-1].copy()
        self.uploader.start(self.sysid, pts, tag=self._detour_goal)
        if self.on_detour is not None:
            self.on_detour(self.sysid, self.round, pts)
        self._enter("detour", self.now())
        log.info("vehicle %d: uploading a %d-waypoint detour mission", self.sysid, len(path))
        return True

    def _on_upload(self, outcome: UploadOutcome) -> None:
        if outcome.ok:
            self.detours_uploaded += 1
            self._request_role("mission", self.now())  # the uploader also sent MAV_CMD_MISSION_START
            return
        self.detours_failed += 1
        log.warning("vehicle %d: detour upload failed (%s); continuing in guided", self.sysid, outcome.reason)
        if self.phase == "detour":
            self._detour_goal = None  # never flown: hold where the vehicle is
            self._detour_finished(f"upload failed: {outcome.reason}")

    def _detour_finished(self, why: str) -> None:
        log.info("vehicle %d: detour over (%s)", self.sysid, why)
        self._detour_last_seq = -1
        # hold at the detour's end (the latest fix may lag the vehicle by a telemetry period)
        self.target_cell = self._detour_goal if self._detour_goal is not None else self._cell()
        self._detour_goal = None
        now = self.now()
        self._detour_end_s = now
        self._enter("engage", now)  # engage trusts only a HEARTBEAT newer than this (the detour may outrun 1 Hz)

    # ------------------------------------------------------------------ helpers
    def _cell(self) -> np.ndarray:
        return g.cells_of(self.grid, self.fix.east_m, self.fix.north_m)

    def _distance_to_target_m(self) -> float:
        c = self.grid.center_m(self.target_cell)
        return float(math.hypot(c[0] - self.fix.east_m, c[1] - self.fix.north_m))

    def _in(self, role: str) -> bool:
        return am.in_role(self.autopilot, self.custom_mode, role, self.mav_type)

    def _request_role(self, role: str, now: float) -> None:
        req = am.role_request(self.autopilot, role, self.mav_type)
        self._requested_s = now
        self.send(g.to_set_mode(self.sysid, self.compid, req))

    def _set_target(self, cell, now: float) -> None:
        self.target_cell = np.asarray(cell, np.int64).copy()
        self._target_s = now
        self._arrived_s = None
        self._next_sp_s = 0.0
        self._stream_setpoint(now)

    def _stream_setpoint(self, now: float) -> None:
        if now < self._next_sp_s or self.target_cell is None:
            return
        self._next_sp_s = now + 1.0 / self.cfg.setpoint_rate_hz
        ms = int(now * 1000)
        if self.cfg.setpoint_frame == "local_ned":
            x, y, z = g.setpoint_local_ned(self.grid, self.target_cell, self.cfg.altitude_m)
            self.send(g.to_setpoint_local_ned(self.sysid, self.compid, float(x), float(y), float(z), ms))
        else:
            lat, lon, alt = g.setpoint_global(self.origin, self.grid, self.target_cell, self.cfg.altitude_m)
            self.send(g.to_setpoint_global_int(self.sysid, self.compid, int(lat), int(lon), float(alt), ms))

    def _enter(self, phase: str, now: float) -> None:
        if phase != self.phase:
            log.info("vehicle %d: %s -> %s", self.sysid, self.phase, phase)
        self.phase = phase
        self._tries = 0
        self._next_cmd_s = now

    def _pause(self, now: float) -> None:
        log.warning("vehicle %d: mode changed to %s by someone else; MEC guidance paused", self.sysid,
                    am.mode_name(self.autopilot, self.custom_mode, self.mav_type))
        self.uploader.cancel(self.sysid)
        self._enter("paused", now)

    def _fail(self, reason: str) -> None:
        self.reason = reason
        log.warning("vehicle %d: guidance failed: %s", self.sysid, reason)
        self.phase = "failed"
        return None


__all__ = ["AgentStatus", "ExternalAgent", "GUIDING_PHASES", "GuidanceConfig", "PHASES"]
