"""Injected link faults: scheduled blackouts and ``link/fault`` requests, applied over the fates.

An outage is a PER (1 = blackout) that holds for some vehicles (or all) between two wall
times. It is applied *after* the normal fate draws of a batch (``BatchDecider``): every
datagram still takes its usual draws, keyed and streamed, so an outage never shifts the
draws of any other datagram. A PER strictly between 0 and 1 takes one extra draw from a
stream of its own (seeded from ``--seed``). Times given by users are sim seconds (wall =
sim / speed-up). Pure: the wall time comes from the datagrams' ingress stamps, no I/O.
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass, field

import numpy as np

FAULT_STREAM = 0xFA17  # spawn key of the fault draws (apart from the per-vehicle streams)
MAX_OUTAGES = 256  # a flood of fault requests cannot grow the schedule without bound


@dataclass(frozen=True)
class Outage:
    """PER ``per`` for ``sysids`` (None: every vehicle) from ``start_t_s`` to ``end_t_s`` (wall, UNIX s)."""

    start_t_s: float
    end_t_s: float
    per: float = 1.0
    sysids: frozenset | None = None
    source: str = "schedule"

    def covers(self, sysid: int, t_s: float) -> bool:
        return self.start_t_s <= t_s < self.end_t_s and (self.sysids is None or sysid in self.sysids)


def parse_blackout(text: str) -> tuple[float, float]:
    """``START_S:DURATION_S`` (sim seconds) -> (start_s, duration_s); ValueError with a clear line."""
    start, sep, duration = text.partition(":")
    try:
        start_s, duration_s = float(start), float(duration)
    except ValueError:
        raise ValueError(f"blackout {text!r} must be START_S:DURATION_S (sim seconds)") from None
    if not sep or not (math.isfinite(start_s) and math.isfinite(duration_s)) or start_s < 0 or duration_s <= 0:
        raise ValueError(f"blackout {text!r}: START_S must be >= 0 and DURATION_S > 0 (finite sim seconds)")
    return start_s, duration_s


def parse_fault_request(payload: bytes, now_t_s: float, speedup: float, known_sysids: frozenset) -> Outage:
    """A ``link/fault`` JSON request -> an Outage starting ``start_in_s`` (sim s, default 0) from now.

    ``{"per": 1.0, "duration_s": 30, "sysids": [1, 2] | "all", "start_in_s": 0}``. ValueError
    names what is wrong (bad JSON, missing duration, PER outside [0, 1], unknown sysids).
    """
    try:
        req = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"not JSON ({exc})") from None
    if not isinstance(req, dict):
        raise ValueError("must be a JSON object")
    extra = set(req) - {"per", "duration_s", "sysids", "start_in_s"}
    if extra:
        raise ValueError(f"unknown field(s) {sorted(extra)}")
    per, duration_s, start_in_s = req.get("per", 1.0), req.get("duration_s"), req.get("start_in_s", 0.0)
    for name, v in (("per", per), ("duration_s", duration_s), ("start_in_s", start_in_s)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{name} must be a finite number, got {v!r}")
    if not 0.0 <= per <= 1.0 or duration_s <= 0 or start_in_s < 0:
        raise ValueError("need 0 <= per <= 1, duration_s > 0, start_in_s >= 0")
    sysids = req.get("sysids", "all")
    if sysids == "all":
        chosen = None
    elif isinstance(sysids, list) and sysids and all(isinstance(s, int) and not isinstance(s, bool) for s in sysids):
        unknown = sorted(set(sysids) - known_sysids)
        if unknown:
            raise ValueError(f"sysids {unknown} are not vehicles of this run")
        chosen = frozenset(sysids)
    else:
        raise ValueError(f'sysids must be "all" or a non-empty list of ints, got {sysids!r}')
    start = now_t_s + start_in_s / speedup
    return Outage(start, start + duration_s / speedup, float(per), chosen, "link/fault")


@dataclass
class FaultSchedule:
    """The outages of one bs edge; ``apply`` masks a batch's fates. Thread-safe ``add``."""

    seed: int = 0
    outages: list[Outage] = field(default_factory=list)
    dropped: list[int] = field(default_factory=list)  # per outage: datagrams it dropped
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    _rng: np.random.Generator | None = field(default=None, repr=False)

    def add(self, outage: Outage) -> bool:
        """Add ``outage``; False (not added) once MAX_OUTAGES are held."""
        with self._lock:
            if len(self.outages) >= MAX_OUTAGES:
                return False
            self.outages = [*self.outages, outage]  # copy on write: apply() reads without the lock
            self.dropped = [*self.dropped, 0]
            return True

    def apply(self, txs, ok: list[bool]) -> int:
        """Set ``ok[i] = False`` for transmissions an outage kills; returns how many it killed.

        A transmission is hit when its vehicle (or, for a peer copy, the sender or the
        receiver) is covered at its ingress time.
        """
        outages = self.outages
        if not outages:
            return 0
        killed = 0
        for i, (direction, sysid, peer, _info, _payload, t_in) in enumerate(txs):
            if not ok[i]:
                continue
            for k, o in enumerate(outages):
                if o.covers(sysid, t_in) or (direction == "peer" and o.covers(peer, t_in)):
                    if o.per >= 1.0 or (o.per > 0.0 and self._draw() < o.per):
                        ok[i] = False
                        self.dropped[k] += 1
                        killed += 1
                    break
        return killed

    def _draw(self) -> float:
        if self._rng is None:
            self._rng = np.random.default_rng([self.seed, FAULT_STREAM])
        return float(self._rng.random())

    def snapshot(self, now_t_s: float) -> list[dict]:
        return [{"source": o.source, "start_t_s": o.start_t_s, "end_t_s": o.end_t_s, "per": o.per,
                 "sysids": "all" if o.sysids is None else sorted(o.sysids),
                 "active": o.start_t_s <= now_t_s < o.end_t_s, "dropped": n}
                for o, n in zip(self.outages, self.dropped)]
