"""Batched per-datagram records on ``swarm/<run>/link/packets`` (columnar JSON, format 2).

The bs edge appends one row per transmission attempt (cheap: a tuple in a list) and a
flusher thread publishes every ``packet_batch_s`` (default 50 ms) one sample holding all
rows since the last one, column by column::

    {"format": "link_packets", "version": 2, "seq": 17, "n": 3, "role": "bs-edge",
     "t_s": [...], "dir": ["up", "down", "peer"], "sysid": [...], "peer": [...],
     "msg": [...], "delivered": [...], "latency_s": [0.012, null, ...], "bytes": [...],
     "per": [...]}

Every column has ``n`` entries; row i across the columns is one datagram (the fields of
the old one-record-per-datagram JSON, same meaning and units). ``seq`` counts batches
from 0 per publisher, so a subscriber can tell a missed batch (``decode`` reports gaps).
Batches are published with congestion control BLOCK on the flusher thread only: the data
path never waits for a packet subscriber. The JSON is written and read by orjson (about 15x
faster than the standard library on these columns; same JSON), with ``json`` as the fallback
when orjson is missing or refuses a payload (``NaN`` in a legacy record).
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterable

try:
    import orjson
except ImportError:  # pragma: no cover - a core dependency; the standard library does the same job slower
    orjson = None

FORMAT = "link_packets"
VERSION = 2
FIELDS = ("t_s", "dir", "sysid", "peer", "msg", "delivered", "latency_s", "bytes", "per", "ul_leg")
# ``ul_leg``: a peer copy's sender leg delivered (the p2p UL count), None on other rows; batches
# without the column (older publishers) decode with None there.
OPTIONAL_FIELDS = ("ul_leg",)


class PacketBuffer:
    """Thread-safe row buffer; ``take()`` returns and clears the rows."""

    def __init__(self) -> None:
        self._rows: list[tuple] = []
        self._lock = threading.Lock()

    def add(self, row: tuple) -> None:
        with self._lock:
            self._rows.append(row)

    def extend(self, rows: list[tuple]) -> None:
        with self._lock:
            self._rows.extend(rows)

    def take(self) -> list[tuple]:
        with self._lock:
            rows, self._rows = self._rows, []
        return rows

    def __len__(self) -> int:
        return len(self._rows)


def encode_batch(rows: list[tuple], seq: int, role: str = "bs-edge", shard: str | None = None) -> bytes:
    """Rows (tuples in ``FIELDS`` order) -> one columnar JSON payload. A sharded emulator
    adds ``"shard": "i/K"``; ``seq`` counts per shard."""
    cols = list(zip(*rows)) if rows else [()] * len(FIELDS)
    doc: dict = {"format": FORMAT, "version": VERSION, "seq": seq, "n": len(rows), "role": role}
    if shard is not None:
        doc["shard"] = shard
    for name, col in zip(FIELDS, cols):
        doc[name] = list(col)
    if orjson is not None:
        try:
            return orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY)
        except TypeError:  # a type orjson does not write: the standard library's rules
            pass
    return json.dumps(doc, separators=(",", ":")).encode()


def _loads(payload: bytes):
    if orjson is not None:
        try:
            return orjson.loads(payload)
        except orjson.JSONDecodeError:
            pass  # e.g. NaN (the standard library reads it), or not JSON at all: json says why
    return json.loads(payload)


class BatchError(ValueError):
    """A payload on link/packets that is neither a batch nor a legacy record."""


def decode_columns(payload: bytes) -> dict:
    """Payload -> {"seq", "n", field: list} (columns). Legacy records (one JSON object per
    datagram, or a list of them) are converted. Raises ``BatchError`` on anything else."""
    try:
        doc = _loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise BatchError(f"not JSON: {exc}") from None
    if isinstance(doc, dict) and doc.get("format") == FORMAT:
        n = doc.get("n")
        if not isinstance(n, int) or n < 0:
            raise BatchError("batch without a valid n")
        cols = {}
        for name in FIELDS:
            col = doc.get(name)
            if col is None and name in OPTIONAL_FIELDS:
                col = [None] * n
            if not isinstance(col, list) or len(col) != n:
                raise BatchError(f"column {name!r} missing or not {n} long")
            cols[name] = col
        cols["n"], cols["seq"], cols["shard"] = n, doc.get("seq"), doc.get("shard")
        return cols
    records = doc if isinstance(doc, list) else [doc]
    records = [r for r in records if isinstance(r, dict)]
    if not records:
        raise BatchError("neither a packet batch nor a packet record")
    cols = {name: [r.get(name) for r in records] for name in FIELDS}
    cols["n"], cols["seq"], cols["shard"] = len(records), None, None
    return cols


def rows_of(cols: dict) -> Iterable[dict]:
    """Columns -> one dict per datagram (the legacy record shape)."""
    names = FIELDS
    return (dict(zip(names, row)) for row in zip(*(cols[n] for n in names)))
