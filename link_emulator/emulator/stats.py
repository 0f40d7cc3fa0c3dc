"""Link accounting: attempts and deliveries per direction, vehicle and message name."""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, defaultdict
from collections.abc import Callable

from .config import DIRECTIONS


def _cell() -> dict:
    return {"attempts": 0, "delivered": 0, "bytes_attempted": 0, "bytes_delivered": 0}


def _add(c: dict, delivered: bool, nbytes: int) -> None:
    c["attempts"] += 1
    c["bytes_attempted"] += nbytes
    if delivered:
        c["delivered"] += 1
        c["bytes_delivered"] += nbytes


class LinkStats:
    """Thread-safe counters; ``snapshot()`` is the JSON of swarm/<run>/link/stats."""

    def __init__(self, run_id: str, role: str, clock: Callable[[], float] = time.time) -> None:
        self._lock = threading.Lock()
        self._clock = clock
        self._t0 = clock()
        self.run_id, self.role = run_id, role
        self._totals = {d: _cell() for d in DIRECTIONS}
        self._vehicles: dict[int, dict[str, dict]] = defaultdict(dict)
        self._messages: dict[str, dict[str, dict]] = {d: {} for d in DIRECTIONS}
        self._peer_legs = {"ul": {"attempts": 0, "ok": 0}, "dl": {"attempts": 0, "ok": 0}}
        self._latency = {d: {"n": 0, "sum_s": 0.0, "max_s": 0.0} for d in DIRECTIONS}
        self._events: Counter[str] = Counter()
        self._live: dict[str, list[Callable[[], int]]] = {}  # event -> counts kept by their one writer each (count_live)

    def record(self, direction: str, sysid: int, msg: str, delivered: bool, nbytes: int, latency_s: float | None = None, peer: int | None = None) -> None:
        """One transmission (attempt) on ``direction`` by/for vehicle ``sysid``."""
        with self._lock:
            self._record(direction, sysid, msg, delivered, nbytes, latency_s, peer)

    def _record(self, direction: str, sysid: int, msg: str, delivered: bool, nbytes: int, latency_s, peer) -> None:
        """Caller holds the lock."""
        _add(self._totals[direction], delivered, nbytes)
        _add(self._vehicles[sysid].setdefault(direction, _cell()), delivered, nbytes)
        if peer is not None and direction == "peer":
            _add(self._vehicles[peer].setdefault("peer_rx", _cell()), delivered, nbytes)
        _add(self._messages[direction].setdefault(msg, _cell()), delivered, nbytes)
        if delivered and latency_s is not None:
            lat = self._latency[direction]
            lat["n"] += 1
            lat["sum_s"] += latency_s
            lat["max_s"] = max(lat["max_s"], latency_s)

    def record_many(self, rows) -> None:
        """``record`` for many ``(direction, sysid, msg, delivered, nbytes, latency_s, peer)``: rows
        with the same cell keys are summed first (a batch has few), then applied under one lock."""
        cells: dict[tuple, list] = {}
        lat = {d: [0, 0.0, 0.0] for d in DIRECTIONS}
        for direction, sysid, msg, delivered, nbytes, latency_s, peer in rows:
            key = (direction, sysid, msg, peer if direction == "peer" else None)
            c = cells.get(key)
            if c is None:
                c = cells[key] = [0, 0, 0, 0]
            c[0] += 1
            c[2] += nbytes
            if delivered:
                c[1] += 1
                c[3] += nbytes
                if latency_s is not None:
                    acc = lat[direction]
                    acc[0] += 1
                    acc[1] += latency_s
                    acc[2] = max(acc[2], latency_s)
        with self._lock:
            for (direction, sysid, msg, peer), (n, ok, b_all, b_ok) in cells.items():
                targets = [self._totals[direction], self._vehicles[sysid].setdefault(direction, _cell()),
                           self._messages[direction].setdefault(msg, _cell())]
                if peer is not None:
                    targets.append(self._vehicles[peer].setdefault("peer_rx", _cell()))
                for t in targets:
                    t["attempts"] += n
                    t["delivered"] += ok
                    t["bytes_attempted"] += b_all
                    t["bytes_delivered"] += b_ok
            for direction, (n, total, mx) in lat.items():
                if n:
                    agg = self._latency[direction]
                    agg["n"] += n
                    agg["sum_s"] += total
                    agg["max_s"] = max(agg["max_s"], mx)

    def peer_legs_many(self, ul_ok, dl_ok) -> None:
        """Peer-leg outcomes of a batch (two sequences of bools)."""
        with self._lock:
            for leg, oks in (("ul", ul_ok), ("dl", dl_ok)):
                self._peer_legs[leg]["attempts"] += len(oks)
                self._peer_legs[leg]["ok"] += int(sum(oks))

    def peer_leg(self, leg: str, ok: bool) -> None:
        with self._lock:
            self._peer_legs[leg]["attempts"] += 1
            self._peer_legs[leg]["ok"] += int(ok)

    def count(self, event: str, n: int = 1) -> None:
        """A named event (``unparsed``, ``truth_rejected``, ``no_vehicle_address``, ...)."""
        with self._lock:
            self._events[event] += n

    def count_live(self, event: str, read: Callable[[], int]) -> None:
        """``event`` counts ``read()`` more: a per-datagram counter that its one writing thread
        keeps as a plain int (no lock per datagram), read when the events are."""
        self._live.setdefault(event, []).append(read)

    def _all_events(self) -> dict[str, int]:
        """The counted events and the live ones (caller holds the lock)."""
        out = dict(self._events)
        for event, reads in self._live.items():
            n = sum(read() for read in reads)
            if n:
                out[event] = out.get(event, 0) + n
        return out

    def events(self) -> dict[str, int]:
        with self._lock:
            return self._all_events()

    def snapshot(self, **extra) -> dict:
        now = self._clock()
        with self._lock:
            totals = {d: dict(c) for d, c in self._totals.items()}
            for d, c in totals.items():
                c["delivered_share"] = c["delivered"] / c["attempts"] if c["attempts"] else None
            latency = {
                d: {"n": v["n"], "mean_s": v["sum_s"] / v["n"] if v["n"] else None, "max_s": v["max_s"]}
                for d, v in self._latency.items()
            }
            return {
                "run": self.run_id,
                "role": self.role,
                "t_s": now,
                "uptime_s": now - self._t0,
                "totals": totals,
                "vehicles": {str(s): {d: dict(c) for d, c in v.items()} for s, v in sorted(self._vehicles.items())},
                "messages": {d: {m: dict(c) for m, c in sorted(v.items())} for d, v in self._messages.items()},
                "peer_legs": {k: dict(v) for k, v in self._peer_legs.items()},
                "latency": latency,
                "events": dict(sorted(self._all_events().items())),
                **extra,
            }


class RateLimitedWarning:
    """Logs the first few occurrences of a problem, then every 100th."""

    def __init__(self, logger: logging.Logger, first: int = 5) -> None:
        self._log, self._first, self._n = logger, first, 0

    def __call__(self, fmt: str, *args) -> None:
        self._n += 1
        if self._n <= self._first or self._n % 100 == 0:
            self._log.warning(fmt + " (occurrence %d)", *args, self._n)
