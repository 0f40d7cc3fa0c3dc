"""The MEC's round loop over the network (docs/sitl.md, "Round protocol").

Round k (sim time t0 = start + k * iteration_s on the MEC clock):
1. tick: SYSTEM_TIME (time_boot_ms = MEC sim time) to every live swarm vehicle;
2. vehicles sense and upload SWARM_STATE (+ SWARM_ASSIST_REQUEST when trapped, DT modes);
3. collection closes when every expected uploader (live, not located) reported, or at
   ``collect_frac`` of the round: ``twin_update`` / ``select_gbest`` / ``multilaterate``
   (gcs_mec.twin), SWARM_GBEST to every agent whose upload arrived (later uploads, e.g.
   dt2/rw2 retries, are folded in and answered at once);
4. assistance requests -> ``DetourPlanner.plan`` toward gbest -> mission upload
   (MissionUploader) -> MISSION_START; the vehicle flies it in AUTO;
5. at the round's end the evaluator (ground truth, never used by the algorithm) scores
   the converged share; the run stops at the mission's threshold or max iterations.
p2p: the MEC is only the round clock and the evaluator; vehicles exchange SWARM_STATE.
External (standard MAVLink) vehicles: frames of EXTERNAL-kind registry records go to
``external`` (a ``gcs_mec.external.ExternalFleet``); their observations are folded into the
same twins (slots after the swarm's) and they fly the gbest with standard messages only.

The round logic is the sans-IO core :class:`gcs_mec.mec.rounds.MecRounds`; :class:`Coordinator`
is its I/O shell: it pumps the UDP endpoint and the Zenoh bus into the core, paces rounds on
the MEC clock (real time) or until the lockstep ledger is settled, sends the GCS heartbeat and
writes what the core outputs (Rerun events, detour files, round status).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from dataclasses import replace
from typing import Callable

import numpy as np

from . import messages as m
from .lockstep import LockstepStall
from .registry import Registry
from .rounds import MecRounds, RoundOutput
from .runtime import Heartbeat, write_detour_file
from .support import CoordinatorConfig, MecClock, RunTotals, SwarmGuidance

__all__ = ["Coordinator", "CoordinatorConfig", "MecClock", "RunTotals", "SwarmGuidance"]

log = logging.getLogger(__name__)


class Coordinator(RoundOutput):
    """Runs the rounds over the network; ``stop`` (threading.Event) ends the run early (Ctrl-C, SIGTERM).

    ``core`` (MecRounds) holds every piece of round state; the shell keeps only its I/O:
    endpoint, bus, recorder, detour folder, status callback, round history and heartbeat."""

    stall_wall_s = 30.0  # lockstep: a round with no progress for this long raises LockstepStall

    def __init__(self, mission, cfg: CoordinatorConfig, endpoint, clock: MecClock, *, bus=None, planner=None,
                 recorder=None, wpl_dir=None, guidance: dict | None = None, registry: Registry | None = None,
                 on_status: Callable[[dict], None] | None = None, external=None):
        self.endpoint = endpoint
        self.bus = bus
        self.recorder = recorder
        self.wpl_dir = wpl_dir
        self.on_status = on_status
        self.history: list[dict] = []
        self.ready_s = math.nan
        self.final_totals: RunTotals | None = None
        self._first_ready_s: float | None = None  # wall time the first vehicle was ready
        self._beat = Heartbeat(1.0)
        self._pending_recording: tuple | None = None  # lockstep: the last round's Rerun logging, written late
        if bus is not None and cfg.lockstep and hasattr(endpoint, "wake"):
            bus.on_packets = endpoint.wake  # a lockstep round waits on records too: no poll time-out per record
        self.core = MecRounds(mission, cfg, endpoint.send, clock, endpoint.stats, registry=registry,
                              guidance=guidance, planner=planner, out=self, external=external)

    # ------------------------------------------------------------------ the core's state, read-only
    cfg = property(lambda self: self.core.cfg)
    clock = property(lambda self: self.core.clock)
    registry = property(lambda self: self.core.registry)
    external = property(lambda self: self.core.external)
    totals = property(lambda self: self.core.totals)
    n = property(lambda self: self.core.n)
    round = property(lambda self: self.core.rnd.k)
    lag_s = property(lambda self: self.core.rnd.lag_s)
    share = property(lambda self: self.core.progress.share)
    scored_round = property(lambda self: self.core.progress.scored_round)
    gbest_cell = property(lambda self: self.core.fusion.gbest_cell)
    slots = property(lambda self: self.core.fusion.slots)
    vehicle_events = property(lambda self: self.core.roster.events)

    def external_gbest(self, rep: m.StateReport):
        return self.core.external_gbest(rep)

    def lost_sysids(self) -> set[int]:
        return self.core.lost_sysids()

    def ready_sysids(self) -> set[int]:
        return self.core.ready_sysids()

    def leak_estimate(self) -> np.ndarray:
        return self.core.leak_estimate()

    def external_summary(self) -> dict[str, dict]:
        return self.core.external_summary()

    # ------------------------------------------------------------------ RoundOutput: the core's non-frame output
    def event(self, round_: int, t_sim_s: float, text: str, level: str) -> None:
        if self.recorder is not None:
            self.recorder.log_event(round_, t_sim_s, text, level)

    def detour(self, sysid: int, round_: int, t_sim_s: float, track_m: np.ndarray, items: list) -> None:
        if self.recorder is not None:
            self.recorder.log_detour(sysid, round_, t_sim_s, track_m)
        if self.wpl_dir is not None:
            write_detour_file(self.wpl_dir, self.core.mission, sysid, round_, items)

    # ------------------------------------------------------------------ plumbing
    def pump(self, timeout_wall_s: float, timers: bool = True) -> None:
        """Feed the core: frames from the endpoint, a timer tick, the emulator's records from the bus.
        ``timers=False`` (the drain after the children stopped) only takes what arrived: stopping
        them can outlast the heartbeat time-out, and live vehicles must not be swept as lost."""
        core = self.core
        for msg, addr in self.endpoint.poll(timeout_wall_s):
            try:
                core.on_frame(msg, addr)
            except Exception:  # one bad frame never stops the MEC
                log.exception("error handling %s from sysid %d", msg.get_type(), msg.get_srcSystem())
        if timers:
            core.poll_timers()
        if self.bus is None:
            return
        for cols in self.bus.drain_packet_columns():  # batches of records, in columns
            core.on_records(cols)
            if self.recorder is not None:
                self.recorder.add_packets(cols, max(core.rnd.k, 0))
        core.update_counts()

    def heartbeat(self) -> None:
        """GCS heartbeat to every live vehicle, at most 1 Hz wall."""
        self._beat.beat(time.monotonic(), self.endpoint.send, [r.sysid for r in self.registry.alive()])

    # ------------------------------------------------------------------ start-up
    def wait_ready(self, stop: threading.Event) -> bool:
        """Until every expected vehicle is heard and reports GUIDED (airborne, brain running)."""
        deadline = time.monotonic() + self.cfg.ready_timeout_s
        beat = Heartbeat(1.0)
        while not stop.is_set() and time.monotonic() < deadline:
            beat.beat(time.monotonic(), self.endpoint.send, [r.sysid for r in self.registry.alive()])
            self.pump(0.02)
            ready = self.ready_sysids()
            if ready and self._first_ready_s is None:
                self._first_ready_s = time.monotonic()
            late = self._first_ready_s is not None and time.monotonic() - self._first_ready_s > self.cfg.ready_grace_s
            if len(ready) == self.n or late:
                self.ready_s = self.clock.sim_s()
                self.core.log_event(f"{len(ready)} of {self.n} vehicles ready in GUIDED"
                                    + (" (the rest unheard)" if late else ""), "INFO" if len(ready) == self.n else "WARN")
                return True
        return False

    # ------------------------------------------------------------------ the rounds
    def run_round(self, k: int, stop=None) -> float:
        """One coordination round; returns the evaluator's converged share after it."""
        core, lockstep = self.core, self.cfg.lockstep
        stop = stop or threading.Event()
        k = core.schedule(k)
        while not lockstep and self.clock.sim_s() < core.rnd.t0_s:
            self.pump(min((core.rnd.t0_s - self.clock.sim_s()) / self.clock.speedup, 0.01))
        core.start_round()
        self.flush_recording()  # lockstep: the last round's recording, while the vehicles answer the tick
        self.heartbeat()
        deadline, progress = time.monotonic() + self.stall_wall_s, None
        while (wait_s := core.advance()) is not None:
            if not lockstep:
                self.pump(min(wait_s / self.clock.speedup, 0.01))
                continue
            if stop.is_set():
                break
            self.pump(0.005)
            now_open = core.lockstep_progress()
            if now_open != progress:
                progress, deadline = now_open, time.monotonic() + self.stall_wall_s
            elif time.monotonic() > deadline:
                raise LockstepStall(f"lockstep round {k}: no progress for {self.stall_wall_s:g} s wall, waiting for "
                                    f"{progress[0] or 'link records'}")
        self._record_round(*core.finish_round(self.bus.truth_snapshot() if self.bus is not None else {}))
        return self.share

    def _record_round(self, sc, status: dict) -> None:
        """Keep the round's status, log it to Rerun and report it (the crash journal commits here).
        Lockstep: the Rerun part, its values taken now, is written once the next round's ticks are
        out (:meth:`flush_recording`), off the round's critical path."""
        self.history.append(status)
        if self.recorder is not None:
            f, t = self.core.fusion, self.totals
            g = self.core.grid.center_m(f.gbest_cell) if f.gbest_cell is not None else None
            est = None if f.estimate_m is None else np.array(f.estimate_m, dtype=float)
            counters = {"ul_tx": t.ul_tx, "ul_ok": t.ul_ok, "dl_tx": t.dl_tx, "dl_ok": t.dl_ok, "conv_share": sc.share,
                        "drops": t.drops, "detours": t.detours, "datagrams": t.datagrams}
            self._pending_recording = (status["round"], self.clock.sim_s(), sc.sysids, sc.truth_xy, sc.converged, g,
                                       est, counters, time.time())
            if not self.cfg.lockstep:
                self.flush_recording()
        if self.on_status is not None:
            self.on_status(status)

    def flush_recording(self) -> None:
        """Log the round kept by :meth:`_record_round` to Rerun (nothing pending: nothing)."""
        pending, self._pending_recording = self._pending_recording, None
        if pending is not None and self.recorder is not None:
            self.recorder.log_round(*pending[:-1], wall_s=pending[-1])
            self.recorder.flush_packets()

    def run(self, stop: threading.Event, check: Callable[[], None] | None = None, first_round: int = 0) -> dict:
        """Rounds until the threshold, max iterations or ``stop``; ``check()`` every 10 rounds.
        ``first_round``: where a resumed MEC continues (gcs_mec.mec.journal)."""
        converged = False
        k = first_round
        n_rounds = 0
        while k < self.cfg.max_iterations and not stop.is_set():
            if check is not None and n_rounds % 10 == 0:
                check()
            n_rounds += 1
            share = self.run_round(k, stop)
            k = self.round + 1  # run_round may skip rounds the MEC was too late for
            if share >= self.cfg.threshold and self.scored_round >= 0:
                converged = True
                k = self.scored_round + 1  # iterations = transitions done when the threshold was met
                break
        self.flush_recording()
        # counts as of the end of the last round (vehicles may start one more round on their own clock)
        self.final_totals = replace(self.totals, msgs_by_type=Counter(self.totals.msgs_by_type))
        self.pump(0.05)
        return {"converged": converged, "iterations": k, "conv_fraction": self.share,
                "interrupted": bool(stop.is_set() and not converged and k < self.cfg.max_iterations)}
