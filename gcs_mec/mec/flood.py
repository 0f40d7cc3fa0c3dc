"""The MEC endpoint's flood limits: which ``FloodGuard`` a run gets, and its summary block.

The limiter itself is ``link_emulator.ratelimit`` (one implementation for the emulator and the
MEC). The swarm's own vehicles reach the MEC through the emulator, one source address each,
at a rate that scales with the speed-up; external autopilots (``serve``, ``--swarm --listen``)
stream telemetry at tens of messages per second, so their limit has a floor.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

from link_emulator.ratelimit import FloodGuard, default_limit

log = logging.getLogger("gcs_mec.mec.flood")

EXTERNAL_FLOOR_HZ = 400.0  # per source: ArduPilot/PX4 stream rates summed stay well below


def mec_flood_guard(speedup: float, rate_hz: float | None = None, burst: float | None = None, *,
                    external: bool = False, clock: Callable[[], float] = time.monotonic) -> FloodGuard:
    """The guard of one MEC endpoint (``rate_hz`` 0 disables it)."""
    limit = default_limit(speedup, rate_hz, burst, floor_hz=EXTERNAL_FLOOR_HZ if external else 0.0)
    return FloodGuard(limit, clock, log, "MEC endpoint")


def add_rate_limit_arguments(parser, where: str = "the MEC endpoint") -> None:
    """``--rate-limit-hz`` and ``--rate-burst`` (serve, --swarm)."""
    from missions.cli import number

    parser.add_argument("--rate-limit-hz", type=number(float, min_value=0.0, max_value=1e6), default=None, metavar="HZ",
                        help=f"flood limit per UDP source and per sysid at {where}, datagrams/s (default 4x a "
                             f"vehicle's normal rate at the speed-up, at least {EXTERNAL_FLOOR_HZ:g} for external "
                             "vehicles; 0 = off; docs/faults.md)")
    parser.add_argument("--rate-burst", type=number(float, min_value=1.0, max_value=1e6), default=None, metavar="N",
                        help="datagrams a source may send at once above the rate (default max(100, one second at the rate))")


def flood_summary(guard: FloodGuard | None) -> dict | None:
    """The summary.json ``rate_limit`` block (None without a guard)."""
    return None if guard is None else guard.snapshot()
