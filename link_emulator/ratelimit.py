"""Flood protection: per-key token buckets (sans-IO, injected clock), shared by the emulator and the MEC.

A source (a UDP address, a sysid) may send ``rate_hz`` datagrams per second on average and
``burst`` at once. Everything above is rejected and counted per kind of key; the caller logs
with :class:`DoublingLog` (1st, 2nd, 4th, 8th ... rejection), so a flood cannot fill the log.
The default rate is a multiple of what one vehicle normally sends (:func:`default_limit`),
so one source at 10x the normal rate is cut back to a few times normal and cannot starve
the others. Nothing here does I/O or reads a clock of its own.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable, Hashable
from dataclasses import dataclass

# What one swarm vehicle sends (and receives) per direction, measured from a --swarm run's
# link stats (4 vehicles, speedup 10: 11.5 up, 13.8 down per s): about 1.3 per sim second
# plus heartbeats and acks that do not scale with the speed-up.
NORMAL_PER_SIM_S = 1.5
NORMAL_FIXED_HZ = 2.0
DEFAULT_MULTIPLE = 4.0  # a source may send 4x normal; a 10x flood is cut to 4x
# A detour upload is up to 32 waypoints + 2 items, one MISSION_REQUEST_INT each from the
# vehicle, answered within milliseconds; two uploads in consecutive rounds (79 datagrams in 3 s
# from one vehicle at --swarm 200) passed a burst of 50 only in part. 100 lets two whole
# uploads and the streams beside them through; a flood is still cut to the rate after it.
MIN_BURST = 100.0
OTHER = "other"  # the shared key of sources beyond a table's bound
EMULATOR_FLOOR_HZ = 100.0  # the emulator CLI's default never goes below (autopilots stream telemetry)


def normal_rate_hz(speedup: float) -> float:
    """Datagrams per second one vehicle normally sends in one direction at ``speedup``."""
    return NORMAL_PER_SIM_S * speedup + NORMAL_FIXED_HZ


@dataclass(frozen=True)
class RateLimit:
    """``rate_hz`` datagrams/s sustained, ``burst`` at once; ``rate_hz`` 0 (or inf) disables."""

    rate_hz: float
    burst: float

    def __post_init__(self) -> None:
        if not (self.rate_hz >= 0 and not math.isnan(self.rate_hz)):
            raise ValueError(f"rate limit must be >= 0 datagrams/s, got {self.rate_hz!r}")
        if not (self.burst >= 1 and math.isfinite(self.burst)):
            raise ValueError(f"rate-limit burst must be a finite number >= 1, got {self.burst!r}")

    @property
    def enabled(self) -> bool:
        return 0 < self.rate_hz < math.inf

    def as_dict(self) -> dict:
        return {"rate_hz": self.rate_hz, "burst": self.burst}


def default_limit(speedup: float, rate_hz: float | None = None, burst: float | None = None,
                  floor_hz: float = 0.0) -> RateLimit:
    """``rate_hz`` (default DEFAULT_MULTIPLE x the normal rate, at least ``floor_hz``) and a burst
    of one second at that rate (at least MIN_BURST)."""
    if rate_hz is None:
        rate_hz = max(floor_hz, DEFAULT_MULTIPLE * normal_rate_hz(speedup))
    if burst is None:
        burst = max(MIN_BURST, rate_hz if math.isfinite(rate_hz) else MIN_BURST)
    return RateLimit(float(rate_hz), float(burst))


class TokenBuckets:
    """One token bucket per key; ``allow(key)`` takes a token or says no (and counts it).

    At most ``max_keys`` buckets are kept (a flood from many source ports cannot grow memory):
    past that the oldest bucket is forgotten, which only ever lets a source through sooner.
    """

    def __init__(self, limit: RateLimit, clock: Callable[[], float], max_keys: int = 4096) -> None:
        self.limit, self.clock, self.max_keys = limit, clock, max_keys
        self._buckets: dict[Hashable, list[float]] = {}  # key -> [tokens, last_t_s]
        self.rejected: Counter = Counter()  # key -> datagrams refused

    def allow(self, key: Hashable, now_s: float | None = None) -> bool:
        if not self.limit.enabled:
            return True
        now_s = self.clock() if now_s is None else now_s
        bucket = self._buckets.get(key)
        if bucket is None:
            if len(self._buckets) >= self.max_keys:
                self._buckets.pop(next(iter(self._buckets)))
            bucket = self._buckets[key] = [self.limit.burst, now_s]
        else:
            elapsed = max(0.0, now_s - bucket[1])
            bucket[0] = min(self.limit.burst, bucket[0] + elapsed * self.limit.rate_hz)
            bucket[1] = now_s
        if bucket[0] >= 1.0:
            bucket[0] -= 1.0
            return True
        if key in self.rejected or len(self.rejected) < self.max_keys:
            self.rejected[key] += 1
        else:  # bounded: sources beyond max_keys are counted together
            self.rejected[OTHER] += 1
        return False

    @property
    def total_rejected(self) -> int:
        return sum(self.rejected.values())


class DoublingLog:
    """WARNING at the 1st, 2nd, 4th, 8th ... occurrence of a key, DEBUG otherwise (at most
    ``max_keys`` keys are told apart; the rest share one count)."""

    def __init__(self, logger: logging.Logger, max_keys: int = 4096) -> None:
        self._log, self.max_keys = logger, max_keys
        self._n: Counter = Counter()

    def __call__(self, key: Hashable, fmt: str, *args) -> None:
        if key not in self._n and len(self._n) >= self.max_keys:
            key = OTHER
        n = self._n[key] = self._n[key] + 1
        self._log.log(logging.DEBUG if n & (n - 1) else logging.WARNING, fmt + " (%d so far)", *args, n)


class FloodGuard:
    """Per-source-address and per-sysid limits of one ingress point; the rejections by reason.

    ``admit(addr, sysid)`` checks the address first (cheap, before any parsing), then the
    sysid when known. Reasons: ``rate_limited_address``, ``rate_limited_sysid``.
    """

    def __init__(self, limit: RateLimit, clock: Callable[[], float], logger: logging.Logger, where: str) -> None:
        self.by_address = TokenBuckets(limit, clock)
        self.by_sysid = TokenBuckets(limit, clock)
        self.limit, self.where = limit, where
        self.enabled = limit.enabled  # off: callers may skip the checks (every datagram passes)
        self._warn = DoublingLog(logger)

    def admit_address(self, addr: Hashable, now_s: float | None = None) -> bool:
        if self.by_address.allow(addr, now_s):
            return True
        self._warn(("address", addr), "%s: rate limit %.0f/s: datagram from %s dropped", self.where,
                   self.limit.rate_hz, addr)
        return False

    def admit_sysid(self, sysid: int, now_s: float | None = None) -> bool:
        if self.by_sysid.allow(sysid, now_s):
            return True
        self._warn(("sysid", sysid), "%s: rate limit %.0f/s: frame of sysid %d dropped", self.where,
                   self.limit.rate_hz, sysid)
        return False

    def snapshot(self) -> dict:
        """JSON-ready: the limit and what was refused (totals and the worst sources)."""
        top_addr = self.by_address.rejected.most_common(8)
        return {
            **self.limit.as_dict(),
            "rate_limited_address": self.by_address.total_rejected,
            "rate_limited_sysid": self.by_sysid.total_rejected,
            "by_address": {_addr_text(a): n for a, n in top_addr},
            "by_sysid": {str(s): n for s, n in sorted(self.by_sysid.rejected.items())},
        }


def _addr_text(addr: Hashable) -> str:
    """``host:port``, or ``sysid/host:port`` for a per-port key ``(sysid, host, port)``."""
    if isinstance(addr, tuple) and len(addr) == 2:
        return f"{addr[0]}:{addr[1]}"
    if isinstance(addr, tuple) and len(addr) == 3:
        return f"{addr[0]}/{addr[1]}:{addr[2]}"
    return str(addr)
