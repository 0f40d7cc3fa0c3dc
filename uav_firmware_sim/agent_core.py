"""AgentCore: the onboard swarm agent as a sans-IO state machine (no sockets, threads or clocks).

One vehicle's side of Algorithm 1 per coordination round (docs/sitl.md, docs/vehicles.md):
sense + ``brain.observe`` -> upload SWARM_STATE (one frame = one UL transmission; located
agents stop uploading in MEC modes and send the SW_LOCATED beacon) [+ SWARM_ASSIST_REQUEST
when the last move was a trap with DT available] -> on SWARM_GBEST (and the detour mission,
if one was asked for), or without a downlink when the next round starts ->
``brain.onboard_transition`` -> fly the brain's new cell. dt2/rw2 retry the upload (flag
RETRY) while no SWARM_GBEST came, up to n-2 times. p2p: SWARM_STATE goes to every peer; the
gbest is ``brain.modes.peer_gbest`` (the batch engine's p2p rule) of what was heard, decided
once every peer was heard. The MEC gone (``max_lost_ticks`` round ticks missed in a row):
rounds go on on the local clock; dt1/rw1 keep deciding without a downlink, dt2/rw2 hold and
keep uploading with retries (``Mode.holds_in_outage``); the next tick resynchronises.
Lockstep (``lockstep=True``): no local schedule at all; a round starts on the MEC's tick
(after :class:`AdvanceTo`), dt2/rw2 retry on its SW_RETRY, a decision without a downlink on
its SW_END, and every decision is reported in a SW_DONE DEBUG_VECT.

Every rule an agent follows is the brain's (``observe``, ``onboard_transition`` with its
detour following and mode switches, ``peer_gbest``, ``attempts_per_exchange``); this module
only sequences them around the frames of a round.

Interface (the model is ``gcs_mec.external.adapter.ExternalAgent``): events in --
:meth:`on_frame` (decoded pymavlink frames: SYSTEM_TIME round ticks, SWARM_GBEST,
NAMED_VALUE_INT SW_RETRY/SW_END, peers' SWARM_STATE), :meth:`on_mission` (the waypoints of a
completed mission upload, local metres), :meth:`on_tick` (timer ticks with the sim time and
the vehicle's :class:`Flight` status); commands out through injected callables -- ``send``
(frames), ``act`` (:class:`TakeOff`, :class:`FlyTo`, :class:`AdvanceTo`) -- with the clocks
``now`` (sim s) and ``wall`` (wall s) injected too. The brain calls go through an injected
runner (:class:`~uav_firmware_sim.agent_batch.AgentBatch`: a host's agents share one
vectorised call; ``AgentBatch(immediate=True)`` runs each at once), whose continuations carry
the round on; :meth:`settle` finishes this agent's call still in the runner.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from missions.draws import KeyedDraws

from .brain import StepInputs, init_agents
from .brain.modes import Mode, attempts_per_exchange, get_mode, peer_gbest
from .dialect import LOCATED_NAME, MEC_COMPID, MEC_SYSID, mavlink_module

mav = mavlink_module()

RETRY_NAME, END_NAME, DONE_NAME = "SW_RETRY", "SW_END", b"SW_DONE"  # lockstep round control (docs/sitl.md)
COUNTERS = ("rounds", "uploads", "retries", "gbest_rx", "moves", "assist", "detours", "lost_ticks", "p2p_tx", "p2p_rx")


@dataclass(frozen=True)
class AgentTiming:
    """Fractions of the iteration (sim time) after the round start."""

    retry_start: float = 0.55  # dt2/rw2: first retry if no SWARM_GBEST by then (the MEC closes by 0.5)
    decide: float | None = None  # None: without a downlink, decide when the next round starts
    #   (a DL is "lost" only once the round is over); a fraction forces an earlier deadline
    lost_tick: float = 0.5  # start round k locally at (schedule + this) if its tick is that late (lost)
    max_lost_ticks: int = 5  # this many in a row: the MEC is gone (outage), Mode.holds_in_outage applies
    unsynced_start_wall_s: float = 4.0  # never heard a tick this long after take-off: run rounds locally


@dataclass(frozen=True)
class AgentConfig:
    """Who the agent is and how its rounds run (the vehicle's sysid, its run's keyed draws)."""

    mode: str
    n_agents: int
    sysid: int
    sysid_base: int = 1
    draw_key: tuple[int, int, int] = (0, 0, 0)  # (seed, run, agent): the batch engine's numbers
    lockstep: bool = False
    timing: AgentTiming = AgentTiming()


@dataclass(frozen=True)
class Flight:
    """What the agent needs to know of its vehicle at a tick."""

    armed: bool
    hovering: bool  # airborne and holding after take-off (LOITER): ready for GUIDED


@dataclass(frozen=True)
class TakeOff:
    """Arm and take off (joining the swarm)."""


@dataclass(frozen=True)
class FlyTo:
    """GUIDED position target (local metres). ``on_detour``: the brain is following a detour,
    which a vehicle flying the uploaded mission in AUTO keeps flying instead."""

    x_m: float
    y_m: float
    on_detour: bool = False


@dataclass(frozen=True)
class AdvanceTo:
    """Lockstep: advance sim time to ``time_s`` (round ``round``), fly the last decision's move
    and publish the truth, before the round's reading is taken."""

    round: int
    time_s: float


@dataclass
class _Round:
    """One coordination round's record: what arrived and what is still awaited."""

    k: int = -1
    t0_s: float = math.nan
    decided: bool = True
    got: bool = False  # a gbest arrived (downlink, or the p2p rule)
    gbest: np.ndarray | None = None
    gbest_d: float = math.inf
    retries: int = 0
    await_detour: bool = False  # an assistance request went up: wait for its mission too
    detour: np.ndarray | None = None  # waypoint cells to follow from this round's decision
    peers_due: int = 0  # p2p: peer copies to wait for (lockstep END lowers it to those delivered)


@dataclass
class _Schedule:
    """Where the rounds come from: the MEC's ticks, or the local clock when they stop."""

    synced: bool = False  # False until the first MEC tick: rounds run on the local clock meanwhile
    epoch_s: float = math.nan  # local sim time of round 0 (from the MEC's ticks)
    lost_in_row: int = 0  # round ticks missed in a row (the MEC gone after max_lost_ticks)
    started_wall_s: float = math.nan  # when the agent joined (wall s)


class AgentCore:
    """One vehicle's onboard swarm logic (module docstring)."""

    def __init__(self, cfg: AgentConfig, mission, start_cell, brain, send: Callable[[Any], None],
                 act: Callable[[Any], None], now: Callable[[], float], wall: Callable[[], float],
                 on_count: Callable[[str, int], None] | None = None) -> None:
        self.cfg = cfg
        self.mode: Mode = get_mode(cfg.mode)
        self.n = int(cfg.n_agents)
        self.me = int(cfg.sysid) - int(cfg.sysid_base)
        self.mission = mission
        self.grid = mission.grid
        self.brain = brain
        self.send, self.act, self.now, self.wall = send, act, now, wall
        self.on_count = on_count
        self.params = brain.params_for(mission)
        self.iteration_s = float(mission.config.motion.iteration_s)
        self.noise_m = float(mission.config.sensor.distance_noise_m)
        self.max_retries = attempts_per_exchange(self.mode, self.n, mission.config.twin.retries_dt2) - 1
        seed, run, agent = cfg.draw_key
        self.draws = KeyedDraws(int(seed), np.int64(run), np.int64(agent))
        self.state = init_agents(np.asarray(start_cell, dtype=np.int64), self.params.detour_slots)
        self.r = _Round(peers_due=self.n)
        self.pending_detour: np.ndarray | None = None  # a detour that came after its round's decision
        self.heard: dict[int, dict] = {}  # p2p: round -> {agent: (cell, d)} (copies may come a round early)
        self.phase = "joining"  # -> "running" once airborne in GUIDED
        self.sched = _Schedule()
        self.last_flags = 0
        self._busy = False  # a brain call of this agent is in the runner
        # on_tick does nothing before this sim time (set by on_tick once the round is decided;
        # every event that changes the round, the schedule or the agent resets it)
        self.idle_before_s = -math.inf
        self.counters: Counter[str] = Counter(dict.fromkeys(COUNTERS, 0))

    # ------------------------------------------------------------------ views
    @property
    def round(self) -> int:
        return self.r.k

    @property
    def decided(self) -> bool:
        return self.r.decided

    @property
    def started(self) -> bool:
        return self.phase == "running"

    def _count(self, name: str, k: int = 1) -> None:
        self.counters[name] += k
        if self.on_count is not None:
            self.on_count(name, k)

    def _centre(self, cell) -> np.ndarray:
        return self.grid.center_m(np.asarray(cell))

    # ------------------------------------------------------------------ frames out
    def _state_msg(self, target: int, retry: bool):
        s = self.state
        p, pb = self._centre(s.pos), self._centre(s.pbest)
        flags = self.last_flags | (mav.SWARM_STATE_FLAG_RETRY if retry else 0)
        if bool(s.located):
            flags |= mav.SWARM_STATE_FLAG_CONVERGED
        compid = MEC_COMPID if target == MEC_SYSID else mav.MAV_COMP_ID_AUTOPILOT1
        pbest_d = float(s.pbest_d) if math.isfinite(float(s.pbest_d)) else float(s.d)
        return mav.MAVLink_swarm_state_message(target, compid, self.r.k & 0xFFFFFFFF, float(p[0]), float(p[1]),
                                               float(s.d), float(pb[0]), float(pb[1]), pbest_d, flags)

    def _assist_msg(self):
        p = self._centre(self.state.pos)
        return mav.MAVLink_swarm_assist_request_message(MEC_SYSID, MEC_COMPID, self.r.k & 0xFFFFFFFF, float(p[0]),
                                                        float(p[1]), float(p[0]), float(p[1]),
                                                        mav.SWARM_ASSIST_REASON_TRAP)

    def _upload(self, retry: bool) -> None:
        if retry:
            self.r.retries += 1
            self._count("retries")
        self.send(self._state_msg(MEC_SYSID, retry))

    # ------------------------------------------------------------------ rounds
    def settle(self) -> None:
        """Finish this agent's brain call still in the runner (keeps its events in order)."""
        if self._busy:
            self.brain.flush()
            self._busy = False

    def _start_round(self, k: int, now_s: float) -> None:
        begin = lambda: self._begin_round(k, now_s)  # noqa: E731
        if not self.r.decided:  # the previous round's downlink never came: decide without it now, then begin
            self._decide_any(then=begin)
            return
        begin()

    def _decide_any(self, then=None) -> None:
        if self.mode.mec:
            self._decide(then)
        else:
            self._decide_p2p(then)

    def _begin_round(self, k: int, now_s: float) -> None:
        self.idle_before_s = -math.inf
        self.r = _Round(k=k, t0_s=now_s, decided=False, peers_due=self.n, detour=self.pending_detour)
        self.pending_detour = None
        self._count("rounds")
        self._busy = True  # sense + observe (brain), then _observed
        self.brain.observe(self.params, self.mission, self.noise_m, self.draws, k, self.state, self._observed)

    def _observed(self, state) -> None:
        """The round's reading is in: upload it (p2p: to every peer), or hold if located."""
        self._busy = False
        self.idle_before_s = -math.inf
        self.state = state
        if not self.mode.mec:
            for j in range(self.n):
                if j != self.me:
                    self.send(self._state_msg(self.cfg.sysid_base + j, False))
                    self._count("p2p_tx")
            self._maybe_decide_p2p()
            return
        if bool(state.located):
            self.send(mav.MAVLink_named_value_int_message(int(self.wall() * 1000) & 0xFFFFFFFF,
                                                          LOCATED_NAME.encode(), self.r.k))
            self._decide()  # located: hold (no upload, no downlink)
            return
        self._upload(False)
        self._count("uploads")
        if self.mode.obstacle_twin and bool(state.assist_pending):
            self.send(self._assist_msg())
            self._count("assist")
            self.r.await_detour = True

    def _inputs(self) -> StepInputs:
        """What reached the agent this round, as the brain's ``StepInputs``."""
        r, s = self.r, self.state
        det = dlen = None
        if r.detour is not None and len(r.detour):
            k = min(len(r.detour), self.params.detour_slots)
            det = np.zeros((self.params.detour_slots, 2), dtype=np.int64)
            det[:k] = r.detour[:k]
            dlen = np.int64(k)
            self._count("detours")
        r.detour = None
        gb = r.gbest if r.gbest is not None else s.gbest
        return StepInputs(got_gbest=np.bool_(r.got), gbest=np.asarray(gb, dtype=np.int64),
                          gbest_d=np.float64(r.gbest_d if r.got else s.gbest_d), detour=det, detour_len=dlen,
                          may_request_assist=self.mode.obstacle_twin, stationary_on_failure=self.mode.retries)

    def _decide(self, then=None) -> None:
        """``onboard_transition`` with what arrived this round, then fly the result (then ``then()``)."""
        r = self.r
        r.decided = True
        self.idle_before_s = -math.inf
        if self.mode.holds_in_outage and not r.got and self.sched.lost_in_row >= self.cfg.timing.max_lost_ticks:
            self._count("outage_holds")  # dt2/rw2, the MEC gone: hold here, retry next round
            if then is not None:
                then()
            return
        if not r.got:
            self._count("decide_no_gbest")
        inputs = self._inputs()
        rnd = max(r.k, 0)
        self._busy = True  # onboard_transition (brain), then _decided
        self.brain.step(self.params, self.draws, rnd, self.state, inputs,
                        lambda state, out: self._decided(state, out, rnd, then))

    def _decided(self, state, out, rnd: int, then=None) -> None:
        """The move of round ``rnd`` is decided: report it (lockstep) and fly it."""
        self._busy = False
        self.idle_before_s = -math.inf
        self.state = state
        self._count("moves", int(bool(out.moved)))
        c = self._centre(state.pos)
        if self.cfg.lockstep:
            self.send(mav.MAVLink_debug_vect_message(DONE_NAME, rnd, float(c[0]), float(c[1]), float(bool(out.moved))))
        self.last_flags = ((mav.SWARM_STATE_FLAG_TRAPPED if bool(out.trap) else 0)
                           | (mav.SWARM_STATE_FLAG_RANDOM_WALK if bool(out.random_walk) else 0)
                           | (mav.SWARM_STATE_FLAG_ON_DETOUR if int(state.detour_len) > 0 else 0))
        # lockstep: the vehicle flies the brain's cell every round, detours too (AUTO would start
        # the mission a tick late and keep its own pace, so the true cell would lag the brain's)
        following = int(state.detour_len) > 0 and not bool(state.located) and not self.cfg.lockstep
        self.act(FlyTo(float(c[0]), float(c[1]), on_detour=following))
        if then is not None:
            then()

    def _maybe_decide_p2p(self) -> None:
        r = self.r
        if r.decided or len(self.heard.get(r.k, {})) < min(self.n - 1, r.peers_due):
            return
        self._decide_p2p()

    def _decide_p2p(self, then=None) -> None:
        """The p2p gbest (``peer_gbest`` over what was heard this round), then decide."""
        r, s, n = self.r, self.state, self.n
        heard = self.heard.pop(r.k, {})
        for old in [k for k in self.heard if k < r.k]:
            del self.heard[old]
        heard_m = np.zeros((n, n), dtype=bool)
        pos = np.zeros((n, 2), dtype=np.int64)
        d = np.full(n, np.inf)
        for j, (cell, dist) in list(heard.items()) + [(self.me, (s.pos, float(s.d)))]:
            if 0 <= j < n:
                heard_m[self.me, j], pos[j], d[j] = True, cell, dist
        gb, gd = peer_gbest(heard_m, pos, d, np.broadcast_to(s.gbest, (n, 2)), np.broadcast_to(s.gbest_d, n),
                            np.broadcast_to(s.has_gbest, n))
        r.got, r.gbest, r.gbest_d = True, gb[self.me], float(gd[self.me])
        self._decide(then)

    # ------------------------------------------------------------------ events in
    def on_frame(self, msg) -> bool:
        """A decoded frame addressed to this vehicle; True when it was the agent's."""
        self.idle_before_s = -math.inf
        self.settle()
        name, src = msg.get_type(), msg.get_srcSystem()
        if src == MEC_SYSID and name == "SYSTEM_TIME":
            self._on_round_tick(int(msg.time_boot_ms))
        elif src == MEC_SYSID and name == "SWARM_GBEST":
            self._on_gbest(msg)
        elif src == MEC_SYSID and name == "NAMED_VALUE_INT" and self.cfg.lockstep:
            label = msg.name.rstrip("\x00") if isinstance(msg.name, str) else msg.name.decode()
            self._on_control(label, int(msg.value), int(msg.time_boot_ms))
        elif name == "SWARM_STATE" and not self.mode.mec:
            self._on_peer(msg)
        else:
            return name.startswith("SWARM_")
        return True

    def _on_round_tick(self, time_boot_ms: int) -> None:
        """SYSTEM_TIME from the MEC: round k starts (or the local schedule follows the MEC)."""
        if not self.started:
            return
        T = self.iteration_s
        k = int(round(time_boot_ms / (1000.0 * T)))
        now, sched = self.now(), self.sched
        # the local fallback schedule follows the MEC's latest tick (the MEC may run late under load)
        sched.epoch_s = now - k * T
        sched.lost_in_row = 0
        if k > self.r.k or not sched.synced:
            sched.synced = True
            if self.cfg.lockstep:
                self.act(AdvanceTo(k, k * T))
                now = self.now()
            self._start_round(k, now)

    def _on_gbest(self, msg) -> None:
        r = self.r
        if msg.round == (r.k & 0xFFFFFFFF) and not r.decided:
            self._count("gbest_rx")
            r.got = True
            r.gbest = self.grid.cell_of(np.array([msg.x, msg.y]))
            r.gbest_d = float(msg.distance)
            if not r.await_detour:
                self._decide()

    def _on_peer(self, msg) -> None:
        """p2p: a peer's SWARM_STATE of this round (or a later one: kept for it)."""
        j = msg.get_srcSystem() - self.cfg.sysid_base
        if msg.target_system in (0, self.cfg.sysid) and 0 <= j < self.n and msg.round >= max(self.r.k, 0):
            self._count("p2p_rx")
            cell = self.grid.cell_of(np.array([msg.x, msg.y]))
            self.heard.setdefault(int(msg.round), {})[j] = (cell, float(msg.distance))
            if msg.round == self.r.k:
                self._maybe_decide_p2p()

    def _on_control(self, name: str, k: int, count: int = 0) -> None:
        """Lockstep: SW_RETRY (the upload of round k was dropped: resend it) / SW_END (decide;
        p2p: once the ``count`` peer copies delivered to this agent are in, latency may hold some)."""
        r = self.r
        if k != r.k or r.decided:
            return
        if name == RETRY_NAME and self._may_retry():
            self._upload(True)
        elif name == END_NAME:
            if self.mode.mec:
                self._decide()
            else:
                r.peers_due = count
                self._maybe_decide_p2p()

    def _may_retry(self) -> bool:
        r = self.r
        return self.mode.retries and r.retries < self.max_retries and not r.got and not bool(self.state.located)

    def on_mission(self, points_m) -> None:
        """A mission upload completed: its waypoints (local metres) are the detour asked for
        this round, or, after this round's decision, the one to follow from the next."""
        self.idle_before_s = -math.inf
        self.settle()
        if not len(points_m):
            return
        cells = np.array([self.grid.cell_of(np.asarray(p, dtype=float)[:2]) for p in points_m], dtype=np.int64)
        r = self.r
        if r.await_detour and not r.decided:
            r.detour = cells
            r.await_detour = False
            if r.got:
                self._decide()
        else:
            self.pending_detour = cells  # arrived after this round's decision: follow it next round

    def on_tick(self, now_s: float, flight: Flight) -> None:
        """Timer tick at sim time ``now_s``: join, then (real time) the local round schedule.
        Once the round is decided (or waits for frames only: no decision deadline, no retry
        left to send), the next tick that can do anything is the next round's lost-tick time:
        :attr:`idle_before_s` (the shell skips the ticks before it; every event resets it)."""
        if now_s < self.idle_before_s:
            return
        self.settle()
        if not self.started:
            self._join(flight)
            return
        if self.cfg.lockstep:  # rounds, retries and decisions come from the MEC's frames only
            if not self._busy:
                self.idle_before_s = math.inf  # until an event resets it
            return
        T, timing, r, sched = self.iteration_s, self.cfg.timing, self.r, self.sched
        if not sched.synced and not math.isfinite(sched.epoch_s) and \
                self.wall() - sched.started_wall_s >= timing.unsynced_start_wall_s:
            # never heard the MEC (e.g. spawned in a dead zone): explore on the local clock, as in batch
            sched.epoch_s = now_s - (r.k + 1) * T
        if not math.isfinite(sched.epoch_s):
            return
        lost_at = sched.epoch_s + (r.k + 1 + timing.lost_tick) * T
        if now_s >= lost_at:
            self._count("lost_ticks")
            sched.lost_in_row += 1
            self._start_round(r.k + 1, now_s)
            return
        if r.decided:
            if not self._busy:  # nothing to do before lost_at until an event resets it
                self.idle_before_s = lost_at
            return
        dt = now_s - r.t0_s
        if timing.decide is not None and dt >= timing.decide * T:
            self._decide_any()
        elif self.mode.mec and dt >= timing.retry_start * T and self._may_retry():
            self._upload(True)
        elif timing.decide is None and not (self.mode.mec and self._may_retry()) and not self._busy:
            self.idle_before_s = lost_at  # no deadline and no retry to come: only an event or a lost tick

    def _join(self, flight: Flight) -> None:
        """Arm, take off, then GUIDED: the MEC starts the rounds once every vehicle is in GUIDED."""
        if not flight.armed:
            self.act(TakeOff())
            return
        if flight.hovering:
            c = self._centre(self.state.pos)
            self.act(FlyTo(float(c[0]), float(c[1])))
            self.phase = "running"
            self.sched.started_wall_s = self.wall()


__all__ = ["AdvanceTo", "AgentConfig", "AgentCore", "AgentTiming", "COUNTERS", "DONE_NAME", "END_NAME", "Flight",
           "FlyTo", "RETRY_NAME", "TakeOff"]
