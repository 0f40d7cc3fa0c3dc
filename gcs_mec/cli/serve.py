"""``python -m gcs_mec serve``: the MEC alone, a MAVLink endpoint for vehicles it did not start.

Standard autopilots (ArduPilot, PX4, MAVSDK servers, real vehicles through mavlink-router)
that send to ``--listen`` are guided with common.xml (docs/drop-in.md).
Runs until Ctrl-C / SIGTERM, then writes ``<log-dir>/<run>/summary.json`` and exits 0
(2 on bad input, 1 on a run error). Keys: ``--signing-key-file`` or $SWARM_SIGNING_KEY,
never on the command line. ``--lockstep --vehicles N``: the swarm MEC's lockstep rounds for
swarm-dialect vehicles instead (``gcs_mec.cli.serve_lockstep``).
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from pathlib import Path

from uav_firmware_sim.brain.modes import MODES
from gcs_mec.cli.serve_lockstep import add_lockstep_arguments, check_lockstep, run_lockstep
from gcs_mec.cli.small_fleet_args import add_small_fleet_arguments, small_fleet_from
from gcs_mec.external.gcs_forward import add_gcs_arguments
from missions.cli import UsageError, add_profile_argument, load_mission_or_usage, number, setup_logging
from uav_firmware_sim.signing import SigningError, add_signing_arguments, config_from
from gcs_mec.recording.rerun_sinks import add_viewer_arguments, viewer_options
from gcs_mec.mec.flood import add_rate_limit_arguments


def add_arguments(parser) -> None:
    parser.add_argument("--listen", default="udpin:0.0.0.0:14550", metavar="URL",
                        help="MAVLink endpoint, udpin:HOST:PORT (default udpin:0.0.0.0:14550)")
    parser.add_argument("--mission", required=True, metavar="FILE", help="mission TOML (map, leak model, origin)")
    parser.add_argument("--mode", default="dt1", choices=sorted(m for m in MODES if m != "p2p"),
                        help="dt1/dt2: detour missions for trapped vehicles; rw1/rw2: random walk (default dt1)")
    add_profile_argument(parser)
    add_signing_arguments(parser)
    parser.add_argument("--log-dir", default="logs", metavar="DIR", help="parent of the run folder (default logs/)")
    parser.add_argument("--run-id", default=None, help="run folder name (default <UTC time>_serve_<mode>)")
    parser.add_argument("--seed", type=number(int, min_value=0), default=0, help="seed of the external agents' PSO generators (--lockstep: the emulator's and vehicles' "
                             "--seed, a summary label)")
    parser.add_argument("--no-takeoff", action="store_true",
                        help="never arm or take off; guide only vehicles already airborne")
    parser.add_argument("--virtual-leak-sensor", action="store_true",
                        help="SITL only: synthesise LEAK_D from the mission's leak for vehicles without the sensor")
    parser.add_argument("--altitude", type=number(float, min_value=0, min_inclusive=False, max_value=10_000), default=None,
                        metavar="M", help="flight altitude above home in m, > 0 (default: the mission's motion.altitude_m)")
    parser.add_argument("--max-vehicles", type=number(int, min_value=1, max_value=254), default=64, metavar="N",
                        help="admit at most N vehicles (by HEARTBEAT); one more is refused and counted (default 64)")
    add_rate_limit_arguments(parser)
    add_small_fleet_arguments(parser, default="auto")
    add_gcs_arguments(parser)  # --gcs-out URL (repeatable), --gcs-commands
    parser.add_argument("--resume", default=None, metavar="RUN_DIR",
                        help="continue the serve run in RUN_DIR from its journal after an MEC crash (docs/faults.md)")
    parser.add_argument("--no-rerun", action="store_true", help="do not write run.rrd")
    add_viewer_arguments(parser)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    add_lockstep_arguments(parser)  # --lockstep --vehicles N ..., --no-report


def run(args) -> int:
    setup_logging(args.verbose)
    check_lockstep(args)
    mission = load_mission_or_usage(args.mission, args.profile)
    if not args.listen.startswith(("udpin:", "udp:")):
        raise UsageError(f"--listen: expected udpin:HOST:PORT, got {args.listen!r}")
    try:
        signing = config_from(mission.name, args.signing_key_file, args.require_signing, link_id=1)
        viewer = viewer_options(args)
    except (SigningError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    if args.no_rerun and viewer.live:
        raise UsageError("--spawn/--connect need the recording: drop --no-rerun")
    if args.lockstep:
        return run_lockstep(args, mission, signing, viewer)
    from gcs_mec.external.adapter import GuidanceConfig
    from gcs_mec.external.server import ServeOptions, serve
    from uav_firmware_sim.brain.modes import get_mode

    guidance = GuidanceConfig(obstacle_twin=get_mode(args.mode).obstacle_twin,
                              altitude_m=mission.config.motion.altitude_m if args.altitude is None else args.altitude,
                              auto_takeoff=not args.no_takeoff, virtual_sensor=args.virtual_leak_sensor,
                              small_fleet=small_fleet_from(args, mission))
    if args.resume is not None:  # the same run folder (checked by ServeJournal before anything starts)
        from gcs_mec.external.resume import JournalError, ServeJournal

        args.log_dir, args.run_id = str(Path(args.resume).parent), Path(args.resume).name
        try:
            ServeJournal(Path(args.resume), True).close()
        except JournalError as exc:
            raise UsageError(f"--resume: {exc}") from None
    opts = ServeOptions(mission=mission, listen=args.listen, mode=args.mode, signing=signing, resume=args.resume is not None,
                        log_dir=Path(args.log_dir), run_id=args.run_id, seed=args.seed, guidance=guidance,
                        gcs_out=tuple(args.gcs_out), gcs_commands=args.gcs_commands,
                        rerun=not args.no_rerun, viewer=viewer, max_vehicles=args.max_vehicles,
                        rate_limit_hz=args.rate_limit_hz, rate_burst=args.rate_burst)
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    tty = sys.stderr.isatty()
    last = {"t": 0.0}

    def on_status(st: dict) -> None:
        text = (f"vehicles {st['vehicles']}  {' '.join(f'{k} {v}' for k, v in sorted(st['phases'].items()))}  "
                f"iterations {st['reports']}  detours {st['detours']}  rejected frames {st['rejected']}")
        if tty:
            sys.stderr.write("\r" + text + "\x1b[K")
        elif time.monotonic() - last["t"] >= 10.0:
            last["t"] = time.monotonic()
            sys.stderr.write(text + "\n")
        sys.stderr.flush()

    sys.stderr.write(f"python -m gcs_mec serve: listening on {args.listen} ({signing.describe()}); Ctrl-C to stop\n")
    try:
        summary = serve(opts, stop, on_status)
    except OSError as exc:
        sys.stderr.write(f"\npython -m gcs_mec serve: error: {exc}\n")
        return 1
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    if tty:
        sys.stderr.write("\n")
    run_dir = Path(args.log_dir) / summary["run_id"]
    if not args.no_report:
        from gcs_mec.report import write_report

        write_report(run_dir)
    sys.stdout.write(f"serve {summary['run_id']}: {summary['status']}  vehicles {len(summary.get('external_vehicles', {}))}"
                     f"  iterations {summary.get('reports', 0)}  detours {summary.get('detours', 0)}"
                     f"  rejected {sum(v for k, v in summary['signing_gate'].items() if k != 'accepted')}"
                     f"  not admitted {sum(summary.get('admission', {}).get('dropped_frames', {}).values())}\n"
                     f"  logs {run_dir}\n")
    return 0
