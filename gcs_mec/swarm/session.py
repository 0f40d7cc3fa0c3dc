"""One SITL run end to end: MEC endpoint + children + rounds + records -> summary dict.

``run_session(opts, stop, on_status)`` never prints; it always (normal end, error,
``stop`` set by a signal) stops the children, closes the recordings and writes
``summary.json`` in the run folder before returning or re-raising.
"""

from __future__ import annotations

import importlib
import json
import logging
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

from uav_firmware_sim.brain.modes import get_mode
from gcs_mec.mec.runtime import Planner, RunFolder, write_detour_file
from gcs_mec.mec.endpoint import MavEndpoint
from gcs_mec.mec.networks import NetworkEndpoints
from link_emulator.emulator.config import NetworkLayout
from gcs_mec.mec.swarm_mec import (SessionError, SwarmMecConfig, failed, finish_summary, run_rounds,
                                   swarm_coordinator, swarm_recorder)
from gcs_mec.mec.zenoh_bus import MecBus
from gcs_mec.recording.tlog import TlogWriter
from gcs_mec.mec.endpoint import parse_udp_url
from gcs_mec.swarm.orchestrator import Orchestrator, StackConfig
from gcs_mec.swarm.faults import FaultOptions, link_fault_summary
from uav_firmware_sim.signing import FrameGate, SigningConfig
from gcs_mec.swarm.resume import SwarmJournal, options_of
from missions.lease import LeaseKeeper
from missions.profiles import profile_of

log = logging.getLogger(__name__)


__all__ = ["SessionError", "SessionOptions", "run_session"]  # SessionError: gcs_mec.mec.swarm_mec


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
    threshold: float | None = None  # --threshold (already applied to ``mission``; journaled for --resume)
    prefetch: tuple[str, ...] = ()  # modules imported in the background once the rounds end (the report's)
    emulator_rt_priority: int = 0  # > 0: the link emulator under SCHED_RR at this priority (its --rt-priority)


LATE_RELEASE_WARN_MS = 25.0  # a p99 above this (several times the default delay of 5-7 ms) is the cores', worth a
# line; a short run's start-up alone reaches 10-15 ms


def release_lateness(link_stats_file: Path, warn: bool = True) -> dict | None:
    """summary.json ``link_release_late_ms``: how late the emulator's releases left against their
    modelled time (p50 / p99 / p99.9 / max, its ``timing``); None if unreadable. ``warn``: a p99
    above LATE_RELEASE_WARN_MS is logged with the remedy (docs/link-emulator.md)."""
    try:
        timing = json.loads(Path(link_stats_file).read_text()).get("timing") or {}
        late = (timing.get("bs_edge") or timing.get("vehicle_edge") or {})["release_late"]
        out = {k: late[k] for k in ("n", "p50_ms", "p99_ms", "p999_ms", "max_ms")}
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if warn and out["n"] and out["p99_ms"] > LATE_RELEASE_WARN_MS:
        log.warning("link emulator: 1 %% of its datagrams left %.0f ms or more after their modelled time (max %.0f ms): "
                    "the cores were busy; --emulator-rt-priority 1 lets it take one at once (root, CAP_SYS_NICE "
                    "or ulimit -r)", out["p99_ms"], out["max_ms"])
    return out


def run_session(opts: SessionOptions, stop: threading.Event, on_status=None) -> dict:
    """Run the stack; returns the summary (also written to ``<run>/summary.json``)."""
    t_start = time.monotonic()
    mission = opts.mission
    cfg = mission.config
    mode = get_mode(opts.mode)
    folder = RunFolder(opts.log_dir, opts.run_id, f"{opts.mode}_n{opts.n_agents}_s{opts.seed}")
    run_id, run_dir = folder.run_id, folder.path
    summary: dict = {"run_id": run_id, "mode": opts.mode, "n_agents": opts.n_agents, "seed": opts.seed, "run": opts.run,
                     "mission": str(mission.path), "speedup": opts.speedup, "tau": opts.tau,
                     "per_override": opts.per, "latency": not opts.no_latency, "lockstep": opts.lockstep, "profile": profile_of(mission),
                     "threshold": mission.config.convergence.threshold, "status": "starting"}
    endpoint = bus = recorder = orch = coord = planner = journal = lease = tlog = None
    error: BaseException | None = None
    signing = opts.signing or SigningConfig()
    gate = FrameGate(signing, name="mec")
    gates = [gate]  # one per MAVLink network (gcs_mec.mec.networks)
    summary["signing"] = signing.describe()
    summary["emulator_rt_priority"] = opts.emulator_rt_priority
    try:
        # --- crash journal (gcs_mec.swarm.resume): opened first, so a resume cuts the tlogs back
        journal = SwarmJournal(run_dir, options_of(opts), opts.resume)
        lease = LeaseKeeper(run_dir / "proc" / "mec.lease")
        old_stack = journal.stack()
        # ---
        tlog = TlogWriter(run_dir / "tlog", flush_every=None)  # flushed by the journal's commit, every round
        address = parse_udp_url(opts.listen) if opts.listen else ("127.0.0.1", opts.mec_port)
        if old_stack is not None:
            address = (address[0], old_stack["mec_port"])  # the emulator sends to the MEC's old port
        faults = opts.faults or FaultOptions()
        endpoint = journal.wrap_endpoint(mec_endpoints(opts, address, old_stack, tlog.tap, gates, faults))
        log.info("MEC endpoint %s:%d (%s)", *endpoint.address, signing.describe())
        stack = StackConfig(mission_path=mission.path, run_id=run_id, n_agents=opts.n_agents, mode=opts.mode,
                            seed=opts.seed, speedup=opts.speedup, mec_port=endpoint.address[1],
                            mec_network_ports=tuple(a[1] for a in getattr(endpoint, "addresses", [None])[1:]),
                            zenoh_port=old_stack["zenoh_port"] if old_stack else 0,  # 0: ports from the OS
                            mec_zenoh_port=old_stack["mec_zenoh_port"] if old_stack else 0,
                            secret_env=signing.child_env(), orphan_timeout_s=opts.orphan_timeout_s,
                            mec_host="127.0.0.1" if endpoint.address[0] in ("0.0.0.0", "") else endpoint.address[0],
                            require_signing=signing.require,
                            proc_dir=run_dir / "proc", mode_index=mode.index, tau=opts.tau, run=opts.run, per=opts.per,
                            no_latency=opts.no_latency, vehicles_per_host=opts.vehicles_per_host, lockstep=opts.lockstep,
                            profile=opts.profile,
                            emulator_args=faults.emulator_args(opts.lockstep) + (
                                ("--rt-priority", str(opts.emulator_rt_priority)) if opts.emulator_rt_priority else ()),
                            tick_hz=min(200.0, max(50.0, 20.0 * opts.speedup / cfg.motion.iteration_s)),
                            truth_hz=min(20.0, max(5.0, 1.0 * opts.speedup / cfg.motion.iteration_s)))
        orch = Orchestrator(stack)
        marks = summary.setdefault("startup_s", {})
        if journal.resuming:
            journal.adopt(orch)  # the dead MEC's emulator and hosts, still running
        else:
            journal.save_stack(stack)
            orch.start(wait=False)  # the emulator boots while the MEC builds its planner and recorder,
            orch.start_vehicles(links_later=True)  # and the vehicle hosts load theirs: links once known
        planner = (Planner(mission, background=True, warm_kernels=not opts.lockstep)  # roadmap built meanwhile
                   if mode.obstacle_twin else None)
        if opts.rerun:  # Rerun's import and the map layers while the children boot
            recorder = swarm_recorder(journal.rrd_path(), mission, run_id, opts.viewer)
        marks["recorder"] = round(time.monotonic() - t_start, 3)
        if not journal.resuming:
            orch.wait_emulator()
        marks["emulator"] = round(time.monotonic() - t_start, 3)
        bus = MecBus(run_id, connect=[orch.zenoh_endpoint], listen=[stack.mec_zenoh_endpoint])
        if not journal.resuming:
            orch.mec_zenoh_endpoint = bus.locators()[0]
            stack = replace(stack, zenoh_port=_port_of(orch.zenoh_endpoint), mec_zenoh_port=_port_of(orch.mec_zenoh_endpoint))
            journal.save_stack(stack)  # the ports the OS gave: a --resume rebinds them
            orch.send_links()
            journal.save_children(orch)
        cap = opts.max_vehicles or opts.n_agents + (opts.external_slots if opts.listen else 0)
        mec_cfg = SwarmMecConfig(mode=opts.mode, n_agents=opts.n_agents, speedup=opts.speedup,
                                 max_iterations=opts.max_iterations, tau=opts.tau, ready_timeout_s=opts.ready_timeout_s,
                                 lockstep=opts.lockstep, external_slots=opts.external_slots if opts.listen else 0,
                                 max_vehicles=cap,
                                 # big swarms: hosts start seconds apart and a loaded emulator lags (unchanged to n = 100)
                                 ready_grace_s=max(3.0, 0.03 * opts.n_agents),
                                 heartbeat_timeout_s=max(5.0, 0.01 * opts.n_agents))
        coord = swarm_coordinator(mission, mec_cfg, endpoint, bus=bus, planner=planner, recorder=recorder,
                                  wpl_dir=run_dir / "detours", on_status=on_status)
        if opts.listen:
            coord.core.attach_external(_external_fleet(coord, mission, endpoint, planner, opts, run_dir))
        if journal.last is not None and planner is not None:
            planner.join(60.0)  # resumed: no ready phase hides the roadmap build, and a round must not wait for it
        first_round = journal.attach(coord, tlog)  # commits every round; on resume restores the state
        run_rounds(coord, summary, stop, t_start=t_start, check=orch.check, first_round=first_round,
                   resumed=journal.last is not None, usage=orch.resource_usage)
    except BaseException as exc:  # noqa: BLE001 - summarised, then re-raised
        error = failed(summary, exc)
    finally:
        t_end = time.monotonic()
        prefetch(opts.prefetch)  # while the children stop and the files close
        ends = summary.setdefault("shutdown_s", {})  # wall s from the last round: children stopped, files closed
        if orch is not None:
            if "processes" not in summary:
                try:
                    summary["processes"] = orch.resource_usage()
                except Exception:
                    pass
            orch.stop(grace_s=max(5.0, 0.01 * opts.n_agents))  # 1,000 vehicles: the emulator writes its stats
            ends["children"] = round(time.monotonic() - t_end, 3)
        if coord is not None:
            finish_summary(summary, coord, mission, run_dir, recorder)  # the children are gone: no sweep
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
            summary["link_release_late_ms"] = release_lateness(stats_file, warn=not (opts.lockstep or opts.emulator_rt_priority))
        summary["tlogs"] = [str(p) for p in tlog.files()] if tlog is not None else []
        summary["signing_gate"] = {r: sum(g.summary()[r] for g in gates) for r in gate.summary()}
        folder.finish(summary)
    if error is not None:
        try:
            error.summary = summary  # the CLI still writes --json
        except AttributeError:
            pass
        raise error
    return summary


_PREFETCH: list[threading.Thread] = []


def prefetch(modules: tuple[str, ...]) -> None:
    """Import ``modules`` in a daemon thread: the end-of-run report's matplotlib (~0.4 s) is
    loaded while the MEC waits for its children to stop, not after (:func:`join_prefetch`)."""
    def work() -> None:
        for name in modules:
            try:
                importlib.import_module(name)
            except Exception as exc:  # noqa: BLE001 - the importer will meet it again and report it
                log.debug("prefetch of %s failed: %s", name, exc)

    if modules:
        thread = threading.Thread(target=work, name="prefetch", daemon=True)
        thread.start()
        _PREFETCH.append(thread)


def join_prefetch() -> None:
    """Wait for the imports :func:`prefetch` started: the report needs them anyway, and draws
    its PDF in a forked child only with no other thread alive (gcs_mec.report.figure.can_fork)."""
    while _PREFETCH:
        _PREFETCH.pop().join()


def mec_endpoints(opts: SessionOptions, address, old_stack, tap, gates: list, faults):
    """The MEC's MAVLink endpoint: one MavEndpoint, or one per network above 250 vehicles
    (gcs_mec.mec.networks; a resume rebinds the old ports). ``gates`` gets each network's gate."""
    def guard():
        return faults.mec_guard(opts.speedup, bool(opts.listen), opts.lockstep)

    layout = NetworkLayout(opts.n_agents)
    if layout.count == 1:
        return MavEndpoint(address, tap=tap, gate=gates[0], flood=guard())
    old_ports = list((old_stack or {}).get("mec_network_ports") or [0] * (layout.count - 1))
    gates += [FrameGate(gates[0].config, name=f"mec{j}") for j in range(1, layout.count)]

    def make(j: int, net_tap):
        where = address if j == 0 else (address[0], old_ports[j - 1])
        return MavEndpoint(where, tap=net_tap, gate=gates[j], flood=guard())

    return NetworkEndpoints(layout, make, tap)


def _external_fleet(coord, mission, endpoint, planner, opts: SessionOptions, run_dir: Path):
    """External (standard MAVLink) vehicles beside the swarm: guided by gcs_mec.external, their
    observations folded into the coordinator's twins (``Coordinator.external_gbest``)."""
    from gcs_mec.external import ExternalFleet, GuidanceConfig

    guidance = GuidanceConfig(obstacle_twin=get_mode(opts.mode).obstacle_twin, altitude_m=mission.config.motion.altitude_m)
    return ExternalFleet(mission, endpoint.send, time.monotonic, guidance, planner=planner, seed=opts.seed,
                         gbest_source=coord.external_gbest,
                         on_detour=lambda s, k, pts: write_detour_file(run_dir / "detours", mission, s, k, pts))
