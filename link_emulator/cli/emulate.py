"""``python -m link_emulator [run]``: the Zenoh link emulator between vehicles and the MEC."""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from pathlib import Path

from missions.cli import UsageError, load_mission_or_usage, mark_closed, number, setup_logging

log = logging.getLogger("link_emulator.cli.emulate")


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


_unit_float = number(float, min_value=0.0, max_value=1.0)
_positive_float = number(float, min_value=0.0, min_inclusive=False)
_port = number(int, min_value=1, max_value=65535)


def _shard(text: str) -> tuple[int, int]:
    index, sep, count = text.partition("/")
    if not sep or not index.isdigit() or not count.isdigit() or not 1 <= int(index) <= int(count):
        raise argparse.ArgumentTypeError(f"expected I/K with 1 <= I <= K, got {text!r}")
    return int(index) - 1, int(count)


def blackout_arg(text: str) -> tuple[float, float]:
    from link_emulator.emulator.faults import parse_blackout

    try:
        return parse_blackout(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _port_list(text: str) -> tuple[int, ...]:
    try:
        ports = tuple(int(p) for p in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated UDP ports, got {text!r}") from None
    if not all(1 <= p <= 65535 for p in ports):
        raise argparse.ArgumentTypeError(f"UDP ports must be 1..65535, got {text!r}")
    return ports


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from link_emulator.emulator.config import DEFAULT_ZENOH_ENDPOINT, Role, UnknownTruth

    a = parser.add_argument
    a("--mission", metavar="FILE", help="mission TOML (PER map, latency model); required unless --role vehicle-edge")
    a("--run-id", default="default", help="run id in the Zenoh keys swarm/<run>/... (default: default)")
    a("--vehicles", type=number(int, min_value=1, max_value=4000), default=1, metavar="N",
      help="number of vehicles (default 1); above 250 they need --mec-networks")
    a("--sysid-base", type=number(int, min_value=1, max_value=255), default=1, metavar="K", help="sysid of vehicle 0 (default 1)")
    a("--shard", type=_shard, default=(0, 1), metavar="I/K",
      help="serve only the I-th of K contiguous slices of the --vehicles (one process per slice, same run and "
           "Zenoh keys; p2p copies cross slices); default 1/1")
    a("--vehicle-port-base", type=number(int, min_value=0, max_value=65535), default=14600, metavar="P",
      help="vehicle i talks to UDP P+i (default 14600; 0: ports from the OS, with --ports-json)")
    a("--vehicle-host", default="127.0.0.1", help="address the vehicle ports bind to (default 127.0.0.1)")
    a("--mec", type=_host_port, default=("127.0.0.1", 14550), metavar="HOST:PORT", help="MEC UDP endpoint (default 127.0.0.1:14550)")
    a("--mec-networks", type=_port_list, default=(), metavar="P1,P2,...",
      help="several MAVLink networks: vehicles 1..250 (network 0) go to --mec, the next --network-size to "
           "--mec's host at P1, and so on (docs/distributed.md, 'Several MAVLink networks')")
    a("--network-size", type=number(int, min_value=1, max_value=250), default=250, metavar="S",
      help="vehicles per MAVLink network with --mec-networks (default 250)")
    a("--role", choices=[r.value for r in Role], default=Role.BOTH.value, help="which edge(s) to run (default both)")
    a("--zenoh-listen", action="append", metavar="EP", help=f"Zenoh listen endpoint, repeatable; 'none' for none (bs-edge default {DEFAULT_ZENOH_ENDPOINT})")
    a("--zenoh-connect", action="append", metavar="EP", help=f"Zenoh connect endpoint, repeatable (vehicle-edge default {DEFAULT_ZENOH_ENDPOINT})")
    a("--zenoh-mode", choices=["auto", "peer", "client"], default="auto", help="session mode (default auto: client if it only connects, else peer)")
    a("--seed", type=number(int, min_value=0), default=0, help="seed of the drop and jitter draws (default 0)")
    a("--run", type=number(int, min_value=0), default=0, metavar="R", help="Monte Carlo run index keying the swarm exchanges' fates (default 0)")
    a("--speedup", type=_positive_float, default=1.0, metavar="X", help="divide all delays by X (sim time runs X times faster)")
    a("--per", type=_unit_float, default=None, metavar="X", help="constant PER everywhere instead of the mission's PER map")
    a("--no-latency", action="store_true", help="release datagrams without the latency model")
    a("--unknown-truth", choices=[u.value for u in UnknownTruth], default=UnknownTruth.BS_CELL.value, help="PER for a vehicle without a truth report (default bs-cell)")
    a("--stats-json", metavar="FILE", help="write the final stats JSON here on exit")
    a("--ports-json", metavar="FILE", help="write {sysid: vehicle-facing UDP port, \"zenoh\": [listen locators]} here once bound (ports from the OS with --vehicle-port-base 0 / a tcp/HOST:0 listener)")
    a("--stats-period", type=_positive_float, default=1.0, metavar="S", help="seconds between swarm/<run>/link/stats records (default 1)")
    a("--no-packet-log", action="store_true", help="do not publish the per-datagram records on swarm/<run>/link/packets")
    a("--packet-batch-ms", type=_positive_float, default=50.0, metavar="MS", help="publish the per-datagram records as one columnar batch every MS ms (default 50)")
    a("--reliable-control", action="store_true",
      help="lockstep: every frame but the swarm exchanges (SWARM_STATE, SWARM_GBEST) is retried in the link until "
           "delivered; each failed try is a dropped datagram on link/packets")
    a("--lockstep", action="store_true",
      help="lockstep (implies --reliable-control): each datagram leaves as soon as its fate is decided (its latency "
           "is drawn and recorded, not waited for) and the swarm exchanges' records are published at once")
    a("--release-spin-ms", type=number(float, min_value=0.0, max_value=1000.0), default=0.2, metavar="MS", help="yield-spin this long before each release for sub-ms precision (default 0.2; 0 saves CPU)")
    a("--gil-switch-ms", type=number(float, min_value=0.01, max_value=100.0), default=0.5, metavar="MS",
      help="Python's thread switch interval: a thread waiting for the GIL (a release due) gets it within "
           "about this long (default 0.5; Python's own 5)")
    a("--rt-priority", type=number(int, min_value=0, max_value=99), default=0, metavar="P",
      help="run the emulator, all its threads, under real-time round-robin scheduling at priority P (1-99; "
           "root, CAP_SYS_NICE or ulimit -r >= P): on cores shared with busy processes its releases then keep "
           "time (docs/link-emulator.md); default 0, the normal scheduler")
    a("--batch-window-ms", type=number(float, min_value=0.0, max_value=100.0), default=1.0, metavar="MS",
      help="under load the bs edge gathers arrivals this long into one batch (default 1; at most half the "
           "smallest modelled delay; 0: decide each arrival as soon as the decider is free)")
    a("--rate-limit-hz", type=number(float, min_value=0.0, max_value=1e6), default=None, metavar="HZ",
      help="flood limit per UDP source address and per sysid at the vehicle ports and the MEC side, datagrams/s "
           "(default 4x a vehicle's normal rate, 4 x (1.5 x speedup + 2), at least 100; 0 = off)")
    a("--rate-burst", type=number(float, min_value=1.0, max_value=1e6), default=None, metavar="N",
      help="datagrams a source may send at once above the rate (default max(100, one second at the rate))")
    a("--blackout", type=blackout_arg, action="append", default=[], metavar="START_S:DURATION_S",
      help="link outage (PER 1 for every vehicle) DURATION_S sim seconds long, START_S sim seconds after start; "
           "repeatable. Faults at run time: JSON on swarm/<run>/link/fault (docs/faults.md)")
    a("--mec-lease", metavar="FILE", help="stop when FILE (renewed by the MEC every second) is older than --orphan-timeout")
    a("--orphan-timeout", type=_positive_float, default=60.0, metavar="S", help="with --mec-lease: seconds (default 60)")
    a("-v", "--verbose", action="store_true", help="debug logging")


def _endpoints(values: list[str] | None) -> tuple[str, ...] | None:
    if values is None:
        return None
    return tuple(v for v in values if v.lower() != "none")


def _rate_limit_hz(args: argparse.Namespace) -> float:
    from link_emulator.ratelimit import EMULATOR_FLOOR_HZ, default_limit

    if args.rate_limit_hz is not None:
        return args.rate_limit_hz
    return default_limit(args.speedup, floor_hz=EMULATOR_FLOOR_HZ).rate_hz


def build_config(args: argparse.Namespace):
    from link_emulator.emulator.config import EmulatorConfig, Role, UnknownTruth

    try:
        return EmulatorConfig(
            run_id=args.run_id, n_vehicles=args.vehicles, sysid_base=args.sysid_base,
            vehicle_host=args.vehicle_host, vehicle_port_base=args.vehicle_port_base,
            mec_host=args.mec[0], mec_port=args.mec[1], role=Role(args.role),
            mec_network_ports=tuple(args.mec_networks), network_size=args.network_size,
            zenoh_listen=_endpoints(args.zenoh_listen), zenoh_connect=_endpoints(args.zenoh_connect),
            zenoh_mode=args.zenoh_mode,
            seed=args.seed, run_index=args.run, speedup=args.speedup, per_override=args.per,
            latency_enabled=not args.no_latency, unknown_truth=UnknownTruth(args.unknown_truth),
            stats_period_s=args.stats_period, publish_packets=not args.no_packet_log,
            packet_batch_s=args.packet_batch_ms / 1000.0,
            spin_s=args.release_spin_ms / 1000.0, batch_window_s=args.batch_window_ms / 1000.0, shard=args.shard, reliable_control=args.reliable_control or args.lockstep,
            lockstep=args.lockstep,
            rate_limit_hz=_rate_limit_hz(args), rate_burst=args.rate_burst, blackouts=tuple(args.blackout),
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _write_stats(path: str | None, stats: dict) -> None:
    if not path:
        return
    out = Path(path)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(stats, indent=1) + "\n")
    tmp.replace(out)


def run(args: argparse.Namespace) -> int:
    from link_emulator.emulator import LinkEmulator, Role
    from link_emulator.emulator.udp_io import UdpBindError
    from link_emulator.emulator.zenoh_io import BusError

    setup_logging(args.verbose)
    cfg = build_config(args)
    if args.rt_priority:
        from link_emulator.realtime import RealtimeRefused, set_realtime_priority
        try:
            set_realtime_priority(args.rt_priority)
        except RealtimeRefused as exc:
            raise UsageError(f"--rt-priority {args.rt_priority}: {exc}") from None
        log.info("real-time scheduling: SCHED_RR priority %d", args.rt_priority)
    # A thread that wants the GIL gets it within 0.5 ms (default 5 ms): the release threads
    # must fire on time while the decider works through a batch.
    sys.setswitchinterval(args.gil_switch_ms / 1000.0)
    if args.vehicle_port_base == 0 and not args.ports_json:
        raise UsageError("--vehicle-port-base 0 (ports from the OS) needs --ports-json to tell the vehicles")
    if args.stats_json and not Path(args.stats_json).resolve().parent.is_dir():
        raise UsageError(f"--stats-json: folder of {args.stats_json} does not exist")
    mission = None
    if args.mission:
        mission = load_mission_or_usage(args.mission)
    elif cfg.role is not Role.VEHICLE_EDGE:
        raise UsageError(f"--mission is required for --role {cfg.role.value}")

    stop = threading.Event()
    received: list[int] = []

    def on_signal(signum, _frame):
        received.append(signum)
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    emulator = LinkEmulator(cfg, mission)
    try:
        try:
            emulator.start()
        except (UdpBindError, BusError, ValueError) as exc:
            raise UsageError(str(exc)) from None
        ports = emulator.vehicle_ports
        if args.ports_json:
            _write_stats(args.ports_json, {**{str(k): int(v) for k, v in sorted(ports.items())},
                                           "zenoh": emulator.zenoh_locators()})
        parts = [f"link emulator run={cfg.run_id} role={cfg.role.value}"
                 + (f" shard={cfg.shard[0] + 1}/{cfg.shard[1]}" if cfg.shard[1] > 1 else "")]
        if args.rt_priority:
            parts.append(f"real-time priority {args.rt_priority}")
        if ports:
            parts.append(f"vehicles udp {cfg.vehicle_host}:{min(ports.values())}-{max(ports.values())} (sysid {cfg.sysids[0]}..{cfg.sysids[-1]})")
        if emulator.bs_edge is not None:
            parts.append(f"MEC {cfg.mec_host}:{cfg.mec_port}")
        listen = cfg.endpoints("bs" if cfg.role is not Role.VEHICLE_EDGE else "vehicle")[0]
        parts.append(f"zenoh listen {','.join(listen) or '-'} connect {','.join(cfg.endpoints('vehicle' if cfg.role is Role.VEHICLE_EDGE else 'bs')[1]) or '-'}")
        sys.stderr.write("; ".join(parts) + "; ready\n")
        sys.stderr.flush()
        if args.mec_lease:  # never orphaned for good: the MEC died and was not --resume-d in time
            from missions.lease import watch_in_thread

            watch_in_thread(Path(args.mec_lease), args.orphan_timeout, lambda: (received.append("orphaned"), stop.set()))
        while not stop.wait(0.5):
            pass
    finally:
        stats = emulator.stop() if emulator.started else emulator.stats(final=True)
        if received:
            stats["exit_signal"] = received[0] if isinstance(received[0], str) else signal.Signals(received[0]).name
        _write_stats(args.stats_json, stats)
        for s, h in old.items():
            signal.signal(s, h)
    mark_closed()  # the Zenoh sessions, sockets and files are closed: python -m link_emulator may os._exit
    return 0
