"""The vehicle side of the MAVLink mission protocol (upload, download, clear).

Upload: MISSION_COUNT -> MISSION_REQUEST_INT(seq) ... -> MISSION_ITEM_INT / MISSION_ITEM ->
MISSION_ACK, with re-requests after ``timeout_s`` (``retries`` times, then the upload is
cancelled; ``retries=None``: never, for lockstep vehicles, whose control frames are reliable
and whose runs must not depend on how fast the machine is). Download: MISSION_REQUEST_LIST ->
MISSION_COUNT, then MISSION_REQUEST_INT or legacy MISSION_REQUEST answered with MISSION_ITEM_INT / MISSION_ITEM. Fence and rally
plans are stored and echoed but not flown.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Callable

from .convert import ConversionError, MissionItem, item_from_mavlink, item_to_mavlink, mav

log = logging.getLogger(__name__)

Reply = Callable[[object], None]
MISSION = mav.MAV_MISSION_TYPE_MISSION
_TYPES = {mav.MAV_MISSION_TYPE_MISSION, mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY}


@dataclass
class _Upload:
    count: int
    mission_type: int
    reply: Reply
    peer: tuple[int, int]
    items: list[MissionItem] = field(default_factory=list)
    deadline_s: float = 0.0
    tries: int = 0


class MissionServer:
    """Mission protocol state machine; ``on_installed(items)`` fires on a complete mission upload."""

    def __init__(self, sysid: int, origin, on_installed: Callable[[list[MissionItem]], None],
                 timeout_s: float = 0.4, retries: int | None = 5) -> None:
        self.sysid = sysid
        self.origin = origin
        self.on_installed = on_installed
        self.timeout_s = timeout_s
        self.retries = retries
        self.plans: dict[int, list[MissionItem]] = {t: [] for t in _TYPES}
        self._upload: _Upload | None = None
        self.counters = {"uploads": 0, "upload_failed": 0, "downloads": 0, "rerequests": 0, "duplicate_items": 0}

    @property
    def items(self) -> list[MissionItem]:
        return self.plans[MISSION]

    def install(self, items: list[MissionItem]) -> None:
        """Replace the mission plan (from a completed upload or an onboard app)."""
        self.plans[MISSION] = list(items)
        self.on_installed(self.plans[MISSION])

    # -- dispatch --------------------------------------------------------------------
    def handle(self, msg, reply: Reply, wall_s: float) -> bool:
        """Handle a mission-protocol message; False if it is not one."""
        kind = msg.get_type()
        handler = getattr(self, "_on_" + kind.lower(), None)
        if handler is None:
            return False
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        handler(msg, reply, peer, wall_s)
        return True

    def _ack(self, reply: Reply, peer, result: int, mission_type: int) -> None:
        reply(mav.MAVLink_mission_ack_message(peer[0], peer[1], result, mission_type))

    def _on_mission_count(self, msg, reply, peer, wall_s):
        mtype = getattr(msg, "mission_type", MISSION)
        if mtype not in _TYPES:
            self._ack(reply, peer, mav.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if msg.count == 0:
            self._upload = None
            self._finish(mtype, [], reply, peer)
            return
        self._upload = _Upload(int(msg.count), mtype, reply, peer)
        self._request(wall_s)

    def _request(self, wall_s: float) -> None:
        up = self._upload
        seq = len(up.items)
        up.reply(mav.MAVLink_mission_request_int_message(up.peer[0], up.peer[1], seq, up.mission_type))
        up.deadline_s = wall_s + self.timeout_s

    def _on_item(self, msg, reply, peer, wall_s):
        up = self._upload
        if up is None or peer != up.peer or getattr(msg, "mission_type", MISSION) != up.mission_type:
            return
        if msg.seq < len(up.items):  # a duplicate (resend crossing our request): already have it
            self.counters["duplicate_items"] += 1
            return
        if msg.seq != len(up.items):
            self.counters["rerequests"] += 1
            self._request(wall_s)
            return
        try:
            item = item_from_mavlink(msg, self.origin, up.mission_type)
        except ConversionError as exc:
            log.info("sys %d: mission item %d rejected: %s", self.sysid, msg.seq, exc)
            self._upload = None
            self.counters["upload_failed"] += 1
            self._ack(reply, peer, mav.MAV_MISSION_UNSUPPORTED_FRAME, up.mission_type)
            return
        up.items.append(item)
        up.tries = 0
        if len(up.items) < up.count:
            self._request(wall_s)
        else:
            self._upload = None
            self._finish(up.mission_type, up.items, reply, peer)

    _on_mission_item_int = _on_item
    _on_mission_item = _on_item

    def _finish(self, mtype, items, reply, peer) -> None:
        self.counters["uploads"] += 1
        self._ack(reply, peer, mav.MAV_MISSION_ACCEPTED, mtype)
        if mtype == MISSION:
            self.install(items)
        else:
            self.plans[mtype] = list(items)

    def _on_mission_request_list(self, msg, reply, peer, wall_s):
        mtype = getattr(msg, "mission_type", MISSION)
        if mtype not in _TYPES:
            self._ack(reply, peer, mav.MAV_MISSION_UNSUPPORTED, mtype)
            return
        self.counters["downloads"] += 1
        reply(mav.MAVLink_mission_count_message(peer[0], peer[1], len(self.plans[mtype]), mtype))

    def _send_item(self, msg, reply, peer, legacy: bool):
        mtype = getattr(msg, "mission_type", MISSION)
        plan = self.plans.get(mtype, [])
        if not 0 <= msg.seq < len(plan):
            self._ack(reply, peer, mav.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        reply(item_to_mavlink(plan[msg.seq], peer[0], peer[1], legacy=legacy))

    def _on_mission_request_int(self, msg, reply, peer, wall_s):
        self._send_item(msg, reply, peer, legacy=False)

    def _on_mission_request(self, msg, reply, peer, wall_s):
        self._send_item(msg, reply, peer, legacy=True)

    def _on_mission_clear_all(self, msg, reply, peer, wall_s):
        mtype = getattr(msg, "mission_type", MISSION)
        if mtype == mav.MAV_MISSION_TYPE_ALL:
            for t in _TYPES:
                self.plans[t] = []
            self.install([])
        elif mtype in _TYPES:
            if mtype == MISSION:
                self.install([])
            else:
                self.plans[mtype] = []
        self._ack(reply, peer, mav.MAV_MISSION_ACCEPTED, mtype)

    def _on_mission_ack(self, msg, reply, peer, wall_s):
        pass  # end of a download; nothing to do

    # -- timeouts --------------------------------------------------------------------
    def tick(self, wall_s: float) -> None:
        up = self._upload
        if up is None or wall_s < up.deadline_s:
            return
        if self.retries is not None and up.tries >= self.retries:
            log.info("sys %d: mission upload timed out at item %d/%d", self.sysid, len(up.items), up.count)
            self._upload = None
            self.counters["upload_failed"] += 1
            self._ack(up.reply, up.peer, mav.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)
            return
        up.tries += 1
        self.counters["rerequests"] += 1
        self._request(wall_s)
