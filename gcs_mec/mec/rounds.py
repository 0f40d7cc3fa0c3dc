"""The MEC's round logic as a sans-IO state machine (docs/ARCHITECTURE.md, "The MEC").

:class:`MecRounds` has no sockets, threads or clocks of its own. Events come in as method
calls: decoded frames (:meth:`~MecRounds.on_frame`), the link emulator's per-datagram records
(:meth:`~MecRounds.on_record`) and timer ticks (:meth:`~MecRounds.poll_timers`,
:meth:`~MecRounds.advance`). Commands go out through the injected ``send(sysid, msg)``
(round ticks, lockstep control, mission upload) and the guidance plug-ins (SWARM_GBEST or the
external vehicles' standard messages); what is not a frame (events, detour tracks) goes to an
injected :class:`RoundOutput`. Time is read from the injected ``clock``: ``sim_s()`` for the
round schedule, ``wall_s()`` for liveness and upload resends.

The algorithm is the batch engine's: ``twin_update`` / ``select_gbest`` / ``multilaterate``
(gcs_mec.twin), the mission planner's ``plan`` (gcs_mec.planner.make_planner), the one detour -> waypoints conversion
(gcs_mec.external.guidance), the brain's retry counts (uav_firmware_sim.brain.modes) and,
in lockstep, :class:`~gcs_mec.mec.lockstep.RoundLedger`. The thin I/O shell that pumps the
endpoint and the Zenoh bus into it is :class:`gcs_mec.mec.coordinator.Coordinator`.

State is kept in small objects (gcs_mec.mec.round_state): ``RoundState`` (the round being
run), ``Fusion`` (twins, gbest, leak estimate, external slots), ``Roster`` (what is known of the
swarm's vehicles across rounds), ``RunProgress`` (schedule origin and the last score), plus
``RunTotals``, ``Evaluator``, ``MissionUploader`` and ``Registry``.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from gcs_mec.external.guidance import detour_waypoints
from link_emulator.emulator.packets import rows_of
from uav_firmware_sim.brain.modes import attempts_per_exchange, downlink_attempts, get_mode
from uav_firmware_sim.vehicle.modes import px4_mode_name

from . import lockstep as ls
from . import messages as m
from .evaluator import Evaluator, Score, external_positions, leak_estimate
from .mission_client import MissionUploader, UploadOutcome
from .registry import EXTERNAL, SWARM, Registry
from .round_state import Fusion, RoundState, Roster, RunProgress
from .support import CoordinatorConfig, RunTotals, SwarmGuidance, record_columns

__all__ = ["Fusion", "MecRounds", "Roster", "RoundOutput", "RoundState", "RunProgress"]

log = logging.getLogger(__name__)


class RoundOutput:
    """Where the core's outputs that are not frames go; the shell records them. Drops them by default."""

    def event(self, round_: int, t_sim_s: float, text: str, level: str) -> None:
        """A line for the run's event log (vehicle joined, detour accepted, ...)."""

    def detour(self, sysid: int, round_: int, t_sim_s: float, track_m: np.ndarray, items: list) -> None:
        """A detour whose upload started: its track (m, from the start cell) and mission items."""


class MecRounds:
    """The MEC's rounds for ``mission`` (see the module docstring); ``send(sysid, msg) -> bool``
    sends a frame, ``clock`` has ``sim_s()`` and ``wall_s()``, ``link_stats`` are the endpoint's
    frame counters (the UL/DL counts follow from them, docs/sitl.md)."""

    def __init__(self, mission, cfg: CoordinatorConfig, send, clock, link_stats, *, registry: Registry | None = None,
                 guidance: dict | None = None, planner=None, out: RoundOutput | None = None, external=None):
        self.mission = mission
        self.cfg = cfg
        self.mode = get_mode(cfg.mode)
        self.send = send
        self.clock = clock
        self.link_stats = link_stats
        self.planner = planner
        self.out = out or RoundOutput()
        self.registry = registry if registry is not None else Registry(cfg.sysids, timeout_s=cfg.heartbeat_timeout_s)
        self.guidance = guidance or {SWARM: SwarmGuidance(send, mission.config.geodetic_origin)}
        self.external = None
        self.evaluator = Evaluator(mission, cfg.sysids, cfg.radius_m, use_reports=self.mode.mec)
        # lockstep: no wall-clock give-up (a loaded machine would change the detours)
        self.uploader = MissionUploader(send, clock.wall_s, max_resends=None if cfg.lockstep else 5)
        self.fusion = Fusion(mission.grid, cfg.sysids, len(cfg.sysids) + cfg.external_slots, cfg.tau)
        self.totals = RunTotals()
        self.rnd = RoundState()
        self.roster = Roster()
        self.progress = RunProgress()
        if external is not None:
            self.attach_external(external)

    @property
    def grid(self):
        return self.mission.grid

    @property
    def n(self) -> int:
        return len(self.cfg.sysids)

    def attach_external(self, fleet) -> None:
        """Guide EXTERNAL-kind vehicles with ``fleet`` (a ``gcs_mec.external.ExternalFleet``)."""
        self.external = fleet
        self.guidance.setdefault(EXTERNAL, fleet)

    # ------------------------------------------------------------------ events: frames
    def on_frame(self, msg, addr) -> None:
        """One decoded frame (pymavlink message) from ``addr``."""
        obj = m.from_mavlink(msg)
        sysid = getattr(obj, "sysid", msg.get_srcSystem())
        ev = self.registry.seen(sysid, addr, self.clock.wall_s(), msg)
        if ev is not None and ev.kind != "refused":
            self._vehicle_event(ev, "INFO")
        rec = self.registry.get(sysid)
        if rec is None:
            return
        if rec.kind == EXTERNAL:
            if self.external is not None:
                self.external.on_message(msg)
            return
        self._on_swarm_frame(sysid, rec, obj)

    def _on_swarm_frame(self, sysid: int, rec, obj) -> None:
        r = self.rnd
        if isinstance(obj, m.Heartbeat):
            rec.mode = obj.custom_mode
            self.roster.modes[sysid] = px4_mode_name(obj.custom_mode)
        elif isinstance(obj, m.StateReport):
            self._on_state(obj)
        elif isinstance(obj, m.AssistRequest):
            self._on_assist(obj)
        elif isinstance(obj, m.LocatedBeacon):
            if sysid in self.fusion.index:
                self.roster.located.add(sysid)
                if r.ledger is not None and obj.round == r.k:
                    self._do(r.ledger.on_located(sysid))
        elif isinstance(obj, m.RoundDone):
            if r.ledger is not None and sysid in self.fusion.index and obj.round == r.k:
                r.dones[sysid] = obj
                self._do(r.ledger.on_done(sysid, obj.round))
        elif isinstance(obj, m.MissionRequest):
            self.uploader.on_request(obj)
        elif isinstance(obj, m.MissionAck):
            out = self.uploader.on_ack(obj)
            if out is not None:
                self._upload_done(out)

    def _on_state(self, rep: m.StateReport) -> None:
        r = self.rnd
        if rep.target != m.MEC_SYSID or rep.sysid not in self.fusion.index:
            return
        if rep.round > r.k:  # the vehicle's round started before ours: keep it for that round
            self.roster.early.setdefault(rep.round, {})[rep.sysid] = rep
            self.totals.msgs_by_type["early_SWARM_STATE"] += 1
            return
        if rep.round == r.k - 1 and self.mode.mec and self.fusion.gbest_cell is not None:
            # one round late (vehicle or MEC delayed): answer with the best-so-far, no twin sync
            self.totals.msgs_by_type["late_SWARM_STATE"] += 1
            if rep.converged:
                self.roster.located.add(rep.sysid)
            self._send_gbest([rep.sysid], round_=rep.round)
            return
        if rep.round < r.k:
            self.totals.msgs_by_type["stale_SWARM_STATE"] += 1
            log.debug("late SWARM_STATE from %d for round %d in round %d", rep.sysid, rep.round, r.k)
            return
        self.roster.reported_cell[rep.sysid] = tuple(self.grid.cell_of(np.array([rep.x_m, rep.y_m])).tolist())
        if rep.converged:
            self.roster.located.add(rep.sysid)
        if not r.reports:
            r.t_first_report_s = self.clock.sim_s()
        r.reports[rep.sysid] = rep
        if r.ledger is not None:
            self._do(r.ledger.on_upload(rep.sysid))
            return
        if r.closed and self.mode.mec:
            r.late[rep.sysid] = rep  # folded and answered with the others of this batch (fold_late)

    def _on_assist(self, req: m.AssistRequest) -> None:
        r = self.rnd
        if req.sysid not in self.fusion.index or not self.mode.obstacle_twin or req.round != r.k:
            return
        self.totals.assist_requests += 1
        r.assists[req.sysid] = req
        if r.ledger is not None:
            self._do(r.ledger.on_assist(req.sysid))
        elif r.closed:
            self._plan_detour(req)

    # ------------------------------------------------------------------ events: records, timers
    def on_records(self, cols: dict) -> None:
        """A batch of the link emulator's per-datagram records, in columns: counted at once; in
        lockstep each one then goes to the round's ledger, in order (the counts are read only
        after the batch: ``update_counts``, ``finish_round``)."""
        self.totals.count_records(cols)
        if self.rnd.ledger is not None:
            for rec in rows_of(cols):
                self._do(self.rnd.ledger.on_record(rec))

    def on_record(self, rec: dict) -> bool:
        """One of the link emulator's per-datagram records; returns whether it was delivered."""
        cols = record_columns(rec)
        self.on_records(cols)
        return bool(cols["delivered"][0])

    def update_counts(self) -> None:
        """UL/DL counters from the endpoint's frame counts and the emulator's drop records."""
        self.totals.update_link_counts(self.link_stats, self.mode.mec)

    def poll_timers(self) -> None:
        """Timer tick: mission upload resends and time-outs, external guidance, heartbeat time-outs."""
        for out in self.uploader.poll():
            self._upload_done(out)
        if self.external is not None:
            self.external.poll()  # observations reach the twins through the fleet's gbest source
        for ev in self.registry.sweep(self.clock.wall_s()):
            self._vehicle_event(ev, "WARN")

    def _vehicle_event(self, ev, level: str) -> None:
        self.log_event(f"vehicle {ev.sysid} {ev.kind}", level)
        self.roster.events.append({"sysid": ev.sysid, "event": ev.kind, "round": self.rnd.k,
                                   "t_wall_s": round(ev.t_s, 3)})

    def log_event(self, text: str, level: str = "INFO") -> None:
        """Log ``text`` and hand it to the output (the run's event log)."""
        log.info(text)
        self.out.event(max(self.rnd.k, 0), self.clock.sim_s(), text, level)

    # ------------------------------------------------------------------ the round
    def schedule(self, k: int) -> int:
        """Place round ``k`` on the schedule; returns the round that runs (real time may skip).

        Real time: round k starts at t_first + k T. An overrun of more than half a round (the MEC
        starved of CPU) skips to the current slot: the vehicles have started those rounds on their
        own clocks (lost ticks), so rounds run late with no uploads would be wasted. Lockstep: the
        round clock is the round number itself."""
        T = self.cfg.iteration_s
        r, p = self.rnd, self.progress
        if self.cfg.lockstep:
            r.k, r.lag_s, r.t0_s = k, 0.0, k * T
            return k
        if p.t_first_s is None:
            p.t_first_s = self.clock.sim_s() - k * T
        now = self.clock.sim_s()
        if now - (p.t_first_s + k * T) > 0.5 * T:
            slot = min(int((now - p.t_first_s) // T), self.cfg.max_iterations - 1)
            if slot > k:
                self.totals.rounds_skipped += slot - k
                k = slot
        r.k = k
        r.lag_s = now - (p.t_first_s + k * T)
        r.t0_s = p.t_first_s + k * T
        return k

    def start_round(self) -> None:
        """Open the scheduled round: the round tick to every live swarm vehicle, then the uploads
        that came early (real time) or the lockstep ledger."""
        r = self.rnd
        r.reports, r.assists, r.dones, r.late = {}, {}, {}, {}
        r.closed, r.open = False, True
        r.t_first_report_s = math.nan
        tick = m.to_round_tick(r.k * self.cfg.iteration_s, self.clock.wall_s())
        if self.cfg.lockstep:
            live = [v.sysid for v in self.registry.alive(SWARM) if v.sysid in self.fusion.index]
            tw = self.mission.config.twin
            r.ledger = ls.RoundLedger(r.k, live, self.mode.mec, attempts_per_exchange(self.mode, self.n, tw.retries_dt2),
                                      downlink_attempts(self.mode, self.n, tw.retries_dt2, tw.dt2_retry))
            for s in live:
                self.send(s, tick)
            return
        early = self.roster.early.pop(r.k, {})
        for old in [k for k in self.roster.early if k < r.k]:
            del self.roster.early[old]
        for v in self.registry.alive(SWARM):
            self.send(v.sysid, tick)
        for rep in early.values():
            self._on_state(rep)

    def advance(self) -> float | None:
        """Timer tick of the open round: closes the collection when due; returns the sim seconds
        until the core next needs a tick (``math.inf`` in lockstep: frames and records only), or
        None when the round is over."""
        r = self.rnd
        if r.ledger is not None:
            return None if r.ledger.complete else math.inf
        self.fold_late()
        T = self.cfg.iteration_s
        t_close, t_end = r.t0_s + self.cfg.collect_frac * T, r.t0_s + T
        now = self.clock.sim_s()
        if now >= t_end:
            return None
        if not r.closed and (now >= t_close or self._all_reported()):
            self._close()
            now = self.clock.sim_s()
            if now >= t_end:
                return None
        nxt = t_end if r.closed else min(t_close, t_end)
        return max(nxt - now, 0.0)

    def fold_late(self) -> None:
        """Fold the uploads that came after the close (dt2/rw2 retries, late vehicles) into the
        twins in one ``twin_update`` and answer each with the gbest: one fold per batch of frames,
        not one per upload (a fold costs O(n); at 1,000 vehicles per-upload folds were O(n^2) a
        round). The twins end as they would after one fold per upload (same round, own slots)."""
        r = self.rnd
        if not r.late:
            return
        late, r.late = r.late, {}
        self.fusion.fold(late, r.k)
        self._send_gbest(sorted(late))

    def lockstep_progress(self) -> tuple:
        """What the lockstep round still waits for (changes whenever it progresses)."""
        lg = self.rnd.ledger
        return (lg.open_agents(), lg.dl_pending, sum(lg.peer_seen.values())) if lg is not None else ()

    def finish_round(self, truth: dict) -> tuple[Score, dict]:
        """Close the round (if it is not), score it with the evaluator (``truth``: sysid -> ground
        truth record, never used by the algorithm); returns the score and the round's status."""
        r = self.rnd
        k = r.k
        if r.ledger is not None:
            r.t_close_s = r.t0_s
            r.ledger = None
        elif not r.closed:
            self._close()
        self.fold_late()
        r.open = False
        lost = frozenset(self.lost_sysids())  # judged over the vehicles still alive
        ext = external_positions(self.external)
        if self.cfg.lockstep:  # every agent's decision and new cell came in its SW_DONE
            sc = self.evaluator.score_decisions(k, r.dones, truth, ext)
        else:
            sc = self.evaluator.score(k, r.reports, truth, ext, lost)
        self.progress.share, self.progress.scored_round = sc.share, sc.scored_round
        self.totals.moves = self.totals.moves_reported = sc.moves
        self.update_counts()
        t = self.totals
        status = {"round": k, "share": sc.share, "ul_tx": t.ul_tx, "ul_ok": t.ul_ok, "dl_tx": t.dl_tx,
                  "dl_ok": t.dl_ok, "detours": t.detours, "drops": t.drops, "datagrams": t.datagrams,
                  "reports": len(r.reports), "alive": len(self.registry.alive()), "lost": len(lost),
                  "lag_s": round(r.lag_s, 4), "close_s": round(r.t_close_s - r.t0_s, 4),
                  "first_report_s": round(r.t_first_report_s - r.t0_s, 4) if r.reports else None}
        return sc, status

    def _expected(self) -> set[int]:
        if not self.mode.mec:
            return set()
        return {v.sysid for v in self.registry.alive(SWARM)} - self.roster.located

    def _all_reported(self) -> bool:
        if not self.mode.mec:
            return False
        exp = self._expected()
        return bool(exp) and exp.issubset(self.rnd.reports) or not exp

    def _close(self) -> None:
        r = self.rnd
        r.closed = True
        r.t_close_s = self.clock.sim_s()
        if not self.mode.mec:
            return
        self.fusion.fold(r.reports, r.k)
        self._send_gbest(sorted(r.reports))  # DL only to agents whose upload arrived
        for req in ([] if self.cfg.lockstep else r.assists.values()):
            self._plan_detour(req)

    def _do(self, commands) -> None:
        """Carry out the lockstep ledger's commands (gcs_mec.mec.lockstep)."""
        r = self.rnd
        for cmd, s in commands:
            if cmd == ls.CLOSE:
                self._close()
            elif cmd == ls.GBEST:
                self._send_gbest([s])
            elif cmd in (ls.RETRY, ls.END):  # END in p2p: with the count of peer copies on their way
                n_peer = r.ledger.peer_delivered[s] if r.ledger is not None and not self.mode.mec else 0
                self.send(s, m.to_round_control(m.RETRY_NAME if cmd == ls.RETRY else m.END_NAME, r.k, n_peer))
            elif cmd == ls.PLAN:
                req = r.assists.get(s)
                started = req is not None and self._plan_detour(req)
                if not started and r.ledger is not None:
                    self._do(r.ledger.on_detour(s, False))

    def _send_gbest(self, sysids, round_: int | None = None) -> None:
        f = self.fusion
        if f.gbest_cell is None:
            return
        round_ = self.rnd.k if round_ is None else round_
        g_m = self.grid.center_m(f.gbest_cell)
        for s in sysids:
            rec = self.registry.get(s)
            guide = self.guidance.get(rec.kind) if rec is not None else None
            if guide is not None:
                guide.send_gbest(s, round_, g_m, f.gbest_d, f.estimate_m)

    # ------------------------------------------------------------------ external vehicles
    def external_gbest(self, rep: m.StateReport) -> tuple[np.ndarray, float, bool]:
        """ExternalFleet gbest source: fold an external vehicle's observation into the twins
        (its own slot, taken at its first report), return the twins' gbest."""
        f = self.fusion
        slot, new = f.external_slot(rep.sysid)
        if new and slot < 0:
            log.warning("no twin slot left for external vehicle %d; it flies the swarm's gbest only", rep.sysid)
        elif new:
            self.log_event(f"external vehicle {rep.sysid} in twin slot {slot}")
        if slot >= 0:
            self.totals.external_reports += 1
            f.fold({rep.sysid: rep}, self.rnd.k)
        if f.gbest_cell is None:
            return np.zeros(2, np.int64), math.inf, False
        return np.asarray(f.gbest_cell), float(f.gbest_d), True

    # ------------------------------------------------------------------ detours
    def _plan_detour(self, req: m.AssistRequest) -> bool:
        """Plan toward gbest and start the mission upload; False when no upload was started."""
        gbest = self.fusion.gbest_cell
        if self.planner is None or gbest is None or req.sysid not in self.rnd.reports:
            return False
        if req.sysid in self.uploader.active:  # its previous detour is still being uploaded: let it finish
            self.totals.detours_busy += 1
            return False
        if not self.cfg.lockstep and not self._planner_ready():
            self._planner_unready(req.sysid)
            return False
        start = self.grid.cell_of(np.array([req.x_m, req.y_m]))
        path = self.planner.plan(start, gbest)
        if path is None or len(path) == 0:
            self.totals.detour_failures += 1
            self.log_event(f"vehicle {req.sysid}: no detour from {start.tolist()} to gbest {gbest.tolist()}", "WARN")
            return False
        self.totals.detours_planned += 1
        # the one detour -> waypoints conversion (PX4 flavour: item 0 is flown), shared with external vehicles
        items = detour_waypoints(self.mission.config.geodetic_origin, self.grid, path, self.cfg.altitude_m,
                                 m.mav.MAV_AUTOPILOT_PX4)
        self.uploader.start(req.sysid, items, tag=(self.rnd.k, path))
        track_m = np.vstack([self.grid.center_m(start)[None, :], self.grid.center_m(path)])
        self.out.detour(req.sysid, self.rnd.k, self.clock.sim_s(), track_m, items)
        return True

    def _planner_ready(self) -> bool:
        """Whether the planner answers now; one still building its roadmap (``ready()`` False,
        gcs_mec.mec.runtime.Planner) would block the round loop for seconds under load, and the
        vehicles would run those rounds alone (rounds skipped). Lockstep waits for it: there the
        round clock stops anyway, and the detours must be the batch engine's."""
        ready = getattr(self.planner, "ready", None)
        return ready is None or bool(ready())

    def _planner_unready(self, sysid: int) -> None:
        """A request not planned because the roadmap is not built yet: counted, logged once (the
        vehicle asks again after its next Traps)."""
        self.totals.detours_unready += 1
        if self.totals.detours_unready == 1:
            self.log_event(f"vehicle {sysid}: no detour yet, the planner is still building its roadmap "
                           "(requests are not planned until it is ready)", "WARN")

    def _upload_done(self, out: UploadOutcome) -> None:
        if self.rnd.ledger is not None:
            self._do(self.rnd.ledger.on_detour(out.sysid, out.ok))
        if out.ok:
            self.totals.detours += 1
            self.log_event(f"vehicle {out.sysid}: detour of {out.n_items} waypoints accepted (round {out.tag[0]})")
        else:
            self.totals.detour_failures += 1
            self.log_event(f"vehicle {out.sysid}: detour upload failed ({out.reason})", "WARN")

    # ------------------------------------------------------------------ queries
    def ready_sysids(self) -> set[int]:
        """Vehicles whose last HEARTBEAT reported GUIDED (OFFBOARD): airborne, brain running."""
        return {s for s in self.cfg.sysids if self.roster.modes.get(s) == "OFFBOARD"}

    def lost_sysids(self) -> set[int]:
        """Swarm vehicles the MEC has marked lost (timed out, not rejoined): not scored."""
        return {s for s in self.cfg.sysids
                if (r := self.registry.get(s)) is not None and not r.alive and r.timeouts > 0}

    def leak_estimate(self) -> np.ndarray:
        """Final leak estimate: multilateration on the synced twins, else the gbest cell centre."""
        return leak_estimate(self.fusion.estimate_m, self.fusion.gbest_cell, self.grid)

    def external_summary(self) -> dict[str, dict]:
        return self.evaluator.external_summary(self.external)
