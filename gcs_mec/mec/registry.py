"""Vehicles known to the MEC, by system id: kind, liveness from heartbeats, timeouts, rejoin.

A record's ``kind`` says how the MEC guides it: ``"swarm"`` (a dialect vehicle that runs the
onboard brain and speaks SWARM_*) or ``"external"`` (a standard MAVLink vehicle guided with
standard messages by a plug-in). ``admit(sysid, first_msg)`` is the pluggable admission /
classification policy; the default admits dialect vehicles that were expected and treats
unknown system ids as external vehicles (the security engineer may refuse them).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Callable, Iterable

log = logging.getLogger(__name__)

SWARM = "swarm"
EXTERNAL = "external"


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
    kind: str  # "joined" | "rejoined" | "timed_out" | "refused"
    sysid: int
    t_s: float


class Registry:
    """Vehicles by system id. Times are the caller's clock (wall seconds)."""

    def __init__(self, expected: Iterable[int] = (), *, timeout_s: float = 3.0,
                 admit: Callable[[int, object], str | None] | None = None):
        self.timeout_s = float(timeout_s)
        self.expected = set(int(s) for s in expected)
        self.records: dict[int, VehicleRecord] = {}
        self._admit = admit or self._default_admit
        self.refused: dict[int, int] = {}

    def _default_admit(self, sysid: int, msg) -> str | None:
        return SWARM if sysid in self.expected else EXTERNAL

    def seen(self, sysid: int, addr, now_s: float, msg=None) -> RegistryEvent | None:
        """Note any frame from ``sysid``; return a join/rejoin event when its status changes."""
        rec = self.records.get(sysid)
        if rec is None:
            kind = self._admit(sysid, msg)
            if kind is None:
                self.refused[sysid] = self.refused.get(sysid, 0) + 1
                if self.refused[sysid] == 1:
                    log.warning("refused vehicle sysid %d from %s", sysid, addr)
                return RegistryEvent("refused", sysid, now_s) if self.refused[sysid] == 1 else None
            rec = self.records[sysid] = VehicleRecord(sysid, kind, addr, first_seen_s=now_s)
        rec.addr = addr
        rec.last_seen_s = now_s
        if not rec.alive:
            rec.alive = True
            rec.joins += 1
            event = "joined" if rec.joins == 1 else "rejoined"
            log.info("vehicle %d (%s) %s from %s", sysid, rec.kind, event, addr)
            return RegistryEvent(event, sysid, now_s)
        return None

    def sweep(self, now_s: float) -> list[RegistryEvent]:
        """Mark vehicles silent for longer than the timeout as lost."""
        events = []
        for rec in self.records.values():
            if rec.alive and now_s - rec.last_seen_s > self.timeout_s:
                rec.alive = False
                rec.timeouts += 1
                log.warning("vehicle %d timed out (silent %.1f s)", rec.sysid, now_s - rec.last_seen_s)
                events.append(RegistryEvent("timed_out", rec.sysid, now_s))
        return events

    def alive(self, kind: str | None = None) -> list[VehicleRecord]:
        return [r for r in self.records.values() if r.alive and (kind is None or r.kind == kind)]

    def get(self, sysid: int) -> VehicleRecord | None:
        return self.records.get(sysid)

    def __contains__(self, sysid: int) -> bool:
        return sysid in self.records

    def __len__(self) -> int:
        return len(self.records)
