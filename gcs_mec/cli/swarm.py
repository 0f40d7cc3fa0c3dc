"""``python -m gcs_mec [run] --swarm N ...``: the whole SITL stack on this machine.

Starts the link emulator and the vehicle hosts as child processes, runs the MEC's rounds
until the convergence threshold or max iterations, shows a live status line on stderr,
prints a summary and writes ``logs/<run>/`` (run.rrd, summary.json, tlog/, detours/).
Exit 0 when the run completes (converged or not), 1 on a run error, 2 on bad input,
130 when interrupted (Ctrl-C / SIGTERM; the summary is still written).
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from pathlib import Path

from uav_firmware_sim.brain.modes import MODES
from missions.cli import UsageError, add_profile_argument, load_mission_or_usage, number, setup_logging
from gcs_mec.mec.endpoint import parse_udp_url
from gcs_mec.swarm.faults import add_fault_arguments, fault_options
from missions import builtin_mission
from uav_firmware_sim.signing import SigningError, add_signing_arguments, config_from
from gcs_mec.recording.rerun_sinks import add_viewer_arguments, viewer_options

DEFAULT_SPEEDUP = 10.0
NETWORK_SIZE = 250  # vehicles per MAVLink network (link_emulator.emulator.config.NETWORK_SIZE)
# The largest swarm run end to end here (tests/gcs_mec/test_sitl_1000.py): the layout itself goes to
# 16 networks (4,000 vehicles), but every vehicle holds 3 UDP sockets and ~0.3 % of a core, so
# beyond 1,000 a run needs more cores than this stack has been measured on.
MAX_SWARM = 1000
READY_S_PER_VEHICLE = 0.15  # start-up allowance (at least 60 s): 1,000 vehicles take off in ~20 s on a quiet machine


def add_arguments(parser) -> None:
    parser.add_argument("--swarm", type=number(int, min_value=1, max_value=MAX_SWARM), default=5, metavar="N",
                        help=f"number of vehicles, 1..{MAX_SWARM} (default 5); above {NETWORK_SIZE} they fly on "
                             f"several MAVLink networks of at most {NETWORK_SIZE} (docs/distributed.md)")
    parser.add_argument("--mode", default="dt1", choices=sorted(MODES), help="coordination mode (default dt1)")
    parser.add_argument("--mission", default=str(builtin_mission("paper_plant")), metavar="FILE",
                        help="mission TOML (default missions/paper_plant.toml)")
    parser.add_argument("--seed", type=number(int, min_value=0), default=0, help="run seed (default 0)")
    parser.add_argument("--run", type=number(int, min_value=0), default=0, metavar="R",
                        help="Monte Carlo run index: spawn and random numbers of sweep row R (default 0)")
    parser.add_argument("--speedup", type=number(float, min_value=0, min_inclusive=False, max_value=1e4), default=None,
                        help=f"sim time / wall time (default: what the link emulator sustains, at most {DEFAULT_SPEEDUP:g}; "
                             "10 for --swarm 20, 3 for --swarm 100)")
    parser.add_argument("--max-iterations", type=number(int, min_value=1), default=None, metavar="N",
                        help="stop after N rounds (default: the mission's convergence.max_iterations)")
    parser.add_argument("--threshold", type=number(float, min_value=0.0, min_inclusive=False, max_value=1.0), default=None,
                        metavar="X", help="stop when this share of the agents has converged (default: the mission's "
                                          "convergence.threshold; 1 runs to --max-iterations unless every agent converges)")
    parser.add_argument("--tau", type=number(int, min_value=0, max_value=50), default=0, help="DT synchronisation delay tau in iterations (default 0)")
    parser.add_argument("--log-dir", default="logs", metavar="DIR", help="parent of the run folder (default logs/)")
    parser.add_argument("--json", default=None, metavar="FILE", help="also write the summary JSON here")
    parser.add_argument("--listen", default=None, metavar="URL",
                        help="udpin:HOST:PORT: the MEC's endpoint there also admits external (standard MAVLink) "
                             "vehicles, guided beside the swarm (docs/drop-in.md)")
    add_profile_argument(parser)
    add_signing_arguments(parser)
    parser.add_argument("--per", type=number(float, min_value=0.0, max_value=1.0), default=None, metavar="X",
                        help="constant packet error rate instead of the mission's PER map")
    parser.add_argument("--no-latency", action="store_true", help="no latency model in the link emulator")
    parser.add_argument("--lockstep", action="store_true",
                        help="a round ends when every exchange is settled (arrived or recorded dropped by the link "
                             "emulator), as fast as the CPUs allow; with --no-latency --per P --seed S --run R the "
                             "counts equal sweep row R (docs/sitl.md, 'Lockstep')")
    parser.add_argument("--vehicles-per-host", type=number(int, min_value=1), default=100, metavar="K",
                        help="vehicles per vehicle-host process (default 100)")
    parser.add_argument("--max-vehicles", type=number(int, min_value=1), default=None, metavar="N",
                        help="admission cap, the swarm's own vehicles included (default: --swarm N, plus 16 with --listen)")
    add_fault_arguments(parser)
    parser.add_argument("--emulator-rt-priority", type=number(int, min_value=0, max_value=99), default=0, metavar="P",
                        help="run the link emulator under real-time scheduling at priority P (root, CAP_SYS_NICE or "
                             "ulimit -r >= P): at the rounds' bursts it then wins the cores from the vehicle hosts and "
                             "the MEC, and its releases keep the modelled latency (docs/link-emulator.md); default 0")
    parser.add_argument("--no-rerun", action="store_true", help="do not write run.rrd")
    parser.add_argument("--no-report", action="store_true",
                        help="do not draw report.png / report.pdf at the end (`python -m gcs_mec report RUN_DIR` does later)")
    parser.add_argument("--resume", default=None, metavar="RUN_DIR",
                        help="continue the run in RUN_DIR from its journal after an MEC crash (the same command line "
                             "otherwise); its link emulator and vehicle hosts are re-attached (docs/faults.md)")
    parser.add_argument("--orphan-timeout", type=number(float, min_value=1.0, max_value=86400.0), default=60.0,
                        metavar="S", help="the emulator and vehicle hosts stop S wall seconds after their MEC died, "
                                          "unless --resume re-attaches them first (default 60)")
    add_viewer_arguments(parser)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")


EMULATOR_DATAGRAMS_PER_S = 900.0  # what the link emulator carried here (2 shared cores)


def default_speedup(n_agents: int, mode: str = "dt1", iteration_s: float = 1.0) -> float:
    """Fastest sim rate the stack keeps up with on 2 shared cores: ~3n datagrams a round (tick,
    UL, DL; the swarm vehicles send no LEAK_D), plus n(n-1) peer frames in p2p; capped at 10 and at
    least 1. Measured on the plant (dt1): n=20 at 10 converges in ~30 s; n=100 at 3 in 295
    iterations / 108 s, at 5 in 443 iterations (late downlinks) / 99 s, at 2.25 in 289 / 138 s."""
    per_round = 3.0 * n_agents + (n_agents * (n_agents - 1) if mode == "p2p" else 0.0)
    return float(min(DEFAULT_SPEEDUP, max(1.0, EMULATOR_DATAGRAMS_PER_S * iteration_s / per_round)))


# what end_of_run's report imports: loaded while the children stop (gcs_mec.swarm.session.prefetch)
REPORT_MODULES = ("matplotlib.figure", "matplotlib.backends.backend_agg", "matplotlib.backends.backend_pdf",
                  "gcs_mec.report.figure", "gcs_mec.recording.rerun_read", "rerun.chunk")
_CLOSED = {"ok": False}  # set when run() returned with every file of the run written and closed


def closed_cleanly() -> bool:
    """True when the last :func:`run` wrote and closed every file of its run (summary.json, the
    logs, run.rrd, the tlogs, the journal, the report and ``--json``), and no live viewer stream
    is open: ``python -m gcs_mec`` may then end with ``os._exit`` (``gcs_mec.__main__.exit_now``)."""
    return _CLOSED["ok"]


def _check(args) -> None:
    if not 1 <= args.swarm <= MAX_SWARM:
        raise UsageError(f"--swarm must be 1..{MAX_SWARM}, got {args.swarm}")
    if args.swarm > NETWORK_SIZE and args.mode == "p2p":
        raise UsageError(f"--mode p2p: peers reach each other only on one MAVLink network, at most {NETWORK_SIZE} "
                         f"vehicles (--swarm {args.swarm})")
    if args.swarm > NETWORK_SIZE and args.listen is not None:
        raise UsageError(f"--listen: external vehicles join network 0, which --swarm {args.swarm} fills "
                         f"(at most {NETWORK_SIZE} vehicles)")
    if args.speedup is None:
        args.speedup = round(default_speedup(args.swarm, args.mode), 2)
    if not (args.speedup > 0 and args.speedup < 1e4):
        raise UsageError(f"--speedup must be in (0, 1e4), got {args.speedup:g}")
    if args.max_iterations is not None and args.max_iterations < 1:
        raise UsageError("--max-iterations must be >= 1")
    if args.seed < 0 or args.run < 0:
        raise UsageError("--seed and --run must be >= 0")
    if args.tau < 0 or args.tau > 50:
        raise UsageError("--tau must be 0..50")
    if args.per is not None and not 0.0 <= args.per <= 1.0:
        raise UsageError("--per must be in [0, 1]")
    if args.max_vehicles is not None and args.max_vehicles < args.swarm:
        raise UsageError(f"--max-vehicles {args.max_vehicles} is less than --swarm {args.swarm}")
    if args.vehicles_per_host < 1:
        raise UsageError("--vehicles-per-host must be >= 1")
    if args.emulator_rt_priority:
        from link_emulator.realtime import NEEDS, realtime_allowed
        why = realtime_allowed(args.emulator_rt_priority)
        if why is not None:
            raise UsageError(f"--emulator-rt-priority {args.emulator_rt_priority}: real-time scheduling refused "
                             f"({why}); it needs {NEEDS}")
    try:
        args.viewer = viewer_options(args)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.no_rerun and args.viewer.live:
        raise UsageError("--spawn/--connect need the recording: drop --no-rerun")
    if args.listen is not None:
        if not args.listen.startswith(("udpin:", "udp:")):
            raise UsageError(f"--listen: expected udpin:HOST:PORT, got {args.listen!r}")
        try:
            parse_udp_url(args.listen)
        except ValueError as exc:
            raise UsageError(f"--listen: {exc}") from None


class StatusLine:
    """Live status on stderr: one \\r-updated line on a TTY, else a line every few seconds."""

    def __init__(self, stream=sys.stderr, period_s: float = 2.0):
        self.stream = stream
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.period_s = period_s
        self._next = 0.0
        self._dirty = False

    def __call__(self, st: dict) -> None:
        text = (f"round {st['round']:4d}  converged {100 * st['share']:5.1f}%  UL {st['ul_ok']}/{st['ul_tx']}  "
                f"DL {st['dl_ok']}/{st['dl_tx']}  detours {st['detours']}  dropped {st['drops']}  "
                f"vehicles {st['alive']}" + (f"  lost {st['lost']}" if st.get("lost") else ""))
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r" + text + "\x1b[K")
            self.stream.flush()
            self._dirty = True
        elif now >= self._next:
            self.stream.write(text + "\n")
            self.stream.flush()
            self._next = now + self.period_s

    def end(self) -> None:
        if self._dirty:
            self.stream.write("\n")
            self.stream.flush()
            self._dirty = False


def _print_summary(s: dict) -> None:
    leak = s.get("leak_estimate") or [float("nan")] * 2
    lines = [
        f"run {s.get('run_id')}: {s.get('status')}",
        f"  mode {s.get('mode')}  agents {s.get('n_agents')}  seed {s.get('seed')}  speedup {s.get('speedup')}",
        f"  converged {s.get('converged')}  iterations {s.get('iterations')}  share {100 * float(s.get('conv_fraction') or 0):.1f}%"
        f"  moves {s.get('moves')}",
        f"  UL {s.get('ul_ok')}/{s.get('ul_tx')}  DL {s.get('dl_ok')}/{s.get('dl_tx')}  detours {s.get('detours')}"
        f"  dropped {s.get('dropped')} of {s.get('datagrams')} datagrams",
        f"  leak estimate ({leak[0]:.1f}, {leak[1]:.1f}) m, error {float(s.get('leak_error_m') or float('nan')):.1f} m",
        f"  wall {s.get('wall_s')} s  recording {s.get('rrd')}",
    ]
    loss = s.get("vehicle_loss") or {}
    if loss.get("lost"):
        lines.append(f"  vehicles lost {loss['lost']} (rounds {', '.join(str(e['round']) for e in loss['timed_out'])}), "
                     f"rejoined {len(loss['rejoined'])}, convergence judged over {loss['judged_over']}")
    for r in s.get("resumes") or []:
        lines.append(f"  resumed after round {r['last_committed_round']} at round {r['resumed_at_round']}: "
                     f"{r['rounds_missed']} rounds missed ({r['gap_wall_s']} s), {len(r['readmitted'])} vehicles re-admitted")
    if s.get("error"):
        lines.append(f"  error: {s['error']}")
    sys.stdout.write("\n".join(lines) + "\n")
    sys.stdout.flush()


def end_of_run(summary: dict | None, args, code: int, stopped: bool) -> int:
    """The run report (unless ``--no-report``) and the printed summary; returns the exit status
    (130 for a run a signal interrupted). Shared with ``serve --lockstep``."""
    if summary is None:
        return code
    if not args.no_report:
        from gcs_mec.report import write_report

        session = sys.modules.get("gcs_mec.swarm.session")
        if session is not None:
            session.join_prefetch()  # its imports done: no thread left to hold a lock in a forked child
        write_report(Path(args.log_dir) / summary["run_id"])
    _print_summary(summary)
    return 130 if stopped and summary.get("status") == "interrupted" else code


def with_threshold(mission, threshold: float | None):
    """``mission`` with ``--threshold`` as its convergence threshold (only the MEC reads it: it
    decides when the rounds stop); None keeps the file's."""
    if threshold is None:
        return mission
    from missions.profiles import with_overrides

    return with_overrides(mission, {"convergence.threshold": float(threshold)}, what="--threshold")


def run(args) -> int:
    setup_logging(args.verbose)
    _check(args)
    mission = with_threshold(load_mission_or_usage(args.mission, args.profile), args.threshold)
    try:
        signing = config_from(mission.name, args.signing_key_file, args.require_signing, link_id=1)
    except SigningError as exc:
        raise UsageError(str(exc)) from None
    from gcs_mec.swarm.session import SessionError, SessionOptions, run_session

    stop = threading.Event()
    hits = {"n": 0}

    def on_signal(signum, frame):
        hits["n"] += 1
        stop.set()
        if hits["n"] > 2:
            raise KeyboardInterrupt

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    status = StatusLine()
    opts = SessionOptions(mission=mission, mode=args.mode, n_agents=args.swarm, seed=args.seed, run=args.run,
                          speedup=args.speedup,
                          max_iterations=args.max_iterations, tau=args.tau, log_dir=Path(args.log_dir),
                          per=args.per, no_latency=args.no_latency, vehicles_per_host=args.vehicles_per_host,
                          rerun=not args.no_rerun, listen=args.listen, signing=signing, viewer=args.viewer,
                          max_vehicles=args.max_vehicles, faults=fault_options(args), orphan_timeout_s=args.orphan_timeout,
                          lockstep=args.lockstep, profile=args.profile, threshold=args.threshold,
                          emulator_rt_priority=args.emulator_rt_priority,
                          prefetch=() if args.no_report else REPORT_MODULES,
                          ready_timeout_s=max(60.0, READY_S_PER_VEHICLE * args.swarm))
    if args.resume is not None:  # the same run folder, checked before anything starts
        from dataclasses import replace

        from gcs_mec.swarm.resume import JournalError, check_resumable, options_of

        run_dir = Path(args.resume)
        opts = replace(opts, resume=True, run_id=run_dir.name, log_dir=run_dir.parent)
        args.log_dir = str(run_dir.parent)
        try:
            check_resumable(run_dir, options_of(opts))
        except JournalError as exc:
            raise UsageError(f"--resume: {exc}") from None
    summary = None
    code = 0
    try:
        summary = run_session(opts, stop, status)
    except (SessionError, OSError) as exc:
        summary = getattr(exc, "summary", None)
        status.end()
        sys.stderr.write(f"python -m gcs_mec: error: {str(exc).splitlines()[0] if str(exc) else exc!r}\n")
        code = 1
    except KeyboardInterrupt as exc:
        summary = getattr(exc, "summary", None)
        code = 130
    except Exception as exc:  # a child died, etc.: one line, not a traceback
        summary = getattr(exc, "summary", None)
        status.end()
        sys.stderr.write(f"python -m gcs_mec: error: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}\n")
        code = 1
    finally:
        status.end()
        for s, h in old.items():
            signal.signal(s, h)
    code = end_of_run(summary, args, code, stop.is_set())
    if args.json and summary is not None:
        try:
            Path(args.json).write_text(json.dumps(summary, indent=2, default=str) + "\n")
        except OSError as exc:
            sys.stderr.write(f"python -m gcs_mec: error: cannot write {args.json}: {exc.strerror}\n")
            return 1
    # run_session closed the recorder (flushed, disconnected, compacted), the bus, the endpoint,
    # the tlogs, the journal and the lease; the report's files are saved and closed by savefig
    _CLOSED["ok"] = summary is not None and not args.viewer.live
    return code
