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

from uav_firmware_sim.brain.modes import attempts_per_exchange, downlink_attempts, get_mode
from gcs_mec.twin import init_twin, multilaterate, select_gbest, twin_update
from gcs_mec.twin.agent_twins import synced
from uav_firmware_sim.vehicle.modes import px4_mode_name

from . import messages as m
from gcs_mec.external.guidance import detour_waypoints

from . import lockstep as ls
from .evaluator import Evaluator, external_positions, leak_estimate
from .mission_client import MissionUploader, UploadOutcome
from .registry import EXTERNAL, SWARM, Registry
from .support import CoordinatorConfig, MecClock, RunTotals, SwarmGuidance

__all__ = ["Coordinator", "CoordinatorConfig", "MecClock", "RunTotals", "SwarmGuidance"]

log = logging.getLogger(__name__)

class Coordinator:
    """Runs the rounds; ``stop`` (threading.Event) ends the run early (Ctrl-C, SIGTERM)."""

    def __init__(self, mission, cfg: CoordinatorConfig, endpoint, clock: MecClock, *, bus=None, planner=None,
                 recorder=None, wpl_dir=None, guidance: dict | None = None, registry: Registry | None = None,
                 on_status: Callable[[dict], None] | None = None, external=None):
        self.mission = mission
        self.grid = mission.grid
        self.cfg = cfg
        self.mode = get_mode(cfg.mode)
        self.endpoint = endpoint
        self.clock = clock
        self.bus = bus
        self.planner = planner
        self.recorder = recorder
        self.wpl_dir = wpl_dir
        self.on_status = on_status
        self.origin = mission.config.geodetic_origin
        self.registry = registry if registry is not None else Registry(cfg.sysids, timeout_s=cfg.heartbeat_timeout_s)
        self.guidance = guidance or {SWARM: SwarmGuidance(endpoint, self.origin)}
        self.index = {s: i for i, s in enumerate(cfg.sysids)}
        self.n = len(cfg.sysids)
        self.external = external  # ExternalFleet or None
        if external is not None:
            self.guidance.setdefault(EXTERNAL, external)
        self.slots = {}  # external sysid -> twin slot (n, n+1, ... in order of their first report)
        self.evaluator = Evaluator(mission, cfg.sysids, cfg.radius_m, use_reports=self.mode.mec)
        self.twin = init_twin((), self.n + cfg.external_slots, cfg.tau)
        self.uploader = MissionUploader(endpoint.send, clock.wall_s)
        self.totals = RunTotals()
        self.round = -1
        self.t_round0 = 0.0
        self.reports: dict[int, m.StateReport] = {}
        self.assists: dict[int, m.AssistRequest] = {}
        self.closed = False
        self.gbest_cell = None
        self.gbest_d = math.inf
        self.estimate_m = np.array([math.nan, math.nan])
        self.located: set[int] = set()
        self.truth_cell: dict[int, tuple] = {}
        self.reported_cell: dict[int, tuple] = {}
        self.share = 0.0
        self.history: list[dict] = []
        self.ready_s = math.nan
        self._modes: dict[int, str | None] = {}
        self._t_first: float | None = None
        self._first_ready: float | None = None
        self._early: dict[int, dict] = {}
        self.scored_round = -1
        self._next_hb = 0.0
        tw = mission.config.twin
        self.attempts = attempts_per_exchange(self.mode, self.n, tw.retries_dt2)
        self.dl_attempts = downlink_attempts(self.mode, self.n, tw.retries_dt2, tw.dt2_retry)
        self.ledger: ls.RoundLedger | None = None  # lockstep: the round being settled
        self.dones: dict[int, m.RoundDone] = {}
        self.vehicle_events: list[dict] = []  # joined / rejoined / timed_out, with the round (summary.json)

    # ------------------------------------------------------------------ plumbing
    def _pump(self, timeout_wall_s: float) -> None:
        for msg, addr in self.endpoint.poll(timeout_wall_s):
            try:
                self._dispatch(msg, addr)
            except Exception:  # one bad frame never stops the MEC
                log.exception("error handling %s from sysid %d", msg.get_type(), msg.get_srcSystem())
        for out in self.uploader.poll():
            self._upload_done(out)
        if self.external is not None:
            self.external.poll()  # observations reach the twins through the fleet's gbest source
        for ev in self.registry.sweep(self.clock.wall_s()):
            self._event(f"vehicle {ev.sysid} {ev.kind}", "WARN")
            self._note(ev)
        self._drain_packets()

    def _dispatch(self, msg, addr) -> None:
        obj = m.from_mavlink(msg)
        sysid = getattr(obj, "sysid", msg.get_srcSystem())
        ev = self.registry.seen(sysid, addr, self.clock.wall_s(), msg)
        if ev is not None and ev.kind != "refused":
            self._event(f"vehicle {sysid} {ev.kind}")
            self._note(ev)
        rec = self.registry.get(sysid)
        if rec is None:
            return
        if rec.kind == EXTERNAL:
            if self.external is not None:
                self.external.on_message(msg)
            return
        if isinstance(obj, m.Heartbeat):
            rec.mode = obj.custom_mode
            self._modes[sysid] = px4_mode_name(obj.custom_mode)
        elif isinstance(obj, m.StateReport):
            self._on_state(obj)
        elif isinstance(obj, m.AssistRequest):
            self._on_assist(obj)
        elif isinstance(obj, m.LocatedBeacon):
            if sysid in self.index:
                self.located.add(sysid)
                if self.ledger is not None and obj.round == self.round:
                    self._do(self.ledger.on_located(sysid))
        elif isinstance(obj, m.RoundDone):
            if self.ledger is not None and sysid in self.index and obj.round == self.round:
                self.dones[sysid] = obj
                self._do(self.ledger.on_done(sysid, obj.round))
        elif isinstance(obj, m.MissionRequest):
            self.uploader.on_request(obj)
        elif isinstance(obj, m.MissionAck):
            out = self.uploader.on_ack(obj)
            if out is not None:
                self._upload_done(out)

    def _note(self, ev) -> None:
        self.vehicle_events.append({"sysid": ev.sysid, "event": ev.kind, "round": self.round,
                                    "t_wall_s": round(ev.t_s, 3)})

    def lost_sysids(self) -> set[int]:
        """Swarm vehicles the MEC has marked lost (timed out, not rejoined): not scored."""
        return {s for s in self.cfg.sysids
                if (r := self.registry.get(s)) is not None and not r.alive and r.timeouts > 0}

    def _event(self, text: str, level: str = "INFO") -> None:
        log.info(text)
        if self.recorder is not None:
            self.recorder.log_event(max(self.round, 0), self.clock.sim_s(), text, level)

    def _drain_packets(self) -> None:
        if self.bus is None:
            return
        for rec in self.bus.drain_packets():
            ok = self.totals.count_record(rec)
            if self.ledger is not None:
                self._do(self.ledger.on_record(rec))
            if self.recorder is not None:
                sysid = rec.get("sysid")
                xy = None
                if not ok and sysid in self.truth_cell:
                    xy = self.grid.center_m(np.asarray(self.truth_cell[sysid]))
                self.recorder.add_packet(rec, max(self.round, 0), xy)
        self._update_counts()

    def _update_counts(self) -> None:
        self.totals.update_link_counts(self.endpoint.stats, self.mode.mec)

    # ------------------------------------------------------------------ start-up
    def ready_sysids(self) -> set[int]:
        """Vehicles whose last HEARTBEAT reported GUIDED (OFFBOARD): airborne, brain running."""
        return {s for s in self.cfg.sysids if self._modes.get(s) == "OFFBOARD"}

    def wait_ready(self, stop: threading.Event) -> bool:
        """Until every expected vehicle is heard and reports GUIDED (airborne, brain running)."""
        deadline = time.monotonic() + self.cfg.ready_timeout_s
        next_hb = 0.0
        while not stop.is_set() and time.monotonic() < deadline:
            if time.monotonic() >= next_hb:
                for rec in self.registry.alive():
                    self.endpoint.send(rec.sysid, m.to_heartbeat())
                next_hb = time.monotonic() + 1.0
            self._pump(0.02)
            ready = self.ready_sysids()
            if ready and self._first_ready is None:
                self._first_ready = time.monotonic()
            late = self._first_ready is not None and time.monotonic() - self._first_ready > self.cfg.ready_grace_s
            if len(ready) == self.n or late:
                self.ready_s = self.clock.sim_s()
                self._event(f"{len(ready)} of {self.n} vehicles ready in GUIDED" + (" (the rest unheard)" if late else ""),
                            "INFO" if len(ready) == self.n else "WARN")
                return True
        return False

    # ------------------------------------------------------------------ the rounds
    def heartbeat(self) -> None:
        """GCS heartbeat to every live vehicle, at most 1 Hz wall."""
        if time.monotonic() >= self._next_hb:
            self._next_hb = time.monotonic() + 1.0
            for rec in self.registry.alive():
                self.endpoint.send(rec.sysid, m.to_heartbeat())

    def _do(self, commands) -> None:
        """Carry out the lockstep ledger's commands (gcs_mec.mec.lockstep)."""
        for cmd, s in commands:
            if cmd == ls.CLOSE:
                self._close()
            elif cmd == ls.GBEST:
                self._send_gbest([s])
            elif cmd in (ls.RETRY, ls.END):  # END in p2p: with the count of peer copies on their way
                n_peer = self.ledger.peer_delivered[s] if self.ledger is not None and not self.mode.mec else 0
                self.endpoint.send(s, m.to_round_control(m.RETRY_NAME if cmd == ls.RETRY else m.END_NAME, self.round,
                                                         n_peer))
            elif cmd == ls.PLAN:
                req = self.assists.get(s)
                started = req is not None and self._plan_detour(req)
                if not started and self.ledger is not None:
                    self._do(self.ledger.on_detour(s, False))

    def run_round(self, k: int, stop=None) -> float:
        """One coordination round; returns the evaluator's converged share after it."""
        if self.cfg.lockstep:
            return ls.run_lockstep_round(self, k, stop or threading.Event())
        T = self.cfg.iteration_s
        if self._t_first is None:
            self._t_first = self.clock.sim_s() - k * T
        # absolute schedule: round k starts at t_first + k T. An overrun of more than half a round
        # (the MEC starved of CPU) skips to the current slot: the vehicles have started those rounds
        # on their own clocks (lost ticks), so rounds run late with no uploads would be wasted.
        now = self.clock.sim_s()
        if now - (self._t_first + k * T) > 0.5 * T:
            slot = min(int((now - self._t_first) // T), self.cfg.max_iterations - 1)
            if slot > k:
                self.totals.rounds_skipped += slot - k
                k = slot
        self.round = k
        self.lag_s = now - (self._t_first + k * T)  # > 0: this round starts late
        self.t_round0 = self._t_first + k * T
        while self.clock.sim_s() < self.t_round0:
            self._pump(min((self.t_round0 - self.clock.sim_s()) / self.clock.speedup, 0.01))
        self.reports = {}
        self.assists = {}
        self.closed = False
        self.t_first_report_s = math.nan
        early = self._early.pop(k, {})
        for r in [r for r in self._early if r < k]:
            del self._early[r]
        tick = m.to_round_tick(k * T, self.clock.wall_s())
        for rec in self.registry.alive(SWARM):
            self.endpoint.send(rec.sysid, tick)
        for rep in early.values():
            self._on_state(rep)
        self.heartbeat()
        t_close = self.t_round0 + self.cfg.collect_frac * T
        t_end = self.t_round0 + T
        while True:
            now = self.clock.sim_s()
            if now >= t_end:
                break
            if not self.closed and (now >= t_close or self._all_reported()):
                self._close()
                continue
            nxt = t_end if self.closed else min(t_close, t_end)
            self._pump(min(max(nxt - now, 0.0) / self.clock.speedup, 0.01))
        if not self.closed:
            self._close()
        self._evaluate(k)
        return self.share

    def _expected(self) -> set[int]:
        if not self.mode.mec:
            return set()
        return {r.sysid for r in self.registry.alive(SWARM)} - self.located

    def _all_reported(self) -> bool:
        if not self.mode.mec:
            return False
        exp = self._expected()
        return bool(exp) and exp.issubset(self.reports) or not exp

    def _on_state(self, rep: m.StateReport) -> None:
        if rep.target != m.MEC_SYSID or rep.sysid not in self.index:
            return
        if rep.round > self.round:  # the vehicle's round started before ours: keep it for that round
            self._early.setdefault(rep.round, {})[rep.sysid] = rep
            self.totals.msgs_by_type["early_SWARM_STATE"] += 1
            return
        if rep.round == self.round - 1 and self.mode.mec and self.gbest_cell is not None:
            # one round late (vehicle or MEC delayed): answer with the best-so-far, no twin sync
            self.totals.msgs_by_type["late_SWARM_STATE"] += 1
            if rep.converged:
                self.located.add(rep.sysid)
            self._send_gbest([rep.sysid], round_=rep.round)
            return
        if rep.round < self.round:
            self.totals.msgs_by_type["stale_SWARM_STATE"] += 1
            log.debug("late SWARM_STATE from %d for round %d in round %d", rep.sysid, rep.round, self.round)
            return
        self.reported_cell[rep.sysid] = tuple(self.grid.cell_of(np.array([rep.x_m, rep.y_m])).tolist())
        if rep.converged:
            self.located.add(rep.sysid)
        if not self.reports:
            self.t_first_report_s = self.clock.sim_s()
        self.reports[rep.sysid] = rep
        if self.ledger is not None:
            self._do(self.ledger.on_upload(rep.sysid))
            return
        if self.closed and self.mode.mec:
            self._sync({rep.sysid: rep})
            self._send_gbest([rep.sysid])

    def _on_assist(self, req: m.AssistRequest) -> None:
        if req.sysid not in self.index or not self.mode.obstacle_twin:
            return
        if req.round != self.round:
            return
        self.totals.assist_requests += 1
        self.assists[req.sysid] = req
        if self.ledger is not None:
            self._do(self.ledger.on_assist(req.sysid))
        elif self.closed:
            self._plan_detour(req)

    def _sync(self, reports: dict[int, m.StateReport]) -> None:
        n_slots = self.twin.pos.shape[-2]
        ul_ok = np.zeros(n_slots, dtype=bool)
        pos = self.twin.pos.copy()
        d = np.full(n_slots, np.inf)
        for sysid, rep in reports.items():
            i = self.index[sysid] if sysid in self.index else self.slots[sysid]
            ul_ok[i] = True
            pos[i] = self.grid.cell_of(np.array([rep.x_m, rep.y_m]))
            d[i] = rep.distance_m
        self.twin = twin_update(self.twin, ul_ok, pos, d, max(self.round, 0), self.cfg.tau)
        cell, gd, has = select_gbest(self.twin)
        if bool(has):
            self.gbest_cell = np.asarray(cell)
            self.gbest_d = float(gd)
        p, dd, valid = synced(self.twin)
        est, _ = multilaterate(self.grid.center_m(p), np.where(valid, dd, np.nan))
        self.estimate_m = np.asarray(est, dtype=float)

    def _send_gbest(self, sysids, round_: int | None = None) -> None:
        if self.gbest_cell is None:
            return
        round_ = self.round if round_ is None else round_
        g_m = self.grid.center_m(self.gbest_cell)
        for s in sysids:
            rec = self.registry.get(s)
            guide = self.guidance.get(rec.kind) if rec is not None else None
            if guide is not None:
                guide.send_gbest(s, round_, g_m, self.gbest_d, self.estimate_m)

    def _close(self) -> None:
        self.closed = True
        self.t_close_s = self.clock.sim_s()
        if not self.mode.mec:
            return
        self._sync(self.reports)
        self._send_gbest(sorted(self.reports))  # DL only to agents whose upload arrived
        for req in ([] if self.cfg.lockstep else self.assists.values()):
            self._plan_detour(req)

    def external_gbest(self, rep: m.StateReport) -> tuple[np.ndarray, float, bool]:
        """ExternalFleet gbest source: fold an external vehicle's observation into the twins
        (its own slot, taken at its first report), return the twins' gbest."""
        if rep.sysid not in self.slots:
            if len(self.slots) >= self.twin.pos.shape[-2] - self.n:
                log.warning("no twin slot left for external vehicle %d; it flies the swarm's gbest only", rep.sysid)
                self.slots[rep.sysid] = -1
            else:
                self.slots[rep.sysid] = self.n + len([v for v in self.slots.values() if v >= 0])
                self._event(f"external vehicle {rep.sysid} in twin slot {self.slots[rep.sysid]}")
        if self.slots[rep.sysid] >= 0:
            self.totals.external_reports += 1
            self._sync({rep.sysid: rep})
        if self.gbest_cell is None:
            return np.zeros(2, np.int64), math.inf, False
        return np.asarray(self.gbest_cell), float(self.gbest_d), True

    # ------------------------------------------------------------------ detours
    def _plan_detour(self, req: m.AssistRequest) -> bool:
        """Plan toward gbest and start the mission upload; False when no upload was started."""
        if self.planner is None or self.gbest_cell is None or req.sysid not in self.reports:
            return False
        if req.sysid in self.uploader.active:  # its previous detour is still being uploaded: let it finish
            self.totals.detours_busy += 1
            return False
        start = self.grid.cell_of(np.array([req.x_m, req.y_m]))
        path = self.planner.plan(start, self.gbest_cell)
        if path is None or len(path) == 0:
            self.totals.detour_failures += 1
            self._event(f"vehicle {req.sysid}: no detour from {start.tolist()} to gbest {self.gbest_cell.tolist()}", "WARN")
            return False
        self.totals.detours_planned += 1
        pts_m = self.grid.center_m(path)
        # the one detour -> waypoints conversion (PX4 flavour: item 0 is flown), shared with external vehicles
        items = detour_waypoints(self.origin, self.grid, path, self.cfg.altitude_m, m.mav.MAV_AUTOPILOT_PX4)
        self.uploader.start(req.sysid, items, tag=(self.round, path))
        if self.recorder is not None:
            self.recorder.log_detour(req.sysid, self.round, self.clock.sim_s(),
                                     np.vstack([self.grid.center_m(start)[None, :], pts_m]))
        if self.wpl_dir is not None:
            from gcs_mec.recording.wpl import write_wpl

            o = self.origin
            try:
                write_wpl(self.wpl_dir / f"{req.sysid}_{self.round}.waypoints", (o.lat_deg, o.lon_deg, o.alt_m), items)
            except OSError as exc:
                log.warning("cannot write detour file: %s", exc)
        return True

    def _upload_done(self, out: UploadOutcome) -> None:
        if self.ledger is not None:
            self._do(self.ledger.on_detour(out.sysid, out.ok))
        if out.ok:
            self.totals.detours += 1
            self._event(f"vehicle {out.sysid}: detour of {out.n_items} waypoints accepted (round {out.tag[0]})")
        else:
            self.totals.detour_failures += 1
            self._event(f"vehicle {out.sysid}: detour upload failed ({out.reason})", "WARN")

    # ------------------------------------------------------------------ evaluator
    def _evaluate(self, k: int) -> None:
        """Score the round (evaluator, ground truth), then record and report it."""
        truth = self.bus.truth_snapshot() if self.bus is not None else {}
        lost = frozenset(self.lost_sysids())  # judged over the vehicles still alive
        if self.cfg.lockstep:  # every agent's decision and new cell came in its SW_DONE
            sc = self.evaluator.score_decisions(k, self.dones, truth, external_positions(self.external))
        else:
            sc = self.evaluator.score(k, self.reports, truth, external_positions(self.external), lost)
        self.share, self.scored_round = sc.share, sc.scored_round
        self.totals.moves = self.totals.moves_reported = sc.moves
        self._update_counts()
        t = self.totals
        status = {"round": k, "share": self.share, "ul_tx": t.ul_tx, "ul_ok": t.ul_ok, "dl_tx": t.dl_tx,
                  "dl_ok": t.dl_ok, "detours": t.detours, "drops": t.drops, "datagrams": t.datagrams,
                  "reports": len(self.reports), "alive": len(self.registry.alive()), "lost": len(lost),
                  "lag_s": round(self.lag_s, 4),
                  "close_s": round(self.t_close_s - self.t_round0, 4),
                  "first_report_s": round(self.t_first_report_s - self.t_round0, 4) if self.reports else None}
        self.history.append(status)
        if self.recorder is not None:
            g = self.grid.center_m(self.gbest_cell) if self.gbest_cell is not None else None
            self.recorder.log_round(k, self.clock.sim_s(), sc.sysids, sc.truth_xy, sc.converged, g, self.estimate_m, {
                "ul_tx": t.ul_tx, "ul_ok": t.ul_ok, "dl_tx": t.dl_tx, "dl_ok": t.dl_ok, "conv_share": self.share,
                "drops": t.drops, "detours": t.detours, "datagrams": t.datagrams})
            self.recorder.flush_packets()
        if self.on_status is not None:
            self.on_status(status)

    def leak_estimate(self) -> np.ndarray:
        """Final leak estimate: multilateration on the synced twins, else the gbest cell centre."""
        return leak_estimate(self.estimate_m, self.gbest_cell, self.grid)

    def external_summary(self) -> dict[str, dict]:
        return self.evaluator.external_summary(self.external)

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
        # counts as of the end of the last round (vehicles may start one more round on their own clock)
        self.final_totals = replace(self.totals, msgs_by_type=Counter(self.totals.msgs_by_type))
        self._pump(0.05)
        return {"converged": converged, "iterations": k, "conv_fraction": self.share,
                "interrupted": bool(stop.is_set() and not converged and k < self.cfg.max_iterations)}
