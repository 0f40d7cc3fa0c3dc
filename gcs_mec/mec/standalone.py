"""The swarm MEC alone (``python -m gcs_mec serve --lockstep``): lockstep rounds for swarm-dialect
vehicles and a link emulator started elsewhere (docs/distributed.md, "SITL over several hosts").

The same MEC as a ``--swarm`` run (``gcs_mec.mec.swarm_mec``: the coordinator over
``rounds.MecRounds`` and the ``lockstep.RoundLedger``, the ready wait, the convergence stop, the
summary), without children: the vehicles (``python -m uav_firmware_sim --brain --lockstep``) and
the emulator (``python -m link_emulator --reliable-control``) are found through the explicit
UDP address (``listen``) and Zenoh endpoints (``zenoh_connect`` / ``zenoh_listen``) the user
gives. Run folder: ``<log_dir>/<run_id>/{mec.log, summary.json, rounds.jsonl, tlog/, detours/,
run.rrd}``; ``run_id`` is also the Zenoh key space ``swarm/<run_id>/...`` the emulator and the
vehicles publish in, so it must be theirs.

Lockstep needs the swarm dialect: a round settles on SWARM_STATE, SWARM_GBEST and the SW_*
round control, which standard autopilots (ArduPilot, PX4 through common.xml) do not speak.
:class:`SwarmOnlyAdmission` admits by HEARTBEAT only the run's own system ids 1..N with a
PX4-flavoured heartbeat (what ``uav_firmware_sim`` sends); every other system is refused,
counted (``admission.dropped_frames.refused``) and logged once with its reason. A standard PX4
that takes one of the swarm's ids is admitted by its HEARTBEAT but never reports ready for the
rounds, so the ready wait ends in an error naming it.

``serve_lockstep(opts, stop, on_status)`` never prints; it always closes its sockets and writes
``summary.json`` before returning (or re-raising).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from missions.profiles import profile_of
from uav_firmware_sim.brain.modes import get_mode
from uav_firmware_sim.signing import FrameGate, SigningConfig

from .endpoint import MavEndpoint, parse_udp_url
from .registry import SWARM
from .runtime import Planner, RunFolder, process_usage, write_json
from .swarm_mec import SwarmMecConfig, failed, finish_summary, run_rounds, swarm_coordinator, swarm_recorder

log = logging.getLogger(__name__)

__all__ = ["LockstepServeOptions", "SwarmOnlyAdmission", "serve_lockstep"]

MAV_AUTOPILOT_PX4 = 12  # common.xml MAV_AUTOPILOT: the heartbeat uav_firmware_sim's vehicles send


@dataclass(frozen=True)
class LockstepServeOptions:
    mission: object  # missions.Mission (profile already applied)
    n_agents: int
    run_id: str  # the run folder and the Zenoh keys swarm/<run_id>/... (the emulator's and vehicles' --run-id)
    mode: str = "dt1"
    listen: str = "udpin:0.0.0.0:14550"  # the MEC's UDP endpoint (the emulator's --mec)
    zenoh_connect: tuple[str, ...] = ()
    zenoh_listen: tuple[str, ...] = ()
    seed: int = 0  # seed, run, per, no_latency: the emulator's and vehicles' flags, for the summary
    run: int = 0
    per: float | None = None
    no_latency: bool = False
    tau: int = 0
    max_iterations: int | None = None
    speedup: float = 10.0  # the vehicles' --speedup (the MEC clock; lockstep rounds do not wait for it)
    ready_timeout_s: float = 120.0  # wall seconds for all N vehicles to be airborne in GUIDED
    log_dir: Path = Path("logs")
    signing: SigningConfig = field(default_factory=SigningConfig)
    faults: object = None  # gcs_mec.swarm.faults.FaultOptions: the MEC endpoint's flood limit (None: off in lockstep)
    rerun: bool = True
    viewer: object = None  # gcs_mec.recording.rerun_sinks.ViewerOptions
    ports_json: Path | None = None  # write {"udp": port, "zenoh": [locators]} here once bound
    profile: str | None = None


class SwarmOnlyAdmission:
    """The registry's admission policy of ``serve --lockstep``: swarm-dialect vehicles of the run only."""

    def __init__(self, expected):
        self.expected = frozenset(int(s) for s in expected)
        self.reasons: dict[int, str] = {}  # sysid -> why it was refused (logged once)

    def __call__(self, sysid: int, heartbeat) -> str | None:
        autopilot = getattr(heartbeat, "autopilot", None)
        if sysid in self.expected and autopilot == MAV_AUTOPILOT_PX4:
            return SWARM
        if sysid not in self.expected:
            why = f"not one of the run's {len(self.expected)} swarm vehicles (sysids 1..{len(self.expected)})"
        else:
            why = f"autopilot {autopilot} is not a swarm-dialect vehicle (MAV_AUTOPILOT_PX4 = {MAV_AUTOPILOT_PX4})"
        if sysid not in self.reasons:
            self.reasons[sysid] = why
            log.warning("refused sysid %d: %s; lockstep rounds need the swarm dialect (standard autopilots: "
                        "serve without --lockstep)", sysid, why)
        return None


def _base_summary(opts: LockstepServeOptions) -> dict:
    """The fields a ``--swarm`` summary opens with, from the options."""
    return {"run_id": opts.run_id, "kind": "serve_lockstep", "mode": opts.mode, "n_agents": opts.n_agents,
            "seed": opts.seed, "run": opts.run, "mission": str(opts.mission.path), "speedup": opts.speedup,
            "tau": opts.tau, "per_override": opts.per, "latency": not opts.no_latency, "lockstep": True,
            "profile": profile_of(opts.mission), "listen": opts.listen, "zenoh_connect": list(opts.zenoh_connect),
            "zenoh_listen": list(opts.zenoh_listen), "signing": opts.signing.describe(), "status": "starting"}


def serve_lockstep(opts: LockstepServeOptions, stop: threading.Event,
                   on_status: Callable[[dict], None] | None = None) -> dict:
    """Wait for the N vehicles, run the lockstep rounds to the convergence stop (or ``stop``);
    returns the summary (also ``<log_dir>/<run_id>/summary.json``)."""
    from gcs_mec.mec.zenoh_bus import MecBus
    from gcs_mec.recording.tlog import TlogWriter
    from gcs_mec.swarm.faults import FaultOptions, link_faults_of

    t_start = time.monotonic()
    mission = opts.mission
    folder = RunFolder(opts.log_dir, opts.run_id, "serve_lockstep")
    run_dir = folder.path
    summary = _base_summary(opts)
    gate = FrameGate(opts.signing, name="mec")
    endpoint = bus = recorder = coord = planner = tlog = None
    admission = SwarmOnlyAdmission(range(1, opts.n_agents + 1))
    error: BaseException | None = None
    try:
        tlog = TlogWriter(run_dir / "tlog")
        guard = (opts.faults or FaultOptions()).mec_guard(opts.speedup, external=False, lockstep=True)
        endpoint = MavEndpoint(parse_udp_url(opts.listen), tap=tlog.tap, gate=gate, flood=guard)
        planner = Planner(mission, background=True) if get_mode(opts.mode).obstacle_twin else None
        if opts.rerun:
            recorder = swarm_recorder(run_dir / "run.rrd", mission, opts.run_id, opts.viewer)
        bus = MecBus(opts.run_id, connect=opts.zenoh_connect, listen=opts.zenoh_listen)
        _announce(opts, endpoint, bus, summary)
        cfg = SwarmMecConfig(mode=opts.mode, n_agents=opts.n_agents, speedup=opts.speedup,
                             max_iterations=opts.max_iterations, tau=opts.tau, ready_timeout_s=opts.ready_timeout_s,
                             ready_grace_s=opts.ready_timeout_s, lockstep=True)  # all N, however late they join
        coord = swarm_coordinator(mission, cfg, endpoint, bus=bus, planner=planner, recorder=recorder,
                                  wpl_dir=run_dir / "detours", on_status=on_status, admit=admission)
        run_rounds(coord, summary, stop, t_start=t_start, usage=lambda: {"mec": process_usage()})
    except BaseException as exc:  # noqa: BLE001 - summarised, then re-raised
        error = failed(summary, exc)
    finally:
        if coord is not None:
            finish_summary(summary, coord, mission, run_dir, recorder)
            summary["admission"]["refused_reasons"] = {str(s): why for s, why in sorted(admission.reasons.items())}
        if bus is not None:  # the emulator's stats file is on its own host: its last link/stats record
            summary["link_stats_file"] = None
            summary["link_faults"] = link_faults_of(bus.stats) if bus.stats else None
            summary["link_config"] = _link_config(opts, bus.stats.get("config"))
        if planner is not None:
            planner.join(None)  # never leave OMPL running while the interpreter exits
        _close(recorder, bus, endpoint, tlog)
        summary["wall_s"] = round(time.monotonic() - t_start, 3)
        summary["tlogs"] = [str(p) for p in tlog.files()] if tlog is not None else []
        summary["signing_gate"] = gate.summary()
        folder.finish(summary)
    if error is not None:
        try:
            error.summary = summary
        except AttributeError:
            pass
        raise error
    return summary


def _announce(opts: LockstepServeOptions, endpoint, bus, summary: dict) -> None:
    """Record (and with ``ports_json`` write) the UDP port and Zenoh locators the MEC got."""
    host, port = endpoint.address[:2]
    locators = bus.locators() if any(e.endswith(":0") for e in opts.zenoh_listen) else list(opts.zenoh_listen)
    summary["listen_address"] = f"{host}:{port}"
    summary["zenoh_locators"] = locators
    log.info("swarm MEC (lockstep, %d vehicles, %s) on udp %s:%d, Zenoh listen %s connect %s", opts.n_agents,
             opts.mode, host, port, locators or "-", list(opts.zenoh_connect) or "-")
    if opts.ports_json is not None:
        write_json(Path(opts.ports_json), {"udp": port, "zenoh": locators})


def _link_config(opts: LockstepServeOptions, config: dict | None) -> dict:
    """The emulator's configuration (its last ``link/stats`` record) against this MEC's labels:
    a run whose emulator has another seed, PER or vehicle count is not the row the summary names."""
    if not config:
        return {"emulator": None, "mismatch": {}}
    ours = {"vehicles": opts.n_agents, "seed": opts.seed, "per_override": opts.per, "latency_enabled": not opts.no_latency}
    mismatch = {k: {"mec": v, "emulator": config.get(k)} for k, v in ours.items() if config.get(k) != v}
    if mismatch:
        log.warning("the link emulator's configuration differs from this MEC's flags: %s", mismatch)
    return {"emulator": config, "mismatch": mismatch}


def _close(*closers) -> None:
    for closer in closers:
        if closer is not None:
            try:
                closer.close()
            except Exception as exc:  # noqa: BLE001
                log.warning("close failed: %s", exc)
