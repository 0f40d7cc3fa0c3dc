"""Lockstep rounds (docs/sitl.md, "Lockstep"): a round ends only when every exchange is settled.

:class:`RoundLedger` is the sans-IO core: it is told what happened (frames the MEC decoded,
the link emulator's per-datagram records on ``link/packets``, detour upload outcomes) and
answers with commands for the MEC to carry out; it has no sockets, threads or clocks.
Per agent (MEC modes) the round goes

    ul      waiting for its upload: arrived -> dl; the emulator recorded it dropped -> RETRY
            (dt2/rw2, while tries are left) or END (decide without a downlink); SW_LOCATED -> wait
    dl      the upload arrived; once no agent is in ``ul`` the MEC closes the collection (CLOSE:
            twin update, gbest, SWARM_GBEST to each uploader). The GBEST's record: dropped ->
            GBEST again (dt2/rw2) or END; delivered with an assistance request -> PLAN (the detour
            is uploaded before the agent decides, as batch applies it in the same iteration)
    detour  the upload (or the planner) failed -> END; else the agent decides on the mission
    wait    the agent decides on its own (GBEST, mission, END or located)
    done    its SW_DONE (decision and new cell) arrived

p2p: each receiver's n-1 peer copies are recorded by the emulator; once all are recorded and
one was dropped the agent gets END (it decides by itself when it heard every peer).
Round-control frames (ticks, RETRY, END, SW_DONE, missions) are made reliable by the link
emulator (its ``--lockstep``, which implies ``--reliable-control``), so only the swarm exchanges can be lost, with the batch
engine's keyed fates. The batch engine's counting follows from the frames and records alone.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

CLOSE, GBEST, RETRY, END, PLAN = "close", "gbest", "retry", "end", "plan"


@dataclass
class _Agent:
    phase: str
    ul_drops: int = 0
    dl_drops: int = 0
    assist: bool = False
    dl_delivered: bool = False


class RoundLedger:
    """Settlement of round ``k`` for ``sysids``: ``attempts`` upload tries per agent and round,
    ``dl_attempts`` (default: as many) downlink tries per delivered upload."""

    def __init__(self, k: int, sysids, mec: bool, attempts: int, dl_attempts: int | None = None):
        self.k = int(k)
        self.mec = bool(mec)
        self.attempts = int(attempts)
        self.dl_attempts = self.attempts if dl_attempts is None else int(dl_attempts)
        self.agents = {int(s): _Agent("ul" if mec else "wait") for s in sysids}
        self.closed = not self.mec
        self.peer_seen: Counter = Counter()  # receiver -> peer copies recorded
        self.peer_delivered: Counter = Counter()  # receiver -> peer copies delivered (END tells it how many)
        self.peer_dropped: set[int] = set()
        self.peer_ul_ok = 0  # sender legs delivered (the p2p UL count)
        self.dl_pending = 0  # SWARM_GBEST sent this round whose record has not come yet

    # ------------------------------------------------------------------ events
    def on_upload(self, s: int) -> list:
        return self._settle_upload(s, "dl")

    def on_located(self, s: int) -> list:
        return self._settle_upload(s, "wait")

    def _settle_upload(self, s: int, phase: str) -> list:
        """Agent ``s``'s upload slot is settled (an upload, or the located beacon): on to ``phase``."""
        a = self.agents.get(s)
        if a is None or a.phase != "ul":
            return []
        a.phase = phase
        return self._maybe_close()

    def on_assist(self, s: int) -> list:
        """An assistance request; one that arrives after its downlink's record (uplink latency)
        is planned at once."""
        a = self.agents.get(s)
        if a is None:
            return []
        a.assist = True
        if a.phase == "wait" and a.dl_delivered:
            a.phase = "detour"
            return [(PLAN, s)]
        return []

    def on_done(self, s: int, k: int) -> list:
        a = self.agents.get(s)
        if a is None or k != self.k:
            return []
        was_ul = a.phase == "ul"
        a.phase = "done"
        return self._maybe_close() if was_ul else []

    def on_record(self, rec: dict) -> list:
        """One of the emulator's per-datagram records."""
        s, msg, ok, direction = rec.get("sysid"), rec.get("msg"), bool(rec.get("delivered", True)), rec.get("dir")
        if direction == "peer" and msg == "SWARM_STATE":
            return self._on_peer(rec.get("peer"), ok, rec.get("ul_leg"))
        a = self.agents.get(s)
        if a is None:
            return []
        if direction == "up" and msg == "SWARM_STATE" and not ok and a.phase == "ul":
            a.ul_drops += 1
            if a.ul_drops < self.attempts:
                return [(RETRY, s)]
            a.phase = "wait"
            return [(END, s)] + self._maybe_close()
        if direction == "down" and msg == "SWARM_GBEST":
            self.dl_pending -= 1
        if direction == "down" and msg == "SWARM_GBEST" and a.phase == "dl":
            if ok:
                a.dl_delivered = True
                a.phase = "detour" if a.assist else "wait"
                return [(PLAN, s)] if a.assist else []
            a.dl_drops += 1
            if a.dl_drops < self.dl_attempts:
                self.dl_pending += 1
                return [(GBEST, s)]
            a.phase = "wait"
            return [(END, s)]
        return []

    def on_detour(self, s: int, started: bool) -> list:
        """The detour of ``s`` was uploaded (``started``) or could not be planned or uploaded."""
        a = self.agents.get(s)
        if a is None or a.phase != "detour":
            return []
        a.phase = "wait"
        return [] if started else [(END, s)]

    def on_gone(self, s: int) -> list:
        """``s`` timed out (heartbeat): stop waiting for it."""
        a = self.agents.pop(s, None)
        return self._maybe_close() if a is not None else []

    # ------------------------------------------------------------------ state
    @property
    def complete(self) -> bool:
        """Every agent decided, and every datagram of the round has its record (so no record of
        this round can arrive during the next one)."""
        if not all(a.phase == "done" for a in self.agents.values()):
            return False
        if self.mec:
            return self.dl_pending <= 0
        n = len(self.agents)
        return sum(self.peer_seen.values()) >= n * (n - 1)

    def open_agents(self) -> dict[int, str]:
        return {s: a.phase for s, a in self.agents.items() if a.phase != "done"}

    def _maybe_close(self) -> list:
        if self.closed or any(a.phase == "ul" for a in self.agents.values()):
            return []
        self.closed = True
        self.dl_pending += sum(a.phase == "dl" for a in self.agents.values())  # CLOSE answers each upload
        return [(CLOSE, None)]

    def _on_peer(self, receiver, ok: bool, ul_leg) -> list:
        self.peer_ul_ok += bool(ok if ul_leg is None else ul_leg)
        if receiver not in self.agents:
            return []
        self.peer_seen[receiver] += 1
        self.peer_delivered[receiver] += bool(ok)
        if not ok:
            self.peer_dropped.add(receiver)
        if self.peer_seen[receiver] == len(self.agents) - 1 and receiver in self.peer_dropped:
            return [(END, receiver)] if self.agents[receiver].phase != "done" else []
        return []


class LockstepStall(RuntimeError):
    """A lockstep round made no progress for too long (a vehicle or the emulator is gone); raised
    by the I/O shell (gcs_mec.mec.coordinator), which watches the ledger's progress on the wall clock."""
