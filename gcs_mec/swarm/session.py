"""One SITL run end to end: MEC endpoint + children + rounds + records -> summary dict.

``run_session(opts, stop, on_status)`` never prints; it always (normal end, error,
``stop`` set by a signal) stops the children, closes the recordings and writes
``summary.json`` in the run folder before returning or re-raising.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from uav_firmware_sim.brain.modes import get_mode
from gcs_mec.mec.runtime import (Planner, PlannerUnavailable, RunFolder, endpoint_summary, vehicles_summary,
                                 write_detour_file)
from gcs_mec.mec.endpoint import MavEndpoint
from gcs_mec.mec.zenoh_bus import MecBus
from gcs_mec.recording.tlog import TlogWriter
from gcs_mec.mec.endpoint import parse_udp_url
from gcs_mec.mec.registry import Registry
from gcs_mec.swarm.orchestrator import Orchestrator, StackConfig
from gcs_mec.swarm.faults import FaultOptions, link_fault_summary
from uav_firmware_sim.signing import FrameGate, SigningConfig
from gcs_mec.swarm.resume import SwarmJournal, options_of
from missions.lease import LeaseKeeper
from missions.profiles import profile_of

log = logging.getLogger(__name__)


class SessionError(Exception):
    """The run could not be carried out (a child died, vehicles never became ready, ...)."""



def _port_of(endpoint: str) -> int:
    """The port of a Zenoh endpoint ``tcp/HOST:PORT``."""
    return int(endpoint.rsplit(":", 1)[1])

@dataclass(frozen=True)
class SessionOptions:
    mission: object  # missions.Mission
    mode: str
    n_agents: int
    seed: int = 0
    run: int = 0  # Monte Carlo run index (the sweep row's run)
    speedup: float = 10.0
    max_iterations: int | None = None
    tau: int = 0
    log_dir: Path = Path("logs")
    run_id: str | None = None
    per: float | None = None
    no_latency: bool = False
    vehicles_per_host: int = 100
    mec_port: int = 0  # 0: a free port
    rerun: bool = True
    ready_timeout_s: float = 60.0
    listen: str | None = None  # udpin:HOST:PORT: the MEC's endpoint also admits external vehicles there
    signing: object = None  # uav_firmware_sim.signing.SigningConfig (None: signing off)
    external_slots: int = 16  # twin slots for external vehicles (with listen)
    lockstep: bool = False  # rounds end when settled (gcs_mec.mec.lockstep), not on the clock
    viewer: object = None  # gcs_mec.recording.rerun_sinks.ViewerOptions: live Rerun viewer (--spawn / --connect)
    faults: object = None  # gcs_mec.swarm.faults.FaultOptions: flood limits and blackouts (None: defaults)
    max_vehicles: int | None = None  # admission cap (default n_agents, + external_slots with listen)
    resume: bool = False  # continue the run in log_dir/run_id from its journal (docs/faults.md)
    orphan_timeout_s: float = 60.0  # the children stop this long after the MEC's lease was last renewed
    profile: str | None = None  # rule profile applied to the mission (already applied to ``mission``)


def run_session(opts: SessionOptions, stop: threading.Event, on_status=None) -> dict:
    """Run the stack; returns the summary (also written to ``<run>/summary.json``)."""
    t_start = time.monotonic()
    mission = opts.mission
    cfg = mission.config
    mode = get_mode(opts.mode)
    folder = RunFolder(opts.log_dir, opts.run_id, f"{opts.mode}_n{opts.n_agents}_s{opts.seed}")
    run_id, run_dir = folder.run_id, folder.path
    sysids = tuple(range(1, opts.n_agents + 1))
    summary: dict = {"run_id": run_id, "mode": opts.mode, "n_agents": opts.n_agents, "seed": opts.seed, "run": opts.run,
                     "mission": str(mission.path), "speedup": opts.speedup, "tau": opts.tau,
                     "per_override": opts.per, "latency": not opts.no_latency, "lockstep": opts.lockstep, "profile": profile_of(mission),
                     "status": "starting"}
    endpoint = bus = recorder = orch = coord = planner = journal = lease = tlog = None
    error: BaseException | None = None
    signing = opts.signing or SigningConfig()
    gate = FrameGate(signing, name="mec")
    summary["signing"] = signing.describe()
    try:
        # --- crash journal (gcs_mec.swarm.resume): opened first, so a resume cuts the tlogs back
        journal = SwarmJournal(run_dir, options_of(opts), opts.resume)
        lease = LeaseKeeper(run_dir / "proc" / "mec.lease")
        old_stack = journal.stack()
        # ---
        tlog = TlogWriter(run_dir / "tlog")
        address = parse_udp_url(opts.listen) if opts.listen else ("127.0.0.1", opts.mec_port)
        if old_stack is not None:
            address = (address[0], old_stack["mec_port"])  # the emulator sends to the MEC's old port
        faults = opts.faults or FaultOptions()
        endpoint = journal.wrap_endpoint(MavEndpoint(address, tap=tlog.tap, gate=gate,
                                                     flood=faults.mec_guard(opts.speedup, bool(opts.listen), opts.lockstep)))
        log.info("MEC endpoint %s:%d (%s)", *endpoint.address, signing.describe())
        stack = StackConfig(mission_path=mission.path, run_id=run_id, n_agents=opts.n_agents, mode=opts.mode,
                            seed=opts.seed, speedup=opts.speedup, mec_port=endpoint.address[1],
                            zenoh_port=old_stack["zenoh_port"] if old_stack else 0,  # 0: ports from the OS
                            mec_zenoh_port=old_stack["mec_zenoh_port"] if old_stack else 0,
                            secret_env=signing.child_env(), orphan_timeout_s=opts.orphan_timeout_s,
                            mec_host="127.0.0.1" if endpoint.address[0] in ("0.0.0.0", "") else endpoint.address[0],
                            require_signing=signing.require,
                            proc_dir=run_dir / "proc", mode_index=mode.index, tau=opts.tau, run=opts.run, per=opts.per,
                            no_latency=opts.no_latency, vehicles_per_host=opts.vehicles_per_host, lockstep=opts.lockstep,
                            profile=opts.profile,
                            emulator_args=faults.emulator_args(opts.lockstep),
                            tick_hz=min(200.0, max(50.0, 20.0 * opts.speedup / cfg.motion.iteration_s)),
                            truth_hz=min(20.0, max(5.0, 1.0 * opts.speedup / cfg.motion.iteration_s)))
        orch = Orchestrator(stack)
        marks = summary.setdefault("startup_s", {})
        if journal.resuming:
            journal.adopt(orch)  # the dead MEC's emulator and hosts, still running
        else:
            journal.save_stack(stack)
            orch.start(wait=False)  # the emulator boots while the MEC builds its planner and recorder
        from gcs_mec.mec.coordinator import Coordinator, CoordinatorConfig, MecClock  # imported while it boots
        planner = Planner(mission, background=True) if mode.obstacle_twin else None  # roadmap built meanwhile
        if opts.rerun:
            from gcs_mec.recording.rerun_log import RunRecorder
            from link_emulator.per_map import per_map

            per = None
            try:
                per = per_map(mission, "ul")
            except Exception as exc:  # the map layer is optional, the run is not
                log.warning("no PER layer: %s", exc)
            recorder = RunRecorder(journal.rrd_path(), mission, run_id, per, viewer=opts.viewer)
        marks["recorder"] = round(time.monotonic() - t_start, 3)
        if not journal.resuming:
            orch.wait_emulator()
        marks["emulator"] = round(time.monotonic() - t_start, 3)
        bus = MecBus(run_id, connect=[orch.zenoh_endpoint], listen=[stack.mec_zenoh_endpoint])
        if not journal.resuming:
            orch.mec_zenoh_endpoint = bus.locators()[0]
            stack = replace(stack, zenoh_port=_port_of(orch.zenoh_endpoint), mec_zenoh_port=_port_of(orch.mec_zenoh_endpoint))
            journal.save_stack(stack)  # the ports the OS gave: a --resume rebinds them
            orch.start_vehicles()
            journal.save_children(orch)
        ccfg = CoordinatorConfig(mode=opts.mode, sysids=sysids, iteration_s=cfg.motion.iteration_s,
                                 max_iterations=opts.max_iterations or cfg.convergence.max_iterations,
                                 threshold=cfg.convergence.threshold, radius_m=cfg.convergence.radius_m,
                                 altitude_m=cfg.motion.altitude_m, tau=opts.tau, ready_timeout_s=opts.ready_timeout_s,
                                 external_slots=opts.external_slots if opts.listen else 0, lockstep=opts.lockstep)
        cap = opts.max_vehicles or opts.n_agents + (opts.external_slots if opts.listen else 0)
        registry = Registry(sysids, timeout_s=ccfg.heartbeat_timeout_s, max_vehicles=cap)
        coord = Coordinator(mission, ccfg, endpoint, MecClock(opts.speedup), bus=bus, planner=planner,
                            recorder=recorder, wpl_dir=run_dir / "detours", on_status=on_status, registry=registry)
        if opts.listen:
            coord.core.attach_external(_external_fleet(coord, mission, endpoint, planner, opts, run_dir))
        if journal.last is not None and planner is not None:
            planner.join(60.0)  # resumed: no ready phase hides the roadmap build, and a round must not wait for it
        first_round = journal.attach(coord, tlog)  # commits every round; on resume restores the state
        summary["status"] = "waiting for vehicles"
        ready = journal.last is not None or _wait_ready(coord, orch, stop)
        if not ready and not stop.is_set():
            missing = [s for s in sysids if s not in coord.ready_sysids()] or [sysids[0]]
            raise SessionError(f"{len(missing)} of {len(sysids)} vehicles not ready in GUIDED after "
                               f"{opts.ready_timeout_s:g} s (first missing sysid {missing[0]})")
        marks["ready"] = round(time.monotonic() - t_start, 3)
        summary["status"] = "running"
        cpu_at_rounds = orch.resource_usage()  # CPU of each process over the rounds alone (no start-up)
        t_rounds = time.monotonic()
        result = {"converged": False, "iterations": 0, "conv_fraction": 0.0, "interrupted": True}
        if ready:
            result = coord.run(stop, check=orch.check, first_round=first_round)
        summary["rounds_wall_s"] = round(time.monotonic() - t_rounds, 3)
        summary["rounds_per_s"] = round(result["iterations"] / max(summary["rounds_wall_s"], 1e-9), 2)
        summary.update(result)
        summary["status"] = "interrupted" if result.get("interrupted") else "completed"
        summary["processes"] = _with_rounds_cpu(orch.resource_usage(), cpu_at_rounds, summary["rounds_wall_s"])
    except BaseException as exc:  # noqa: BLE001 - summarised, then re-raised
        error = SessionError(str(exc)) if isinstance(exc, PlannerUnavailable) else exc
        summary["status"] = "interrupted" if isinstance(exc, KeyboardInterrupt) else "error"
        summary["error"] = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    finally:
        t_end = time.monotonic()
        ends = summary.setdefault("shutdown_s", {})  # wall s from the last round: children stopped, files closed
        if orch is not None:
            if "processes" not in summary:
                try:
                    summary["processes"] = orch.resource_usage()
                except Exception:
                    pass
            orch.stop()
            ends["children"] = round(time.monotonic() - t_end, 3)
        if coord is not None:
            try:
                coord.flush_recording()  # a lockstep run that stopped early: its last round too
                coord.pump(0.0, timers=False)  # the children are gone: no registry sweep now
            except Exception:
                pass
            _fill_summary(summary, coord, mission, run_dir, recorder)
            if journal is not None and journal.resuming:
                summary["resumes"] = journal.summary()
        if planner is not None:
            planner.join(None)  # never leave OMPL running while the interpreter exits (it aborts); the
            #   build is a fixed vertex count, so it ends (30 s was too short on a loaded machine)
        for closer in (recorder, bus, endpoint, tlog, journal, lease):
            if closer is not None:
                try:
                    closer.close()
                except Exception as exc:
                    log.warning("close failed: %s", exc)
        ends["closed"] = round(time.monotonic() - t_end, 3)
        summary["wall_s"] = round(time.monotonic() - t_start, 3)
        stats_file = run_dir / "link_stats.json"
        if stats_file.exists():
            summary["link_stats_file"] = str(stats_file)
            summary["link_faults"] = link_fault_summary(stats_file)
        summary["tlogs"] = [str(p) for p in tlog.files()] if tlog is not None else []
        summary["signing_gate"] = gate.summary()
        folder.finish(summary)
    if error is not None:
        try:
            error.summary = summary  # the CLI still writes --json
        except AttributeError:
            pass
        raise error
    return summary


def _external_fleet(coord, mission, endpoint, planner, opts: SessionOptions, run_dir: Path):
    """External (standard MAVLink) vehicles beside the swarm: guided by gcs_mec.external, their
    observations folded into the coordinator's twins (``Coordinator.external_gbest``)."""
    from gcs_mec.external import ExternalFleet, GuidanceConfig

    guidance = GuidanceConfig(obstacle_twin=get_mode(opts.mode).obstacle_twin, altitude_m=mission.config.motion.altitude_m)
    return ExternalFleet(mission, endpoint.send, time.monotonic, guidance, planner=planner, seed=opts.seed,
                         gbest_source=coord.external_gbest,
                         on_detour=lambda s, k, pts: write_detour_file(run_dir / "detours", mission, s, k, pts))


def _wait_ready(coord, orch, stop) -> bool:
    deadline = time.monotonic() + coord.cfg.ready_timeout_s
    while not stop.is_set() and time.monotonic() < deadline:
        orch.check()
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


def _quantiles(xs) -> dict:
    if not xs:
        return {}
    a = np.asarray(xs, float)
    return {"p50": round(float(np.median(a)), 4), "p90": round(float(np.quantile(a, 0.9)), 4),
            "p99": round(float(np.quantile(a, 0.99)), 4), "max": round(float(a.max()), 4)}


def _with_rounds_cpu(end: dict, start: dict, rounds_wall_s: float) -> dict:
    """``end`` (Orchestrator.resource_usage) with each process's ``rounds_cpu_percent``: its CPU
    over the rounds alone (the start-up, roadmap build and take-off left out), in % of one core."""
    for name, rec in end.items():
        if "cpu_s" in rec and "cpu_s" in start.get(name, {}):
            rec["rounds_cpu_percent"] = round(100.0 * (rec["cpu_s"] - start[name]["cpu_s"]) / max(rounds_wall_s, 1e-9), 1)
    return end


def _loss_summary(coord) -> dict:
    """Vehicles the MEC marked lost (and when), those still lost at the end, and rejoins."""
    ev = coord.vehicle_events
    lost_ever = sorted({e["sysid"] for e in ev if e["event"] == "timed_out"})
    lost_now = sorted(coord.lost_sysids())
    return {"lost": len(lost_ever), "lost_at_end": lost_now, "judged_over": coord.n - len(lost_now),
            "timed_out": [e for e in ev if e["event"] == "timed_out"],
            "rejoined": [e for e in ev if e["event"] == "rejoined"]}


def _fill_summary(summary: dict, coord, mission, run_dir: Path, recorder) -> None:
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
        "detours_busy": t.detours_busy, "rounds_skipped": t.rounds_skipped, "external_reports": t.external_reports,
        "external_vehicles": coord.external_summary(),
        "mec_endpoint": endpoint_summary(coord.endpoint),
        "vehicles": vehicles_summary(coord.registry),
        "admission": coord.registry.admission_summary(),
        "vehicle_loss": _loss_summary(coord),
        "ready_sim_s": coord.ready_s,
        "round_lag_s": _quantiles([h.get("lag_s", 0.0) for h in coord.history]),
        "round_close_s": _quantiles([h.get("close_s", 0.0) for h in coord.history]),
        "truth_vehicles": len(coord.bus.truth) if coord.bus is not None else 0,
    })
