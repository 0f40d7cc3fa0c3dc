"""``python -m link_emulator router``: a Zenoh router (the Python package's own), for runs
split over several hosts when no ``zenohd`` is installed.

Every process of the run (emulator edges, vehicle hosts, the MEC's bus, Rerun) then connects
to it with ``--zenoh-connect tcp/<router-host>:7447``. Multicast scouting stays off: the
endpoints are explicit. Runs until SIGINT/SIGTERM, exit 0; a bad endpoint is one line, exit 2.
"""

from __future__ import annotations

import json
import signal
import sys
import threading

from missions.cli import UsageError, setup_logging


def add_arguments(parser) -> None:
    parser.add_argument("--listen", action="append", metavar="EP", required=True,
                        help="endpoint to listen on, repeatable (e.g. tcp/0.0.0.0:7447)")
    parser.add_argument("--connect", action="append", metavar="EP", default=[],
                        help="other routers to connect to, repeatable")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")


def run(args) -> int:
    import zenoh

    from link_emulator.emulator.zenoh_io import _short

    setup_logging(args.verbose)
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"router"')
    cfg.insert_json5("listen/endpoints", json.dumps(args.listen))
    cfg.insert_json5("connect/endpoints", json.dumps(args.connect))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    try:
        session = zenoh.open(cfg)
    except zenoh.ZError as exc:
        raise UsageError(f"zenoh router: {_short(exc)} (listen {args.listen}, connect {args.connect or '-'})") from None
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        sys.stderr.write(f"zenoh router listen {','.join(args.listen)} connect {','.join(args.connect) or '-'}; ready\n")
        sys.stderr.flush()
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
        for s, h in old.items():
            signal.signal(s, h)
    return 0
