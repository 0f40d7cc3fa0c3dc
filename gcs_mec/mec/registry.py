"""Vehicles known to the MEC, by system id: admission, kind, liveness, timeouts, rejoin.

Admission (docs/drop-in.md, "Admission"): a system is admitted (gets a record) only by a
HEARTBEAT, MAVLink's discovery convention; frames from systems not yet admitted are counted
(``no_heartbeat``) and must be dropped by the caller (``seen`` returns no record for them).
``max_vehicles`` caps the records: the ``expected`` system ids (the swarm's own vehicles) are
always admitted (their slots are reserved), any other system only while fewer than
``max_vehicles - len(expected)`` others hold a record; one more is refused and counted
(``max_vehicles``), never folded into a used slot. A lost vehicle keeps its record (and slot)
and rejoins by its next HEARTBEAT.

A record's ``kind`` says how the MEC guides it: ``"swarm"`` (a dialect vehicle that runs the
onboard brain and speaks SWARM_*) or ``"external"`` (a standard MAVLink vehicle guided with
standard messages by a plug-in). ``admit(sysid, first_heartbeat)`` is the pluggable
classification policy (``None`` refuses, counted as ``refused``); the default admits dialect
vehicles that were expected and treats unknown system ids as external vehicles.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Iterable

log = logging.getLogger(__name__)

SWARM = "swarm"
EXTERNAL = "external"
DROP_REASONS = ("no_heartbeat", "max_vehicles", "refused")


@dataclass
class VehicleRecord:
    sysid: int
    kind: str
    addr: tuple[str, int] | None = None
    first_seen_s: float = float("nan")
    last_seen_s: float = float("nan")
    alive: bool = False
    joins: int = 0
    timeouts: int = 0
    mode: int = 0
    converged: bool = False
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class RegistryEvent:
    kind: str  # "joined" | "rejoined" | "timed_out" | "refused" | "readmitted" (after an MEC --resume)
    sysid: int
    t_s: float


class Registry:
    """Vehicles by system id. Times are the caller's clock (wall seconds)."""

    def __init__(self, expected: Iterable[int] = (), *, timeout_s: float = 3.0,
                 admit: Callable[[int, object], str | None] | None = None, max_vehicles: int | None = None):
        self.timeout_s = float(timeout_s)
        self.expected = set(int(s) for s in expected)
        if max_vehicles is not None and max_vehicles < len(self.expected):
            raise ValueError(f"max_vehicles {max_vehicles} is less than the {len(self.expected)} expected vehicles")
        self.max_vehicles = max_vehicles
        self.records: dict[int, VehicleRecord] = {}
        self._admit = admit or self._default_admit
        self.refused: dict[int, str] = {}  # sysid -> why its HEARTBEATs were refused (at most 255 entries)
        self.dropped: Counter[str] = Counter({r: 0 for r in DROP_REASONS})  # frames dropped, by reason
        self.first_dropped_s: dict[str, float] = {}
        # no live record can time out before this: the oldest live last_seen_s + timeout at the last
        # full sweep, lowered when a record comes alive (last_seen_s only grows); the MEC sweeps every poll
        self._quiet_until_s = -math.inf
        self._quiet_n = -1  # the record count it was computed for (records added otherwise: recompute)

    def _default_admit(self, sysid: int, msg) -> str | None:
        return SWARM if sysid in self.expected else EXTERNAL

    def _full(self, sysid: int) -> bool:
        if self.max_vehicles is None or sysid in self.expected:
            return False
        others = sum(1 for s in self.records if s not in self.expected)
        return others >= self.max_vehicles - len(self.expected)

    def _drop(self, reason: str, sysid: int, addr, now_s: float, msg) -> RegistryEvent | None:
        """Count (and rate-log: 1st, 2nd, 4th, ... of a reason) a frame of a system without a record."""
        n = self.dropped[reason] = self.dropped[reason] + 1
        self.first_dropped_s.setdefault(reason, now_s)
        what = msg.get_type() if msg is not None else "frame"
        log.log(logging.DEBUG if n & (n - 1) else logging.WARNING,
                "dropped %s from sysid %d at %s: %s (%d %s so far)", what, sysid, addr, reason, n, reason)
        if reason != "no_heartbeat" and sysid not in self.refused:
            self.refused[sysid] = reason
            return RegistryEvent("refused", sysid, now_s)
        return None

    def seen(self, sysid: int, addr, now_s: float, msg=None) -> RegistryEvent | None:
        """Note a frame from ``sysid``; return a join/rejoin/refused event when its status changes.

        Only a HEARTBEAT admits a system or brings a lost one back; afterwards any frame keeps it
        alive. Without a record after this call (``get(sysid) is None``) the frame must be dropped.
        """
        is_heartbeat = msg is not None and msg.get_type() == "HEARTBEAT"
        rec = self.records.get(sysid)
        if rec is None:
            if not is_heartbeat:
                return self._drop("no_heartbeat", sysid, addr, now_s, msg)
            if self._full(sysid):
                return self._drop("max_vehicles", sysid, addr, now_s, msg)
            kind = self._admit(sysid, msg)
            if kind is None:
                return self._drop("refused", sysid, addr, now_s, msg)
            rec = self.records[sysid] = VehicleRecord(sysid, kind, addr, first_seen_s=now_s)
        if not rec.alive and not is_heartbeat:
            return None  # a lost vehicle comes back by its HEARTBEAT
        rec.addr = addr
        rec.last_seen_s = now_s
        if is_heartbeat and rec.alive and rec.extra.pop("resumed", False):  # restored from the journal
            log.info("vehicle %d (%s) readmitted from %s", sysid, rec.kind, addr)
            return RegistryEvent("readmitted", sysid, now_s)
        if not rec.alive:
            rec.alive = True
            rec.joins += 1
            self._quiet_until_s = min(self._quiet_until_s, now_s + self.timeout_s)
            event = "joined" if rec.joins == 1 else "rejoined"
            log.info("vehicle %d (%s) %s from %s", sysid, rec.kind, event, addr)
            return RegistryEvent(event, sysid, now_s)
        return None

    def admission_summary(self) -> dict:
        """For summary.json: admitted count, cap, frames dropped by reason, refused systems."""
        return {"admitted": len(self.records), "max_vehicles": self.max_vehicles,
                "dropped_frames": {r: int(self.dropped[r]) for r in DROP_REASONS},
                "refused_systems": {str(s): why for s, why in sorted(self.refused.items())}}

    def sweep(self, now_s: float) -> list[RegistryEvent]:
        """Mark vehicles silent for longer than the timeout as lost (at once when none can be yet)."""
        if now_s <= self._quiet_until_s and len(self.records) == self._quiet_n:
            return []
        events = []
        oldest = math.inf
        for rec in self.records.values():
            if not rec.alive:
                continue
            if now_s - rec.last_seen_s > self.timeout_s:
                rec.alive = False
                rec.timeouts += 1
                log.warning("vehicle %d timed out (silent %.1f s)", rec.sysid, now_s - rec.last_seen_s)
                events.append(RegistryEvent("timed_out", rec.sysid, now_s))
            elif rec.last_seen_s < oldest:
                oldest = rec.last_seen_s
        self._quiet_until_s, self._quiet_n = oldest + self.timeout_s, len(self.records)
        return events

    def reset_sweep(self) -> None:
        """Records were put in from outside (a journal restore): the next sweep looks at every one."""
        self._quiet_until_s, self._quiet_n = -math.inf, -1

    def alive(self, kind: str | None = None) -> list[VehicleRecord]:
        return [r for r in self.records.values() if r.alive and (kind is None or r.kind == kind)]

    def get(self, sysid: int) -> VehicleRecord | None:
        return self.records.get(sysid)

    def __contains__(self, sysid: int) -> bool:
        return sysid in self.records

    def __len__(self) -> int:
        return len(self.records)
