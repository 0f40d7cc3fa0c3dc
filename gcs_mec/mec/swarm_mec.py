"""The swarm MEC's run: the coordinator for ``--brain`` vehicles, its ready wait, rounds and summary.

One function chain for both ways the swarm MEC runs: ``python -m gcs_mec --swarm N``
(``gcs_mec.swarm.session``: the MEC with the link emulator and vehicle hosts as its
children) and ``python -m gcs_mec serve --lockstep`` (``gcs_mec.mec.standalone``: the MEC
alone, the emulator and vehicles started elsewhere). The caller opens the endpoint, the
Zenoh bus, the planner and the recorder; :func:`swarm_coordinator` builds the
:class:`~gcs_mec.mec.coordinator.Coordinator` (the I/O shell over ``rounds.MecRounds``),
:func:`run_rounds` waits for the vehicles and runs the rounds to the convergence stop, and
:func:`finish_summary` drains the last frames and fills summary.json's round, link and
vehicle fields (the same fields in both).
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from .coordinator import Coordinator, CoordinatorConfig, MecClock
from .registry import Registry
from .runtime import PlannerUnavailable, endpoint_summary, vehicles_summary

log = logging.getLogger(__name__)

__all__ = ["SessionError", "SwarmMecConfig", "failed", "finish_summary", "run_rounds", "swarm_coordinator", "swarm_recorder",
           "wait_ready", "with_rounds_cpu"]


class SessionError(Exception):
    """The run could not be carried out (a child died, vehicles never became ready, ...)."""


def failed(summary: dict, exc: BaseException) -> BaseException:
    """Note in ``summary`` that the run ended by ``exc``; returns the error to re-raise once the
    summary is written (a planner that could not be built is a :class:`SessionError`)."""
    summary["status"] = "interrupted" if isinstance(exc, KeyboardInterrupt) else "error"
    summary["error"] = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return SessionError(str(exc)) if isinstance(exc, PlannerUnavailable) else exc


@dataclass(frozen=True)
class SwarmMecConfig:
    """What the swarm MEC needs beyond the mission (the rest is the mission's own)."""

    mode: str
    n_agents: int  # the swarm's vehicles: system ids 1..n_agents
    speedup: float = 10.0  # the MEC clock (the vehicles' sim rate; lockstep rounds do not wait for it)
    max_iterations: int | None = None  # None: the mission's convergence.max_iterations
    tau: int = 0
    ready_timeout_s: float = 60.0
    ready_grace_s: float = 3.0  # start without vehicles still unheard this long after the first is ready
    heartbeat_timeout_s: float = 5.0  # wall: a vehicle silent this long is lost
    lockstep: bool = False
    external_slots: int = 0  # twin slots for external vehicles (--swarm --listen)
    max_vehicles: int | None = None  # admission cap (None: no cap)

    @property
    def sysids(self) -> tuple[int, ...]:
        return tuple(range(1, self.n_agents + 1))

    def coordinator_config(self, mission) -> CoordinatorConfig:
        c = mission.config
        return CoordinatorConfig(mode=self.mode, sysids=self.sysids, iteration_s=c.motion.iteration_s,
                                 max_iterations=self.max_iterations or c.convergence.max_iterations,
                                 threshold=c.convergence.threshold, radius_m=c.convergence.radius_m,
                                 altitude_m=c.motion.altitude_m, tau=self.tau, ready_timeout_s=self.ready_timeout_s,
                                 ready_grace_s=self.ready_grace_s, heartbeat_timeout_s=self.heartbeat_timeout_s,
                                 external_slots=self.external_slots,
                                 lockstep=self.lockstep)


def swarm_coordinator(mission, cfg: SwarmMecConfig, endpoint, *, bus=None, planner=None, recorder=None,
                      wpl_dir: Path | None = None, on_status=None, admit=None) -> Coordinator:
    """The swarm MEC's coordinator on ``endpoint`` (and ``bus``); ``admit`` is the registry's
    admission policy (``Registry``; None: expected sysids are swarm vehicles, others external)."""
    ccfg = cfg.coordinator_config(mission)
    registry = Registry(ccfg.sysids, timeout_s=ccfg.heartbeat_timeout_s, max_vehicles=cfg.max_vehicles, admit=admit)
    return Coordinator(mission, ccfg, endpoint, MecClock(cfg.speedup), bus=bus, planner=planner, recorder=recorder,
                       wpl_dir=wpl_dir, on_status=on_status, registry=registry)


def swarm_recorder(path: Path, mission, run_id: str, viewer=None):
    """The swarm run's run.rrd (``RunRecorder``), with the mission's uplink PER layer when it has one."""
    from gcs_mec.recording.rerun_log import RunRecorder
    from link_emulator.per_map import per_map

    per = None
    try:
        per = per_map(mission, "ul")
    except Exception as exc:  # the map layer is optional, the run is not
        log.warning("no PER layer: %s", exc)
    return RunRecorder(path, mission, run_id, per, viewer=viewer)


def run_rounds(coord: Coordinator, summary: dict, stop: threading.Event, *, t_start: float,
               check: Callable[[], None] | None = None, first_round: int = 0, resumed: bool = False,
               usage: Callable[[], dict] | None = None) -> None:
    """Wait until every vehicle is ready (not when ``resumed``), then run the rounds to the
    convergence threshold, max iterations or ``stop``; the outcome goes into ``summary``.
    ``check()`` (the children's health) runs while waiting and every 10 rounds; ``usage()``
    (CPU by process) is read before and after the rounds."""
    summary["status"] = "waiting for vehicles"
    ready = resumed or wait_ready(coord, stop, check)
    if not ready and not stop.is_set():
        sysids = coord.cfg.sysids
        missing = [s for s in sysids if s not in coord.ready_sysids()] or [sysids[0]]
        raise SessionError(f"{len(missing)} of {len(sysids)} vehicles not ready in GUIDED after "
                           f"{coord.cfg.ready_timeout_s:g} s (first missing sysid {missing[0]})")
    summary.setdefault("startup_s", {})["ready"] = round(time.monotonic() - t_start, 3)
    summary["status"] = "running"
    cpu_at_rounds = usage() if usage is not None else {}  # CPU over the rounds alone (no start-up)
    rx_at_rounds = Counter(coord.endpoint.stats.rx_by_type)
    t_rounds = time.monotonic()
    result = {"converged": False, "iterations": 0, "conv_fraction": 0.0, "interrupted": True}
    if ready:
        result = coord.run(stop, check=check, first_round=first_round)
    summary["rounds_wall_s"] = round(time.monotonic() - t_rounds, 3)
    summary["rounds_per_s"] = round(result["iterations"] / max(summary["rounds_wall_s"], 1e-9), 2)
    summary.update(result)
    summary["telemetry_rx_hz"] = telemetry_rates(coord, rx_at_rounds, summary["rounds_wall_s"])
    summary["status"] = "interrupted" if result.get("interrupted") else "completed"
    if usage is not None:
        summary["processes"] = with_rounds_cpu(usage(), cpu_at_rounds, summary["rounds_wall_s"])


def wait_ready(coord: Coordinator, stop: threading.Event, check: Callable[[], None] | None = None) -> bool:
    """Until every expected vehicle is ready (``Coordinator.wait_ready``), calling ``check()``
    each second; False at the ready time-out or ``stop``."""
    deadline = time.monotonic() + coord.cfg.ready_timeout_s
    while not stop.is_set() and time.monotonic() < deadline:
        if check is not None:
            check()
        if coord.wait_ready(_Until(stop, min(deadline, time.monotonic() + 1.0))):
            return True
    return False


class _Until:
    """A stop flag that also trips at a deadline (lets the caller check the children)."""

    def __init__(self, stop: threading.Event, deadline: float):
        self.stop = stop
        self.deadline = deadline

    def is_set(self) -> bool:
        return self.stop.is_set() or time.monotonic() >= self.deadline


TELEMETRY = ("HEARTBEAT", "GLOBAL_POSITION_INT")  # the streams a --swarm vehicle keeps on (1 Hz each)


def telemetry_rates(coord: Coordinator, rx_at_rounds: Counter, rounds_wall_s: float) -> dict:
    """Telemetry frames the MEC received over the rounds alone, per vehicle and wall second, by
    message (``summary.json["telemetry_rx_hz"]``): a host short of CPU keeps the round lag but
    sends its streams late, so these fall below the vehicles' 1 Hz (less the PER's losses)."""
    n = max(len(coord.cfg.sysids), 1)
    rx = coord.endpoint.stats.rx_by_type
    wall = max(rounds_wall_s, 1e-9)
    return {m: round((rx.get(m, 0) - rx_at_rounds.get(m, 0)) / wall / n, 3) for m in TELEMETRY}


def with_rounds_cpu(end: dict, start: dict, rounds_wall_s: float) -> dict:
    """``end`` (CPU by process) with each process's ``rounds_cpu_percent``: its CPU over the
    rounds alone (the start-up, roadmap build and take-off left out), in % of one core."""
    for name, rec in end.items():
        if "cpu_s" in rec and "cpu_s" in start.get(name, {}):
            rec["rounds_cpu_percent"] = round(100.0 * (rec["cpu_s"] - start[name]["cpu_s"]) / max(rounds_wall_s, 1e-9), 1)
    return end


def finish_summary(summary: dict, coord: Coordinator, mission, run_dir: Path, recorder) -> None:
    """Take what arrived after the rounds (no timers: live vehicles must not be swept as lost
    while the run stops), write ``rounds.jsonl`` and fill the summary's counts."""
    try:
        coord.flush_recording()  # a lockstep run that stopped early: its last round too
        coord.pump(0.0, timers=False)
    except Exception:  # noqa: BLE001 - the summary matters more than the last frames
        pass
    try:
        with open(run_dir / "rounds.jsonl", "w") as f:
            for h in coord.history:
                f.write(json.dumps(h) + "\n")
    except OSError as exc:
        log.warning("cannot write rounds.jsonl: %s", exc)
    t = getattr(coord, "final_totals", None) or coord.totals
    est = coord.leak_estimate()
    leak = np.asarray(mission.config.leak.position_m, float)
    err = float(np.hypot(*(est - leak))) if np.all(np.isfinite(est)) else math.nan
    summary.setdefault("converged", False)
    summary.setdefault("iterations", max(coord.round + 1, 0))
    summary.setdefault("conv_fraction", coord.share)
    summary.update({
        "moves": t.moves, "moves_reported": t.moves_reported, "ul_tx": t.ul_tx, "dl_tx": t.dl_tx, "ul_ok": t.ul_ok,
        "dl_ok": t.dl_ok, "detours": t.detours, "detours_planned": t.detours_planned,
        "detour_failures": t.detour_failures, "assist_requests": t.assist_requests, "dropped": t.drops,
        "datagrams": t.datagrams,
        "datagrams_per_s": round(t.datagrams / summary["rounds_wall_s"], 1) if summary.get("rounds_wall_s") else None,
        "leak_estimate": [float(est[0]), float(est[1])], "leak_error_m": err,
        "rrd": str(run_dir / "run.rrd") if recorder is not None else None,
        "msgs_by_type": dict(sorted(t.msgs_by_type.items())),
        "detours_busy": t.detours_busy, "detours_unready": t.detours_unready,
        "rounds_skipped": t.rounds_skipped, "external_reports": t.external_reports,
        "external_vehicles": coord.external_summary(),
        "mec_endpoint": endpoint_summary(coord.endpoint),
        "networks": getattr(coord.endpoint, "networks_summary", list)(),  # several MAVLink networks (> 250)
        "vehicles": vehicles_summary(coord.registry),
        "admission": coord.registry.admission_summary(),
        "vehicle_loss": _loss_summary(coord),
        "ready_sim_s": coord.ready_s,
        "round_lag_s": _quantiles([h.get("lag_s", 0.0) for h in coord.history]),
        "round_close_s": _quantiles([h.get("close_s", 0.0) for h in coord.history]),
        "truth_vehicles": len(coord.bus.truth) if coord.bus is not None else 0,
    })


def _quantiles(xs) -> dict:
    if not xs:
        return {}
    a = np.asarray(xs, float)
    return {"p50": round(float(np.median(a)), 4), "p90": round(float(np.quantile(a, 0.9)), 4),
            "p99": round(float(np.quantile(a, 0.99)), 4), "max": round(float(a.max()), 4)}


def _loss_summary(coord: Coordinator) -> dict:
    """Vehicles the MEC marked lost (and when), those still lost at the end, and rejoins."""
    ev = coord.vehicle_events
    lost_ever = sorted({e["sysid"] for e in ev if e["event"] == "timed_out"})
    lost_now = sorted(coord.lost_sysids())
    return {"lost": len(lost_ever), "lost_at_end": lost_now, "judged_over": coord.n - len(lost_now),
            "timed_out": [e for e in ev if e["event"] == "timed_out"],
            "rejoined": [e for e in ev if e["event"] == "rejoined"]}
