"""The MEC alone, serving vehicles it did not start (``python -m gcs_mec serve``).

Built from the MEC's own parts: ``gcs_mec.mec.endpoint.MavEndpoint`` (UDP, dialect
parsing, per-sysid addresses), ``gcs_mec.mec.registry.Registry`` (join / timeout /
rejoin), ``gcs_mec.recording.tlog``, and the runtime pieces it shares with ``--swarm``
(``gcs_mec.mec.runtime``: heartbeat, summary writer, planner, WPL detour files); signing decisions by
``uav_firmware_sim.signing.FrameGate``; standard vehicles guided by :class:`ExternalFleet`.
Run folder layout as a ``--swarm`` run: ``<log_dir>/<run_id>/{mec.log, summary.json,
tlog/<sysid>.tlog, detours/<sysid>_<round>.waypoints}``.

``serve(opts, stop, on_status)`` never prints; it returns (and writes) the summary when
``stop`` is set (Ctrl-C / SIGTERM in the CLI), closing sockets and flushing logs.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from gcs_mec.mec.endpoint import MavEndpoint, parse_udp_url
from gcs_mec.mec.flood import mec_flood_guard
from gcs_mec.mec.registry import EXTERNAL, Registry
from gcs_mec.mec.runtime import Heartbeat, Planner, RunFolder, endpoint_summary, vehicles_summary, write_detour_file
from gcs_mec.recording.tlog import TlogWriter
from missions.profiles import profile_of
from uav_firmware_sim.signing import FrameGate, SigningConfig

from .adapter import GuidanceConfig
from .resume import ServeJournal
from .fleet import ExternalFleet
from .gcs_forward import GcsOut

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ServeOptions:
    mission: object  # missions.Mission
    listen: str = "udpin:0.0.0.0:14550"
    mode: str = "dt1"
    signing: SigningConfig = field(default_factory=SigningConfig)
    log_dir: Path = Path("logs")
    run_id: str | None = None
    seed: int = 0
    guidance: GuidanceConfig | None = None  # default: from the mode and the mission
    heartbeat_timeout_s: float = 5.0
    status_period_s: float = 1.0
    gcs_out: tuple[str, ...] = ()  # ground station outputs (gcs_forward.GcsOut)
    gcs_commands: str = "guard"
    rerun: bool = True  # write run.rrd (gcs_mec.recording.fleet_recording)
    viewer: object = None  # gcs_mec.recording.rerun_sinks.ViewerOptions: live Rerun viewer
    max_vehicles: int = 64  # admission cap (docs/drop-in.md, "Admission"); also the shared twin's slots
    rate_limit_hz: float | None = None  # flood limit per source and sysid (gcs_mec.mec.flood; None: default, 0: off)
    rate_burst: float | None = None
    resume: bool = False  # continue the run in log_dir/run_id from its journal (docs/faults.md)


def _guidance_for(opts: ServeOptions) -> GuidanceConfig:
    from uav_firmware_sim.brain.modes import get_mode

    if opts.guidance is not None:
        return opts.guidance
    from gcs_mec.twin.small_fleet import config_for

    return GuidanceConfig(obstacle_twin=get_mode(opts.mode).obstacle_twin,
                          altitude_m=opts.mission.config.motion.altitude_m,
                          small_fleet=config_for("auto", mission=opts.mission))  # serve's default


def serve(opts: ServeOptions, stop: threading.Event, on_status: Callable[[dict], None] | None = None) -> dict:
    """Serve until ``stop`` is set; returns the summary (also ``<run>/summary.json``)."""
    mission = opts.mission
    guidance = _guidance_for(opts)
    folder = RunFolder(opts.log_dir, opts.run_id, f"serve_{opts.mode}")
    run_id, run_dir = folder.run_id, folder.path
    t_start = time.monotonic()
    summary: dict = {"run_id": run_id, "kind": "serve", "mode": opts.mode, "mission": str(mission.path),
                     "profile": profile_of(mission),
                     "listen": opts.listen, "signing": opts.signing.describe(), "status": "starting"}
    journal = ServeJournal(run_dir, opts.resume)  # crash journal (gcs_mec.external.resume); cuts the tlogs back
    tlog = TlogWriter(run_dir / "tlog")
    gate = FrameGate(opts.signing, name="mec")
    endpoint = None
    fleet = None
    gcs = None
    registry = Registry((), timeout_s=opts.heartbeat_timeout_s, max_vehicles=opts.max_vehicles)
    recorder = None
    try:
        endpoint = MavEndpoint(parse_udp_url(opts.listen), tap=tlog.tap, gate=gate,  # every frame, BAD_DATA too
                               flood=mec_flood_guard(1.0, opts.rate_limit_hz, opts.rate_burst, external=True))
        summary["listen_address"] = f"{endpoint.address[0]}:{endpoint.address[1]}"
        log.info("MEC serving %s on %s (%s, %s)", mission.name, summary["listen_address"], opts.mode, opts.signing.describe())
        planner = Planner(mission, background=False) if guidance.obstacle_twin else None  # built at the first detour
        recorder = _recorder(opts, run_dir, run_id)
        summary["rrd"] = str(run_dir / "run.rrd") if recorder is not None else None

        def on_detour(s, k, pts):
            write_detour_file(run_dir / "detours", mission, s, k, pts)
            if recorder is not None:
                recorder.on_detour(s, k, pts)

        fleet = ExternalFleet(mission, endpoint.send, time.monotonic, guidance, planner=planner, seed=opts.seed,
                              max_agents=opts.max_vehicles, on_detour=on_detour)
        journal.restore(fleet, registry, endpoint, time.monotonic())
        if opts.gcs_out:
            gcs = GcsOut(opts.gcs_out, endpoint, fleet.guides, opts.gcs_commands)
        summary["status"] = "serving"
        beat, next_status = Heartbeat(1.0), 0.0
        while not stop.is_set():
            for msg, addr in endpoint.poll(0.02):
                try:
                    registry.seen(msg.get_srcSystem(), addr, time.monotonic(), msg)
                    if msg.get_srcSystem() in registry:  # admitted by a HEARTBEAT; the rest is dropped
                        fleet.on_message(msg)
                        if gcs is not None:
                            gcs.on_vehicle_frame(msg)
                except Exception:  # one bad frame never stops the MEC
                    log.exception("error handling %s from sysid %d", msg.get_type(), msg.get_srcSystem())
            if gcs is not None:
                gcs.poll()
            journal.step(fleet, registry, endpoint, tlog, fleet.poll())  # a commit after each new observation
            if recorder is not None:
                recorder.sample(fleet)
            now = time.monotonic()
            registry.sweep(now)
            beat.beat(now, endpoint.send, [r.sysid for r in registry.alive(EXTERNAL)])  # autopilots see a GCS
            if on_status is not None and now >= next_status:
                next_status = now + opts.status_period_s
                on_status(_status(fleet, registry, gate))
        summary["status"] = "stopped"
    except BaseException as exc:  # noqa: BLE001 - summarised, then re-raised
        summary["status"] = "interrupted" if isinstance(exc, KeyboardInterrupt) else "error"
        summary["error"] = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise
    finally:
        summary.update(_final(fleet, registry, gate, endpoint, tlog))
        if gcs is not None:
            summary["gcs_out"] = gcs.summary()
            gcs.close()
        summary["wall_s"] = round(time.monotonic() - t_start, 3)
        for closer in (endpoint, tlog, recorder):
            if closer is not None:
                try:
                    closer.close()
                except Exception as exc:  # noqa: BLE001
                    log.warning("close failed: %s", exc)
        summary["tlogs"] = [str(p) for p in tlog.files()]
        if opts.resume:
            summary["resumes"] = journal.summary()
        journal.close()
        log.info("MEC stopped: %s", summary["status"])
        folder.finish(summary)
    return summary


def _recorder(opts: ServeOptions, run_dir: Path, run_id: str):
    """serve's run.rrd (and live viewer), or None with ``rerun=False`` or when Rerun fails to start."""
    if not opts.rerun:
        return None
    from gcs_mec.recording.fleet_recording import FleetRecorder

    try:
        return FleetRecorder(run_dir / "run.rrd", opts.mission, run_id, viewer=opts.viewer)
    except Exception as exc:  # noqa: BLE001 - the MEC serves without its recording
        log.warning("no run.rrd: %s", exc)
        return None


def _status(fleet: ExternalFleet, registry: Registry, gate: FrameGate) -> dict:
    phases: dict[str, int] = {}
    for a in fleet.agents.values():
        phases[a.phase] = phases.get(a.phase, 0) + 1
    return {"vehicles": len(registry.alive()), "phases": phases, "reports": len(fleet.reports),
            "detours": sum(a.detours_uploaded for a in fleet.agents.values()), "rejected": gate.rejected_total(),
            "accepted": gate.summary()["accepted"]}


def _final(fleet, registry, gate, endpoint, tlog) -> dict:
    out: dict = {"signing_gate": gate.summary()}
    if fleet is not None:
        out["external_vehicles"] = {str(s): st for s, st in fleet.statuses().items()}
        out["ignored_systems"] = {str(s): why for s, why in fleet.ignored.items()}
        out["reports"] = len(fleet.reports)
        out["detours"] = sum(a.detours_uploaded for a in fleet.agents.values())
        out["small_fleet"] = fleet.small.status() if fleet.small is not None else "off"
    out["vehicles"] = vehicles_summary(registry)
    out["admission"] = registry.admission_summary()
    if endpoint is not None:
        out["mec_endpoint"] = endpoint_summary(endpoint)
    return out


__all__ = ["ServeOptions", "serve"]
