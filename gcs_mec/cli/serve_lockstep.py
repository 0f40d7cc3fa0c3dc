"""``python -m gcs_mec serve --lockstep``: the swarm MEC alone (``gcs_mec.mec.standalone``).

The flags of ``serve`` that only lockstep uses, their checks (bad combinations are one-line
usage errors, exit 2) and the run: wait for the ``--vehicles N`` swarm-dialect vehicles, run
the lockstep rounds to the convergence stop or ``--max-iterations``, print the summary as
``--swarm`` does. Exit 0 when the run completes (converged or not), 1 on a run error, 130
when interrupted (the summary is still written).
"""

from __future__ import annotations

import signal
import sys
import threading
from pathlib import Path

from missions.cli import UsageError, number

# serve's flags for standard autopilots: meaningless for swarm-dialect lockstep vehicles
_STANDARD_ONLY = (("no_takeoff", False, "--no-takeoff"), ("virtual_leak_sensor", False, "--virtual-leak-sensor"),
                  ("altitude", None, "--altitude"), ("gcs_out", [], "--gcs-out"), ("gcs_commands", "guard", "--gcs-commands"),
                  ("small_fleet", "auto", "--small-fleet"), ("resume", None, "--resume"), ("max_vehicles", 64, "--max-vehicles"))
# lockstep's own flags (None / False / []: not given)
_LOCKSTEP_ONLY = (("vehicles", "--vehicles"), ("zenoh_connect", "--zenoh-connect"), ("zenoh_listen", "--zenoh-listen"),
                  ("run", "--run"), ("per", "--per"), ("no_latency", "--no-latency"), ("tau", "--tau"),
                  ("max_iterations", "--max-iterations"), ("speedup", "--speedup"), ("ready_timeout", "--ready-timeout"),
                  ("ports_json", "--ports-json"))


def add_lockstep_arguments(parser) -> None:
    g = parser.add_argument_group("lockstep: the swarm MEC for swarm-dialect vehicles (docs/distributed.md)")
    g.add_argument("--lockstep", action="store_true",
                   help="run the swarm MEC's lockstep rounds for --vehicles N `python -m uav_firmware_sim --brain "
                        "--lockstep` vehicles behind a `python -m link_emulator --reliable-control` (standard "
                        "autopilots are refused); stops at convergence or --max-iterations")
    g.add_argument("--vehicles", type=number(int, min_value=1, max_value=200), default=None, metavar="N",
                   help="the swarm vehicles (sysids 1..N) the rounds wait for")
    g.add_argument("--zenoh-connect", action="append", default=[], metavar="EP",
                   help="Zenoh endpoint to connect (the link emulator's or a router's), repeatable")
    g.add_argument("--zenoh-listen", action="append", default=[], metavar="EP",
                   help="Zenoh endpoint to listen on (vehicle hosts send their ground truth here), repeatable; "
                        "tcp/HOST:0 takes a port from the OS (see --ports-json)")
    g.add_argument("--run", type=number(int, min_value=0), default=None, metavar="R",
                   help="Monte Carlo run index of the emulator and vehicles (summary label; default 0)")
    g.add_argument("--per", type=number(float, min_value=0.0, max_value=1.0), default=None, metavar="X",
                   help="the emulator's constant PER (summary label, checked against its link/stats)")
    g.add_argument("--no-latency", action="store_true", help="the emulator runs with --no-latency (summary label)")
    g.add_argument("--tau", type=number(int, min_value=0, max_value=50), default=None,
                   help="DT synchronisation delay tau in iterations (default 0)")
    g.add_argument("--max-iterations", type=number(int, min_value=1), default=None, metavar="N",
                   help="stop after N rounds (default: the mission's convergence.max_iterations)")
    g.add_argument("--speedup", type=number(float, min_value=0, min_inclusive=False, max_value=1e4), default=None,
                   help="the vehicles' --speedup: the MEC clock before the rounds (default 10)")
    g.add_argument("--ready-timeout", type=number(float, min_value=1.0, max_value=86400.0), default=None, metavar="S",
                   help="wall seconds for all N vehicles to report airborne in GUIDED (default 120)")
    g.add_argument("--ports-json", default=None, metavar="FILE",
                   help='write {"udp": PORT, "zenoh": [locators]} here once bound (ports from the OS with '
                        "udpin:HOST:0 / tcp/HOST:0)")
    parser.add_argument("--no-report", action="store_true",
                        help="do not draw report.png / report.pdf at the end (`python -m gcs_mec report RUN_DIR` does later)")


def check_lockstep(args) -> None:
    """Usage errors for the lockstep flags and their combinations with serve's other flags."""
    if not args.lockstep:
        given = [flag for dest, flag in _LOCKSTEP_ONLY if getattr(args, dest) not in (None, False, [])]
        if given:
            raise UsageError(f"{given[0]} needs --lockstep (serve without it guides standard autopilots as they come)")
        return
    if args.vehicles is None:
        raise UsageError("--lockstep needs --vehicles N: the swarm vehicles the rounds wait for")
    from gcs_mec.mec.endpoint import parse_udp_url

    try:
        parse_udp_url(args.listen)
    except ValueError as exc:
        raise UsageError(f"--listen: {exc}") from None
    if not args.run_id:
        raise UsageError("--lockstep needs --run-id R: the link emulator's and vehicles' --run-id (their Zenoh keys)")
    if not (args.zenoh_connect or args.zenoh_listen):
        raise UsageError("--lockstep needs --zenoh-connect EP or --zenoh-listen EP: the link emulator's records "
                         "reach the MEC over Zenoh")
    for dest, default, flag in _STANDARD_ONLY:
        if getattr(args, dest) != default:
            raise UsageError(f"{flag} is for standard autopilots: it does not apply to --lockstep")


def run_lockstep(args, mission, signing, viewer) -> int:
    """Run ``serve --lockstep`` (flags already checked); returns the exit status."""
    from gcs_mec.cli.swarm import StatusLine, end_of_run
    from gcs_mec.mec.standalone import LockstepServeOptions, serve_lockstep
    from gcs_mec.mec.swarm_mec import SessionError
    from gcs_mec.swarm.faults import FaultOptions

    opts = LockstepServeOptions(
        mission=mission, n_agents=args.vehicles, run_id=args.run_id, mode=args.mode, listen=args.listen,
        zenoh_connect=tuple(args.zenoh_connect), zenoh_listen=tuple(args.zenoh_listen), seed=args.seed,
        run=args.run or 0, per=args.per, no_latency=args.no_latency, tau=args.tau or 0,
        max_iterations=args.max_iterations, speedup=args.speedup or 10.0, ready_timeout_s=args.ready_timeout or 120.0,
        log_dir=Path(args.log_dir), signing=signing, faults=FaultOptions(args.rate_limit_hz, args.rate_burst),
        rerun=not args.no_rerun, viewer=viewer, ports_json=Path(args.ports_json) if args.ports_json else None,
        profile=args.profile)
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    status = StatusLine()
    sys.stderr.write(f"python -m gcs_mec serve --lockstep: {args.vehicles} swarm vehicles, run {args.run_id}, "
                     f"udp {args.listen} ({signing.describe()}); Ctrl-C to stop\n")
    code, summary = 0, None
    try:
        summary = serve_lockstep(opts, stop, status)
    except Exception as exc:  # SessionError, LockstepStall, OSError, Zenoh: one line, not a traceback
        summary = getattr(exc, "summary", None)
        status.end()
        what = "" if isinstance(exc, (SessionError, OSError)) else f"{type(exc).__name__}: "
        sys.stderr.write(f"python -m gcs_mec serve: error: {what}{str(exc).splitlines()[0] if str(exc) else ''}\n")
        code = 1
    finally:
        status.end()
        for s, h in old.items():
            signal.signal(s, h)
    return end_of_run(summary, args, code, stop.is_set())
