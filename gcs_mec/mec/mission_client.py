"""Ground-side MAVLink mission protocol client: upload a waypoint mission to one vehicle.

MISSION_COUNT -> (MISSION_REQUEST_INT seq -> MISSION_ITEM_INT seq)* -> MISSION_ACK, then
COMMAND_LONG MAV_CMD_MISSION_START. Every upload is an independent state machine with
resends on timeout; its end is a per-vehicle :class:`UploadOutcome` (one vehicle's failure
never affects another's upload).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Callable

from . import messages as m

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class UploadOutcome:
    sysid: int
    ok: bool
    reason: str
    n_items: int
    resends: int
    tag: object = None


@dataclass
class _Upload:
    sysid: int
    items: list  # (lat_deg, lon_deg, rel_alt_m)
    deadline_s: float
    tag: object
    last: object = None
    resends: int = 0
    sent_items: set = field(default_factory=set)


class MissionUploader:
    """Drive many concurrent uploads; ``send(sysid, msg)`` and ``now()`` are injected."""

    def __init__(self, send: Callable, now: Callable[[], float], *, timeout_s: float = 0.25,
                 max_resends: int | None = 5):
        self.send = send
        self.now = now
        self.timeout_s = timeout_s
        self.max_resends = max_resends
        self.active: dict[int, _Upload] = {}

    def start(self, sysid: int, items: list, tag=None) -> None:
        """Begin uploading ``items`` to ``sysid`` (replaces an unfinished upload)."""
        if sysid in self.active:
            log.info("vehicle %d: new detour replaces an unfinished upload", sysid)
        up = _Upload(sysid, list(items), self.now() + self.timeout_s, tag)
        up.last = m.to_mission_count(sysid, len(items))
        self.active[sysid] = up
        self.send(sysid, up.last)

    def on_request(self, req: m.MissionRequest) -> None:
        up = self.active.get(req.sysid)
        if up is None or req.mission_type != 0:
            return
        if not 0 <= req.seq < len(up.items):
            log.warning("vehicle %d requested item %d of %d", req.sysid, req.seq, len(up.items))
            return
        lat, lon, alt = up.items[req.seq]
        up.last = m.to_mission_item(req.sysid, req.seq, lat, lon, alt)
        up.sent_items.add(req.seq)
        up.deadline_s = self.now() + self.timeout_s
        self.send(req.sysid, up.last)

    def on_ack(self, ack: m.MissionAck) -> UploadOutcome | None:
        up = self.active.get(ack.sysid)
        if up is None or ack.mission_type != 0:
            return None
        del self.active[ack.sysid]
        if ack.result == m.MISSION_ACCEPTED:
            self.send(ack.sysid, m.to_mission_start(ack.sysid))
            return UploadOutcome(ack.sysid, True, "accepted", len(up.items), up.resends, up.tag)
        log.warning("vehicle %d refused the mission (MAV_MISSION_RESULT %d)", ack.sysid, ack.result)
        return UploadOutcome(ack.sysid, False, f"MAV_MISSION_RESULT {ack.result}", len(up.items), up.resends, up.tag)

    def poll(self) -> list[UploadOutcome]:
        """Resend on timeout; give up after ``max_resends`` (None: never, as in lockstep, where
        control frames are reliable and a stall of either side must not change the run).
        Returns finished failures."""
        now = self.now()
        failed = []
        for sysid, up in list(self.active.items()):
            if now < up.deadline_s:
                continue
            if self.max_resends is not None and up.resends >= self.max_resends:
                del self.active[sysid]
                log.warning("vehicle %d: mission upload timed out after %d resends", sysid, up.resends)
                failed.append(UploadOutcome(sysid, False, "timeout", len(up.items), up.resends, up.tag))
                continue
            up.resends += 1
            up.deadline_s = now + self.timeout_s
            self.send(sysid, up.last)
        return failed

    def cancel(self, sysid: int) -> None:
        self.active.pop(sysid, None)
