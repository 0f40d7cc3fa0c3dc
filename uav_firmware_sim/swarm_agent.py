"""SwarmAgent: the VehicleApp that runs the onboard swarm brain once per coordination round.

Round k starts when the MEC's round tick (SYSTEM_TIME from MEC_SYSID) arrives, or locally
one iteration after the previous start if the tick was lost. Then (docs/sitl.md):
sense (``brain.sensing``) -> ``brain.observe`` -> upload SWARM_STATE (one frame = one UL
transmission; located agents stop uploading in MEC modes and send the SW_LOCATED beacon)
[+ SWARM_ASSIST_REQUEST when the last move was a trap with DT available] -> on SWARM_GBEST
(and the detour mission, if one was asked for), or without a downlink when the next round starts ->
``brain.step.onboard_transition`` -> fly the new cell in GUIDED, or the
detour in AUTO (the MEC uploads it and sends MISSION_START). dt2/rw2: the upload is
retried (flag RETRY) while no SWARM_GBEST came, up to n-2 times. p2p: SWARM_STATE goes to
every peer; the gbest is the best of what was heard (
``brain.modes.peer_gbest``, the batch engine's p2p rule), decided when all peers were heard.
The MEC gone (``max_lost_ticks`` round ticks missed in a row, e.g. it crashed): rounds go on
on the local clock; dt1/rw1 keep deciding without a downlink (local PSO with the cached
gbest, then the random walk), dt2/rw2 hold and keep uploading with retries
(``Mode.holds_in_outage``); the next tick of a restarted MEC resynchronises the rounds.

The brain calls (sense + observe, onboard_transition) go through the host's
:class:`~uav_firmware_sim.agent_batch.AgentBatch`: the agents that need one in the same pass
of the host loop share one vectorised call, with the same result per agent.

Configuration (the host's ``--brain`` factory gets only the vehicle): environment
``SWARM_DT_MODE`` (dt1|dt2|p2p|rw1|rw2), ``SWARM_DT_AGENTS`` (n), ``SWARM_DT_SYSID_BASE``.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass

import numpy as np

from missions.draws import KeyedDraws

from .agent_batch import AgentBatch
from .brain import StepInputs, init_agents
from .brain.modes import attempts_per_exchange, get_mode, peer_gbest
from .dialect import LOCATED_NAME, MEC_COMPID, MEC_SYSID, mavlink_module

log = logging.getLogger(__name__)
mav = mavlink_module()

RETRY_NAME, END_NAME, DONE_NAME = "SW_RETRY", "SW_END", b"SW_DONE"  # lockstep round control (docs/sitl.md)
OFFBOARD = "OFFBOARD"


@dataclass(frozen=True)
class AgentTiming:
    """Fractions of the iteration (sim time) after the round start."""

    retry_start: float = 0.55  # dt2/rw2: first retry if no SWARM_GBEST by then (the MEC closes by 0.5)
    decide: float | None = None  # None: without a downlink, decide when the next round starts
    #   (a DL is "lost" only once the round is over); a fraction forces an earlier deadline
    lost_tick: float = 0.5  # start round k locally at (schedule + this) if its tick is that late (lost)
    max_lost_ticks: int = 5  # this many in a row: the MEC is gone (outage), Mode.holds_in_outage applies
    unsynced_start_wall_s: float = 4.0  # never heard a tick this long after take-off: run rounds locally


# Telemetry kept in a swarm run (wall seconds); everything else off to spare the radio.
SWARM_STREAMS_S = {mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 1.0}


class SwarmAgent:
    """One vehicle's onboard swarm logic (see module docstring)."""

    def __init__(self, vehicle, mode: str, n_agents: int, sysid_base: int = 1, timing: AgentTiming = AgentTiming(),
                 quiet_telemetry: bool = True, lockstep: bool = False):
        self.mode = get_mode(mode)
        # lockstep: no local clock at all; rounds start on the MEC's tick, dt2/rw2 retries on its
        # SW_RETRY, a decision without a downlink on its SW_END; every decision is reported (SW_DONE)
        self.lockstep = bool(lockstep)
        self.n = int(n_agents)
        self.sysid_base = int(sysid_base)
        self.timing = timing
        mission = vehicle.mission
        self.mission = mission
        self.grid = mission.grid
        # the host's AgentBatch runs the brain calls of its agents together (agent_batch.py);
        # without a host, each call runs at once
        self.batch = getattr(vehicle, "agent_batch", None) or AgentBatch(immediate=True)
        self._busy = False  # a brain call of this agent is in the batch: settle it before anything else
        self.params = self.batch.params_for(mission)
        self.iteration_s = float(mission.config.motion.iteration_s)
        self.noise_m = float(mission.config.sensor.distance_noise_m)
        self.max_retries = attempts_per_exchange(self.mode, self.n, mission.config.twin.retries_dt2) - 1
        seed, run, agent = getattr(vehicle, "draw_key", (0, 0, vehicle.sysid - self.sysid_base))
        self.draws = KeyedDraws(int(seed), np.int64(run), np.int64(agent))  # the batch engine's numbers
        self.state = init_agents(self.grid.cell_of(vehicle.position_m), self.params.detour_slots)
        self.round = -1
        self.round_t0 = math.nan
        self.epoch_s = math.nan  # local sim time of round 0 (from the MEC's ticks)
        self.lost_in_row = 0
        self.synced = False  # False until the first MEC tick: rounds run on the local clock meanwhile
        self.started_wall_s = math.nan
        self.decided = True
        self.got = False
        self.gbest = None
        self.gbest_d = math.inf
        self.retries = 0
        self.await_detour = False
        self.detour_cells = None
        self.pending_detour = None
        self.heard: dict[int, dict] = {}  # p2p: round -> {sysid: (cell, d)}
        self.peers_due = self.n  # p2p: peer copies to wait for (lockstep END lowers it to those delivered)
        self.started = False
        self.last_flags = 0
        self.counters = {"rounds": 0, "uploads": 0, "retries": 0, "gbest_rx": 0, "moves": 0, "assist": 0,
                         "detours": 0, "lost_ticks": 0, "p2p_tx": 0, "p2p_rx": 0}
        if quiet_telemetry:
            for mid in list(vehicle.streams.intervals_s):
                vehicle.streams.set_interval(mid, SWARM_STREAMS_S.get(mid, -1) * 1e6 if mid in SWARM_STREAMS_S else -1)

    # ------------------------------------------------------------------ helpers
    def _count(self, vehicle, name: str, k: int = 1) -> None:
        """Agent counters, mirrored into the vehicle's (the host logs their sum at exit)."""
        self.counters[name] = self.counters.get(name, 0) + k
        vehicle.counters[f"swarm_{name}"] += k

    def _centre(self, cell) -> np.ndarray:
        return self.grid.center_m(np.asarray(cell))

    def _state_msg(self, target: int, retry: bool):
        s = self.state
        p = self._centre(s.pos)
        pb = self._centre(s.pbest)
        flags = self.last_flags | (mav.SWARM_STATE_FLAG_RETRY if retry else 0)
        if bool(s.located):
            flags |= mav.SWARM_STATE_FLAG_CONVERGED
        compid = MEC_COMPID if target == MEC_SYSID else mav.MAV_COMP_ID_AUTOPILOT1
        return mav.MAVLink_swarm_state_message(target, compid, self.round & 0xFFFFFFFF,
                                               float(p[0]), float(p[1]), float(s.d), float(pb[0]), float(pb[1]),
                                               float(s.pbest_d) if math.isfinite(float(s.pbest_d)) else float(s.d),
                                               flags)

    def _assist_msg(self):
        s = self.state
        p = self._centre(s.pos)
        return mav.MAVLink_swarm_assist_request_message(MEC_SYSID, MEC_COMPID, self.round & 0xFFFFFFFF, float(p[0]), float(p[1]),
                                                        float(p[0]), float(p[1]), mav.SWARM_ASSIST_REASON_TRAP)

    # ------------------------------------------------------------------ rounds
    def _settle(self) -> None:
        """Finish this agent's brain call still in the host's batch (keeps its events in order)."""
        if self._busy:
            self.batch.flush()
            self._busy = False

    def _start_round(self, vehicle, k: int, now_s: float) -> None:
        begin = lambda: self._begin_round(vehicle, k, now_s)  # noqa: E731
        if not self.decided:  # the previous round's downlink never came: decide without it now, then begin
            if self.mode.mec:
                self._decide(vehicle, then=begin)
            else:
                self._decide_p2p(vehicle, then=begin)
            return
        begin()

    def _begin_round(self, vehicle, k: int, now_s: float) -> None:
        self.round = k
        self.round_t0 = now_s
        self._count(vehicle, "rounds")
        self.got = False
        self.retries = 0
        self.decided = False
        self.peers_due = self.n
        self.await_detour = False
        self.detour_cells = self.pending_detour
        self.pending_detour = None
        self._busy = True  # sense + observe (brain), then _observed
        self.batch.observe(self.params, self.mission, self.noise_m, self.draws, k, self.state,
                           lambda state: self._observed(vehicle, state))

    def _observed(self, vehicle, state) -> None:
        """The round's reading is in: upload it (p2p: to every peer), or hold if located."""
        self._busy = False
        self.state = state
        if not self.mode.mec:
            for j in range(self.n):
                peer = self.sysid_base + j
                if peer != vehicle.sysid:
                    vehicle.send(self._state_msg(peer, False))
                    self._count(vehicle, "p2p_tx")
            self._maybe_decide_p2p(vehicle)
            return
        if bool(self.state.located):
            vehicle.send(mav.MAVLink_named_value_int_message(int(vehicle.clock.wall_s() * 1000) & 0xFFFFFFFF,
                                                             LOCATED_NAME.encode(), self.round))
            self._decide(vehicle)  # located: hold (no upload, no downlink)
            return
        vehicle.send(self._state_msg(MEC_SYSID, False))
        self._count(vehicle, "uploads")
        if self.mode.obstacle_twin and bool(self.state.assist_pending):
            vehicle.send(self._assist_msg())
            self._count(vehicle, "assist")
            self.await_detour = True

    def _decide(self, vehicle, then=None) -> None:
        """``onboard_transition`` with what arrived this round, then fly the result (then ``then()``)."""
        self.decided = True
        if self.mode.holds_in_outage and not self.got and self.lost_in_row >= self.timing.max_lost_ticks:
            self._count(vehicle, "outage_holds")  # dt2/rw2, the MEC gone: hold here, retry next round
            if then is not None:
                then()
            return
        if not self.got:
            self._count(vehicle, "decide_no_gbest")
        det, dlen = None, None
        if self.detour_cells is not None and len(self.detour_cells):
            k = min(len(self.detour_cells), self.params.detour_slots)
            det = np.zeros((self.params.detour_slots, 2), dtype=np.int64)
            det[:k] = self.detour_cells[:k]
            dlen = np.int64(k)
            self._count(vehicle, "detours")
        self.detour_cells = None
        gb = self.gbest if self.gbest is not None else self.state.gbest
        inputs = StepInputs(got_gbest=np.bool_(self.got), gbest=np.asarray(gb, dtype=np.int64),
                            gbest_d=np.float64(self.gbest_d if self.got else self.state.gbest_d),
                            detour=det, detour_len=dlen, may_request_assist=self.mode.obstacle_twin,
                            stationary_on_failure=self.mode.retries)
        before = self.state.pos.copy()
        rnd = max(self.round, 0)
        self._busy = True  # onboard_transition (brain), then _decided
        self.batch.step(self.params, self.draws, rnd, self.state, inputs,
                        lambda state, out: self._decided(vehicle, state, out, rnd, before, then))

    def _decided(self, vehicle, state, out, rnd: int, before, then=None) -> None:
        """The move of round ``rnd`` is decided: report it (lockstep) and fly it."""
        self._busy = False
        self.state = state
        self._count(vehicle, "moves", int(bool(out.moved)))
        if self.lockstep:
            c = self._centre(self.state.pos)
            vehicle.send(mav.MAVLink_debug_vect_message(DONE_NAME, rnd, float(c[0]), float(c[1]),
                                                        float(bool(out.moved))))
        self.last_flags = ((mav.SWARM_STATE_FLAG_TRAPPED if bool(out.trap) else 0)
                           | (mav.SWARM_STATE_FLAG_RANDOM_WALK if bool(out.random_walk) else 0)
                           | (mav.SWARM_STATE_FLAG_ON_DETOUR if int(self.state.detour_len) > 0 else 0))
        self._fly(vehicle, before)
        if then is not None:
            then()

    def _fly(self, vehicle, before) -> None:
        """GUIDED position target = the brain's new cell, unless AUTO is flying the detour."""
        following = int(self.state.detour_len) > 0 and not bool(self.state.located)
        # lockstep: the vehicle flies the brain's cell every round, detours too (AUTO would start
        # the mission a tick late and keep its own pace, so the true cell would lag the brain's)
        if following and vehicle.mode in ("MISSION", "LOITER") and not self.lockstep:
            return  # AUTO flies (or has flown, and holds at the end of) the uploaded detour
        target = self._centre(self.state.pos)
        if vehicle.mode != OFFBOARD:
            vehicle.set_mode("GUIDED")
        vehicle.set_position_target_m(float(target[0]), float(target[1]))

    def _maybe_decide_p2p(self, vehicle) -> None:
        heard = self.heard.get(self.round, {})
        if self.decided or len(heard) < min(self.n - 1, self.peers_due):
            return
        self._decide_p2p(vehicle)

    def _decide_p2p(self, vehicle, then=None) -> None:
        heard = self.heard.pop(self.round, {})
        for r in [r for r in self.heard if r < self.round]:
            del self.heard[r]
        me = vehicle.sysid - self.sysid_base
        heard_m = np.zeros((self.n, self.n), dtype=bool)
        pos = np.zeros((self.n, 2), dtype=np.int64)
        d = np.full(self.n, np.inf)
        for j, (cell, dist) in list(heard.items()) + [(me, (self.state.pos, float(self.state.d)))]:
            if 0 <= j < self.n:
                heard_m[me, j], pos[j], d[j] = True, cell, dist
        s = self.state
        gb, gd = peer_gbest(heard_m, pos, d, np.broadcast_to(s.gbest, (self.n, 2)), np.broadcast_to(s.gbest_d, self.n),
                            np.broadcast_to(s.has_gbest, self.n))
        self.got = True
        self.gbest, self.gbest_d = gb[me], float(gd[me])
        self._decide(vehicle, then)

    # ------------------------------------------------------------------ VehicleApp
    def on_message(self, vehicle, msg) -> bool:
        self._settle()
        name = msg.get_type()
        src = msg.get_srcSystem()
        if name == "SYSTEM_TIME" and src == MEC_SYSID:
            if not self.started:
                return True
            k = int(round(msg.time_boot_ms / (1000.0 * self.iteration_s)))
            now = vehicle.now_s
            # the local fallback schedule follows the MEC's latest tick (the MEC may run late under load)
            self.epoch_s = now - k * self.iteration_s
            self.lost_in_row = 0
            if k > self.round or not self.synced:
                self.synced = True
                if self.lockstep:
                    now = self._advance_sim_time(vehicle, k)
                self._start_round(vehicle, k, now)
            return True
        if name == "SWARM_GBEST" and src == MEC_SYSID:
            if msg.round == (self.round & 0xFFFFFFFF) and not self.decided:
                self._count(vehicle, "gbest_rx")
                self.got = True
                self.gbest = self.grid.cell_of(np.array([msg.x, msg.y]))
                self.gbest_d = float(msg.distance)
                if not self.await_detour:
                    self._decide(vehicle)
            return True
        if name == "NAMED_VALUE_INT" and src == MEC_SYSID and self.lockstep:
            self._on_control(vehicle, msg.name.rstrip("\x00") if isinstance(msg.name, str) else msg.name.decode(),
                             int(msg.value), int(msg.time_boot_ms))
            return True
        if name == "SWARM_STATE" and not self.mode.mec:
            j = src - self.sysid_base
            if msg.target_system in (0, vehicle.sysid) and 0 <= j < self.n and msg.round >= max(self.round, 0):
                self._count(vehicle, "p2p_rx")
                cell = self.grid.cell_of(np.array([msg.x, msg.y]))
                self.heard.setdefault(int(msg.round), {})[j] = (cell, float(msg.distance))
                if msg.round == self.round:
                    self._maybe_decide_p2p(vehicle)
            return True
        return name.startswith("SWARM_")

    def _advance_sim_time(self, vehicle, k: int) -> float:
        """Lockstep: the host's clock (``LockstepClock``) jumps to round k; the vehicle flies the
        last decision's move in that step and publishes its truth before it senses and uploads,
        so the link emulator's PER lookup sees the cell the brain reports."""
        advance = getattr(vehicle.clock, "advance_to", None)
        if advance is not None:
            advance(k * self.iteration_s)
            vehicle.tick()
            vehicle.truth_round = k  # the emulator holds this round's exchanges until it has this truth
            if np.any(np.asarray(vehicle.cell) != self.state.pos):  # the vehicle is not on the brain's cell
                self._count(vehicle, "truth_off_cell")
                log.debug("sys %d round %d: vehicle at %s, brain at %s (mode %s)", vehicle.sysid, k,
                          np.asarray(vehicle.cell).tolist(), self.state.pos.tolist(), vehicle.mode)
            publish = getattr(vehicle, "publish_truth", None)
            if publish is not None:
                publish()
        return vehicle.now_s

    def _on_control(self, vehicle, name: str, k: int, count: int = 0) -> None:
        """Lockstep: SW_RETRY (the upload of round k was dropped: resend it) / SW_END (decide;
        p2p: once the ``count`` peer copies delivered to this agent are in, latency may hold some)."""
        if k != self.round or self.decided:
            return
        if (name == RETRY_NAME and self.mode.retries and self.retries < self.max_retries and not self.got
                and not bool(self.state.located)):
            self.retries += 1
            self._count(vehicle, "retries")
            vehicle.send(self._state_msg(MEC_SYSID, True))
        elif name == END_NAME:
            if self.mode.mec:
                self._decide(vehicle)
            else:
                self.peers_due = count
                self._maybe_decide_p2p(vehicle)

    def on_mission_uploaded(self, vehicle, items) -> None:
        self._settle()
        cells = [self.grid.cell_of(np.array(it.local_m[:2])) for it in items if it.local_m is not None]
        if not cells:
            return
        cells = np.array(cells, dtype=np.int64)
        if self.await_detour and not self.decided:
            self.detour_cells = cells
            self.await_detour = False
            if self.got:
                self._decide(vehicle)
        else:
            self.pending_detour = cells  # arrived after this round's decision: follow it next round

    def on_tick(self, vehicle, now_s: float) -> None:
        self._settle()
        if not self.started:
            self._start_up(vehicle)
            return
        if self.lockstep:
            return
        if (not self.synced and not math.isfinite(self.epoch_s)
                and vehicle.clock.wall_s() - self.started_wall_s >= self.timing.unsynced_start_wall_s):
            # never heard the MEC (e.g. spawned in a dead zone): explore on the local clock, as in batch
            self.epoch_s = now_s - (self.round + 1) * self.iteration_s
        if not math.isfinite(self.epoch_s):
            return
        T = self.iteration_s
        dt = now_s - self.round_t0
        nxt = self.round + 1
        if now_s >= self.epoch_s + (nxt + self.timing.lost_tick) * T:
            self._count(vehicle, "lost_ticks")
            self.lost_in_row += 1
            self._start_round(vehicle, nxt, now_s)
            return
        if self.decided:
            return
        if self.timing.decide is not None and dt >= self.timing.decide * T:
            if self.mode.mec:
                self._decide(vehicle)
            else:
                self._decide_p2p(vehicle)
            return
        if (self.mode.mec and self.mode.retries and not self.got and dt >= self.timing.retry_start * T
                and self.retries < self.max_retries and not bool(self.state.located)):
            self.retries += 1
            self._count(vehicle, "retries")
            vehicle.send(self._state_msg(MEC_SYSID, True))

    def _start_up(self, vehicle) -> None:
        """Arm, take off, then GUIDED: the MEC starts the rounds once every vehicle is in GUIDED."""
        if not vehicle.armed:
            vehicle.arm()
            vehicle.takeoff()
            return
        if vehicle.mode == "LOITER" and vehicle.airborne:
            vehicle.set_mode("GUIDED")
            c = self._centre(self.state.pos)
            vehicle.set_position_target_m(float(c[0]), float(c[1]))
            self.started = True
            self.started_wall_s = vehicle.clock.wall_s()

    def on_mission_finished(self, vehicle) -> None:
        """Detour flown: hold there; the next decision switches back to GUIDED/PSO."""
        return None


def make_app(vehicle) -> SwarmAgent:
    """``--brain`` factory: configuration from SWARM_DT_MODE / SWARM_DT_AGENTS / SWARM_DT_SYSID_BASE."""
    mode = os.environ.get("SWARM_DT_MODE", "dt1")
    n = int(os.environ.get("SWARM_DT_AGENTS", "1"))
    base = int(os.environ.get("SWARM_DT_SYSID_BASE", "1"))
    return SwarmAgent(vehicle, mode, n, base, lockstep=os.environ.get("SWARM_DT_LOCKSTEP") == "1")
