"""The MEC's Zenoh side: ground truth (evaluator only), the emulator's packet records and stats.

Subscriptions run on Zenoh's threads and only append to thread-safe buffers; the
coordinator drains them from its own loop. Loopback endpoints, multicast scouting off.
``link/packets`` carries columnar batches (``link_emulator.emulator.packets``, format 2);
they are queued as batches and expanded to one dict per datagram only when drained.
"""

from __future__ import annotations

import json
import logging
import threading
from collections import deque
from typing import Sequence
from link_emulator.emulator.zenoh_io import session_locators, zenoh_config  # one Zenoh config for every process

log = logging.getLogger(__name__)


class MecBus:
    """Subscribes ``swarm/<run>/truth/*``, ``.../link/packets`` and ``.../link/stats``."""

    def __init__(self, run_id: str, connect: Sequence[str] = (), listen: Sequence[str] = ()):
        import zenoh

        self.run_id = run_id
        self.truth: dict[int, dict] = {}
        self.packets: deque = deque()  # column batches (dicts of lists), see packets.decode_columns
        self.stats: dict = {}
        self.bad_records = 0
        self.packet_rows = 0  # datagram records received
        self.packet_batches = 0
        self.missed_batches = 0  # gaps in the batch sequence numbers
        self._next_seq: dict = {}  # shard (None: unsharded) -> next batch seq
        self._lock = threading.Lock()
        self.on_packets = None  # called (on Zenoh's thread) after each link/packets batch is queued
        self.session = zenoh.open(zenoh_config(listen=listen, connect=connect, mode="peer"))
        self._subs = [
            self.session.declare_subscriber(f"swarm/{run_id}/truth/*", self._on_truth),
            self.session.declare_subscriber(f"swarm/{run_id}/link/packets", self._on_packet),
            self.session.declare_subscriber(f"swarm/{run_id}/link/stats", self._on_stats),
        ]

    def locators(self) -> list[str]:
        """The endpoints this bus listens on (a ``tcp/HOST:0`` listener resolved to its port)."""
        return session_locators(self.session)

    def _decode(self, sample):
        try:
            return json.loads(sample.payload.to_bytes())
        except (ValueError, UnicodeDecodeError):
            self.bad_records += 1
            if self.bad_records == 1:
                log.warning("undecodable Zenoh record on %s", sample.key_expr)
            return None

    def _on_truth(self, sample) -> None:
        rec = self._decode(sample)
        if isinstance(rec, dict) and "sysid" in rec:
            with self._lock:
                self.truth[int(rec["sysid"])] = rec

    def _on_packet(self, sample) -> None:
        from link_emulator.emulator.packets import BatchError, decode_columns

        try:
            cols = decode_columns(sample.payload.to_bytes())
        except BatchError as exc:
            self.bad_records += 1
            if self.bad_records == 1:
                log.warning("undecodable packet batch on %s: %s", sample.key_expr, exc)
            return
        seq, shard = cols.get("seq"), cols.get("shard")  # a sharded emulator counts batches per shard
        if isinstance(seq, int):
            expected = self._next_seq.get(shard)
            if expected is not None and seq > expected:
                self.missed_batches += seq - expected
                log.warning("missed %d link/packets batch(es) before seq %d", seq - expected, seq)
            self._next_seq[shard] = seq + 1
        self.packet_rows += cols["n"]
        self.packet_batches += 1
        self.packets.append(cols)
        if self.on_packets is not None:
            self.on_packets()

    def _on_stats(self, sample) -> None:
        rec = self._decode(sample)
        if isinstance(rec, dict):
            with self._lock:
                self.stats = rec

    def truth_snapshot(self) -> dict[int, dict]:
        with self._lock:
            return dict(self.truth)

    def drain_packet_columns(self) -> list[dict]:
        """Received batches as columns ({field: list, "n", "seq"}), oldest first."""
        out = []
        while self.packets:
            try:
                out.append(self.packets.popleft())
            except IndexError:
                break
        return out

    def drain_packets(self) -> list[dict]:
        """Received datagram records, one dict each (fields of ``packets.FIELDS``), oldest first."""
        from link_emulator.emulator.packets import rows_of

        return [r for cols in self.drain_packet_columns() for r in rows_of(cols)]

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        try:
            self.session.close()
        except Exception:
            pass
