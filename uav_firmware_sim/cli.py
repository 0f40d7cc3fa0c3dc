"""``python -m uav_firmware_sim``: run N simulated vehicles in one process until SIGINT/SIGTERM."""

from __future__ import annotations

import importlib
import logging
import signal
import sys
import time

from missions.cli import (EXIT_USAGE, OneLineParser, UsageError, add_profile_argument, load_mission_or_usage, mark_closed,
                          number, setup_logging)

log = logging.getLogger("uav_firmware_sim.cli")

BRAIN_APP = "uav_firmware_sim.swarm_agent:make_app"


def _positive(kind, name):
    return number(kind, min_value=0, min_inclusive=False, name=name)


_SYSID = number(int, min_value=1, max_value=255)
_PORT = number(int, min_value=1, max_value=65535)


def build_parser() -> OneLineParser:
    p = OneLineParser(prog="uav_firmware_sim", description="Simulated PX4-flavoured MAVLink 2 quadrotors (SITL).")
    p.add_argument("--mission", required=True, help="mission TOML (e.g. missions/paper_plant.toml)")
    add_profile_argument(p)
    p.add_argument("--count", type=_SYSID, default=1, help="number of vehicles (default 1)")
    p.add_argument("--sysid-base", type=_SYSID, default=1, help="system id of vehicle 0 (default 1)")
    p.add_argument("--connect", default=None,
                   help="link URL of vehicle 0, e.g. udpout:127.0.0.1:14600 (MEC / link emulator)")
    p.add_argument("--connect-port-step", type=number(int, min_value=0, max_value=65535), default=1,
                   help="vehicle i uses port + i*step (default 1; 0 = all share one port)")
    p.add_argument("--connect-ports", default=None, metavar="P0,P1,...",
                   help="vehicle i uses port Pi of this list instead of port + i*step (ports the link emulator got from the OS)")
    p.add_argument("--gcs-port-base", type=_PORT, default=None,
                   help="vehicle i also sends to a ground station on udp 127.0.0.1:P+i")
    p.add_argument("--speedup", type=_positive(float, "speedup"), default=1.0, help="sim time = X * wall time")
    p.add_argument("--seed", type=number(int, min_value=0), default=0, help="run seed (per-vehicle generators spawned from it)")
    p.add_argument("--run-id", default="run", help="run id in Zenoh keys swarm/<run>/truth/<sysid>")
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="EP", help="Zenoh endpoint to connect")
    p.add_argument("--links-file", default=None, metavar="FILE",
                   help="once the modules are loaded, wait (at most --orphan-timeout s) for FILE, a JSON object "
                        "of --connect, --connect-ports and more --zenoh-connect (the swarm's orchestrator starts the "
                        "host before the link emulator's ports are known and writes FILE then; docs/vehicles.md)")
    p.add_argument("--zenoh-listen", action="append", default=[], metavar="EP", help="Zenoh endpoint to listen on")
    p.add_argument("--autostart", action="store_true", help="arm and take off at start")
    p.add_argument("--tick-hz", type=_positive(float, "tick-hz"), default=20.0, help="host loop rate (wall Hz)")
    p.add_argument("--truth-hz", type=_positive(float, "truth-hz"), default=5.0, help="ground-truth rate (wall Hz)")
    p.add_argument("--app", default=None, metavar="MODULE:FACTORY",
                   help="onboard app factory called with each vehicle (VehicleApp)")
    p.add_argument("--brain", action="store_true", help=f"run the swarm agent on every vehicle (--app {BRAIN_APP}, configured by the flags below)")
    p.add_argument("--brain-mode", default=None, choices=("dt1", "dt2", "p2p", "rw1", "rw2"),
                   help="with --brain: the swarm's mode (default $SWARM_DT_MODE, else dt1)")
    p.add_argument("--swarm-agents", type=number(int, min_value=1), default=None, metavar="N",
                   help="with --brain: vehicles in the whole swarm, over all hosts (default $SWARM_DT_AGENTS, else --count)")
    p.add_argument("--swarm-sysid-base", type=_SYSID, default=None, metavar="S",
                   help="with --brain: system id of the swarm's agent 0 (default $SWARM_DT_SYSID_BASE, else 1)")
    p.add_argument("--compiled-brain", default=None, choices=("auto", "on", "off"),
                   help="with --brain: run the brain's calls on its compiled kernels (numba loaded at start-up; "
                        "the same results); auto: for hosts of at least 32 vehicles (default $SWARM_BRAIN_COMPILED, "
                        "else auto)")
    p.add_argument("--lockstep", action="store_true",
                   help="sim time free-runs until the MEC's first round tick, then advances only with its ticks")
    p.add_argument("--no-leak-broadcast", action="store_true",
                   help="do not broadcast NAMED_VALUE_FLOAT LEAK_D every iteration (dialect swarm vehicles carry d in SWARM_STATE)")
    p.add_argument("--spawn-key", default=None, metavar="MODE,N,TAU,RUN",
                   help="vehicle i's seed = SeedSequence(seed, spawn_key=(MODE,N,TAU,RUN)).spawn(N)[base+i]")
    p.add_argument("--vehicle-id-base", type=number(int, min_value=1, max_value=65535), default=None, metavar="V",
                   help="run-wide id of vehicle 0 in the ground-truth keys swarm/<run>/truth/<id> (default: "
                        "--sysid-base); several MAVLink networks: its id over all networks (docs/distributed.md)")
    p.add_argument("--spawn-index-base", type=number(int, min_value=0), default=0, metavar="I",
                   help="agent index of this host's first vehicle within the spawn key's N (default 0)")
    p.add_argument("--stats-json", default=None, metavar="FILE", help="write per-vehicle counters here at exit")
    p.add_argument("--mec-lease", default=None, metavar="FILE",
                   help="stop when FILE (renewed by the MEC every second) is older than --orphan-timeout")
    p.add_argument("--orphan-timeout", type=_positive(float, "orphan-timeout"), default=60.0, metavar="S",
                   help="with --mec-lease: seconds without renewal before the vehicles stop (default 60)")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    try:
        from .signing import add_signing_arguments

        add_signing_arguments(p)
    except ImportError:  # pragma: no cover - signing module is optional
        pass
    return p


def _app_factory(spec: str | None):
    if spec is None:
        return None
    mod_name, _, attr = spec.partition(":")
    if not mod_name or not attr:
        raise UsageError(f"--app: expected MODULE:FACTORY, got {spec!r}")
    try:
        return getattr(importlib.import_module(mod_name), attr)
    except (ImportError, AttributeError) as exc:
        raise UsageError(f"--app {spec}: cannot load ({exc})") from None


def _brain_factory(args):
    """The ``--brain`` app factory with its swarm configuration bound: the flags, else the
    ``SWARM_DT_*`` environment the ``--app`` form reads (uav_firmware_sim.swarm_agent)."""
    import functools
    import os

    if not args.brain:
        given = [f for f, v in (("--brain-mode", args.brain_mode), ("--swarm-agents", args.swarm_agents),
                                ("--swarm-sysid-base", args.swarm_sysid_base)) if v is not None]
        if given:
            raise UsageError(f"{given[0]} needs --brain")
        return _app_factory(args.app)
    if args.app is not None:
        raise UsageError("--brain and --app are exclusive")
    from .swarm_agent import brain_app

    env = os.environ
    return functools.partial(
        brain_app, mode=args.brain_mode or env.get("SWARM_DT_MODE", "dt1"),
        n_agents=args.swarm_agents or int(env.get("SWARM_DT_AGENTS", args.count)),
        sysid_base=args.swarm_sysid_base or int(env.get("SWARM_DT_SYSID_BASE", "1")),
        lockstep=args.lockstep or env.get("SWARM_DT_LOCKSTEP") == "1")


def _check(args) -> None:
    if args.count < 1 or args.count > 255:
        raise UsageError("--count must be 1..255")
    if not 1 <= args.sysid_base or args.sysid_base + args.count - 1 > 255:
        raise UsageError("--sysid-base: sysids sysid-base..sysid-base+count-1 must fit in 1..255")
    if args.gcs_port_base is not None and not 1 <= args.gcs_port_base <= 65535 - args.count:
        raise UsageError("--gcs-port-base out of range")
    if args.links_file is None:
        _check_links(args)


def _check_links(args) -> None:
    """The link flags: given on the command line, or read by :func:`_links_from_file`."""
    if args.connect is None and args.gcs_port_base is None:
        raise UsageError("need --connect URL and/or --gcs-port-base P")
    if args.connect is not None:
        from .vehicle.link import LinkUrl, LinkUrlError

        try:
            url = LinkUrl.parse(args.connect)
        except LinkUrlError as exc:
            raise UsageError(f"--connect: {exc}") from None
        last = url.port + (args.count - 1) * args.connect_port_step
        if args.connect_port_step < 0 or not 0 < last <= 65535:
            raise UsageError("--connect/--connect-port-step: port range out of 1..65535")
    if args.connect_ports is not None:
        try:
            args.connect_ports = [int(v) for v in args.connect_ports.split(",")]
        except ValueError:
            raise UsageError(f"--connect-ports: expected comma-separated port numbers, got {args.connect_ports!r}") from None
        if args.connect is None or len(args.connect_ports) != args.count or not all(0 < v <= 65535 for v in args.connect_ports):
            raise UsageError(f"--connect-ports: needs --connect and {args.count} ports in 1..65535")


def _links_from_file(args) -> None:
    """``--links-file``: wait for the file, ``{"connect": URL, "connect_ports": "P0,P1,...",
    "zenoh_connect": [EP, ...]}`` (the orchestrator writes it, by atomic rename, once the
    emulator's ports and the MEC's Zenoh endpoint are known), then check the links. The host has
    loaded its modules and mission by then: that boot overlaps the emulator's. A host restarted
    with the same command line finds the file at once."""
    import json
    import time
    from pathlib import Path

    path = Path(args.links_file)
    deadline = time.monotonic() + args.orphan_timeout
    while not path.is_file():
        if time.monotonic() > deadline:
            raise UsageError(f"--links-file: {path} did not appear in {args.orphan_timeout:g} s")
        time.sleep(0.005)
    try:
        links = json.loads(path.read_text())
        args.connect = links.get("connect", args.connect)
        args.connect_ports = links.get("connect_ports", args.connect_ports)
        args.zenoh_connect = [*args.zenoh_connect, *links.get("zenoh_connect", [])]
    except (OSError, ValueError, AttributeError, TypeError) as exc:
        raise UsageError(f"--links-file: {path}: not a JSON object of links ({exc})") from None
    _check_links(args)


def _spawn_key(args) -> tuple[int, ...] | None:
    if args.spawn_key is None:
        return None
    try:
        key = tuple(int(x) for x in args.spawn_key.split(","))
    except ValueError:
        raise UsageError(f"--spawn-key: expected MODE,N,TAU,RUN integers, got {args.spawn_key!r}") from None
    if len(key) != 4 or min(key) < 0:
        raise UsageError(f"--spawn-key: expected 4 non-negative integers MODE,N,TAU,RUN, got {args.spawn_key!r}")
    if args.spawn_index_base < 0 or args.spawn_index_base + args.count > key[1]:
        raise UsageError(f"--spawn-index-base {args.spawn_index_base} + --count {args.count} exceeds N = {key[1]}")
    return key


def _write_stats(path: str, host, totals: dict) -> None:
    import json

    data = {"totals": totals, "vehicles": {str(v.sysid): v.counters_summary() for v in host.vehicles}}
    try:
        with open(path, "w") as fh:
            json.dump(data, fh, indent=1, sort_keys=True)
    except OSError as exc:
        log.error("cannot write %s: %s", path, exc)


def _compiled_brain(args, mission) -> bool:
    """``--compiled-brain`` (else ``$SWARM_BRAIN_COMPILED``, else auto) resolved for this host;
    when on, numba is loaded and the brain's kernels warmed up here (``agent_batch.warm_up``)."""
    import os

    from .agent_batch import warm_up
    from .host import compiled_brain_wanted

    setting = args.compiled_brain or os.environ.get("SWARM_BRAIN_COMPILED", "auto")
    if setting not in ("auto", "on", "off"):
        raise UsageError(f"SWARM_BRAIN_COMPILED must be auto, on or off, got {setting!r}")
    if args.compiled_brain is not None and not args.brain:
        raise UsageError("--compiled-brain needs --brain")
    on = args.brain and compiled_brain_wanted(args.count, None if setting == "auto" else setting == "on")
    if not on:
        return False
    t0 = time.monotonic()
    if not warm_up(mission):
        return False
    log.info("brain on the compiled kernels (loaded in %.2f s)", time.monotonic() - t0)
    return True


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.verbose)
    log.setLevel(logging.DEBUG if args.verbose else logging.INFO)  # start/stop lines always shown
    try:
        _check(args)
        mission = load_mission_or_usage(args.mission, args.profile)
        factory = _brain_factory(args)
        spawn_key = _spawn_key(args)
        signing = None
        if hasattr(args, "signing_key_file"):
            from .signing import SigningError, config_from

            try:
                signing = config_from(mission.name, args.signing_key_file, args.require_signing)
            except SigningError as exc:
                raise UsageError(str(exc)) from None
        from .host import VehicleHost
        from .vehicle import LockstepClock

        compiled = _compiled_brain(args, mission)  # loaded before the wait: the links file comes later
        if args.links_file is not None:
            _links_from_file(args)
        try:
            host = VehicleHost(mission, args.count, args.sysid_base, args.connect, args.connect_port_step,
                               args.gcs_port_base, args.speedup, args.seed, args.run_id, args.zenoh_connect,
                               args.zenoh_listen, args.autostart, args.tick_hz, args.truth_hz, factory, signing,
                               leak_broadcast=not args.no_leak_broadcast, spawn_key=spawn_key,
                               spawn_index_base=args.spawn_index_base, connect_ports=args.connect_ports,
                               vehicle_id_base=args.vehicle_id_base, compiled_brain=compiled,
                               clock=LockstepClock(args.speedup) if args.lockstep else None)
        except OSError as exc:
            raise UsageError(f"cannot open link: {exc.strerror or exc}") from None
        except Exception as exc:  # e.g. bad Zenoh endpoint
            raise UsageError(f"cannot start vehicles: {str(exc).splitlines()[0] if str(exc) else exc!r}") from None
    except UsageError as exc:
        sys.stderr.write(f"{parser.prog}: error: {exc}\n")
        return EXIT_USAGE

    def _stop(signum, frame):
        host.stop()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    if args.mec_lease:  # never orphaned for good: the MEC died and was not --resume-d in time
        from pathlib import Path

        from missions.lease import watch_in_thread

        watch_in_thread(Path(args.mec_lease), args.orphan_timeout, host.stop)
    log.info("%d vehicle(s) sysid %d..%d running (connect %s, gcs base %s, speedup %g)", args.count,
                args.sysid_base, args.sysid_base + args.count - 1, args.connect, args.gcs_port_base, args.speedup)
    try:
        host.run()
    finally:
        counters = host.counters()
        if args.stats_json:
            _write_stats(args.stats_json, host, counters)
        host.close()
        log.info("stopped; counters %s", {k: v for k, v in counters.items() if v})
        logging.shutdown()
    mark_closed()  # sockets, Zenoh session and stats file closed: python -m uav_firmware_sim may os._exit
    return 0
