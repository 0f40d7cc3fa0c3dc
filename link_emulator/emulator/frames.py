"""MAVLink inspection for accounting and routing only (never for the drop decision).

Every datagram is classified exactly as a fresh robust pymavlink parser of the swarm_dt
dialect classifies it (MAVLink 1, a bad CRC, an unknown message id, a short frame,
trailing bytes). The common case, a datagram that is one whole unsigned MAVLink 2 frame of
a known message, takes a header fast path (:class:`HeaderReader`): the fields the emulator
needs are read at their offsets in pymavlink's own message layout and the checksum is
pymavlink's ``x25crc`` with the message's ``crc_extra``, with no message object built.
Anything else (several frames, signed, MAVLink 1, unknown id, any length or CRC mismatch)
goes through pymavlink's parser.
"""

from __future__ import annotations

import logging
import re
import struct
import threading
from types import ModuleType
from typing import NamedTuple

log = logging.getLogger(__name__)

UNPARSED = "UNPARSED"


def dialect_module() -> ModuleType:
    """The project's swarm_dt bindings, or pymavlink's common dialect if unavailable."""
    try:
        from uav_firmware_sim.dialect import mavlink_module

        return mavlink_module()
    except Exception as exc:  # generation failed or package missing: keep working, route less
        log.warning("swarm_dt dialect unavailable (%s); parsing with pymavlink common", exc)
        import os

        os.environ["MAVLINK20"] = "1"
        from pymavlink.dialects.v20 import common

        return common


class FrameInfo(NamedTuple):
    """What the emulator needs from a datagram: first frame's name, source and target."""

    msg: str
    msg_id: int | None = None
    sysid: int | None = None
    target_system: int | None = None
    n_frames: int = 0
    signed: bool = False
    bad_bytes: bool = False

    @property
    def parsed(self) -> bool:
        return self.n_frames > 0


_V2_MARKER = 0xFD
_V2_HEADER_LEN = 10  # MAVLink 2: STX, len, incompat, compat, seq, sysid, compid, msgid (3 bytes)
_V2_OVERHEAD = _V2_HEADER_LEN + 2  # + CRC


def _field_offsets(cls) -> dict[str, tuple[int, str]] | None:
    """Field name -> (byte offset in the payload, struct code) from a pymavlink message class's
    own wire layout (``unpacker.format`` in ``ordered_fieldnames`` order); None if they disagree."""
    tokens = re.findall(r"(\d*)([a-zA-Z])", cls.unpacker.format[1:])
    if len(tokens) != len(cls.ordered_fieldnames):
        return None
    out, prefix = {}, "<"
    for name, (count, code) in zip(cls.ordered_fieldnames, tokens):
        out[name] = (struct.calcsize(prefix), count + code)
        prefix += count + code
    return out


class HeaderReader:
    """The fast path of :class:`FrameInspector` for a datagram that is exactly one unsigned
    MAVLink 2 frame of a known message: name, ids and target from the header and the
    payload offsets, the checksum by pymavlink's ``x25crc`` (its C ``mcrf4xx`` when there is one).
    ``read`` returns None for
    anything else (the caller then parses with pymavlink). Thread-safe (no state)."""

    def __init__(self, module: ModuleType) -> None:
        fast = getattr(module, "mcrf4xx", None)  # the C CRC pymavlink's x25crc wraps, when it has one
        self._crc = (lambda buf: fast(buf, 0xFFFF)) if fast is not None else (lambda buf: module.x25crc(buf).crc)
        self.enabled = not getattr(module, "MAVLINK_IGNORE_CRC", 0)
        self._table: dict[int, tuple] = {}
        self._fields: dict[int, dict[str, tuple[int, str]]] = {}
        for msg_id, cls in module.mavlink_map.items():
            offsets = _field_offsets(cls)
            if offsets is None:
                continue
            target = offsets.get("target_system")
            target_off = target[0] if target is not None and target[1] == "B" else None
            if target is not None and target_off is None:
                continue  # not a uint8 target: leave it to pymavlink
            self._table[msg_id] = (cls.msgname, bytes((cls.crc_extra,)), target_off, cls.unpacker.size)
            self._fields[msg_id] = offsets

    def _frame(self, data: bytes):
        """(msg_id, table entry) of a clean single unsigned v2 frame with a good CRC, else None."""
        n = len(data)
        if n < _V2_OVERHEAD or data[0] != _V2_MARKER or data[2] != 0 or n != data[1] + _V2_OVERHEAD or not self.enabled:
            return None
        msg_id = data[7] | (data[8] << 8) | (data[9] << 16)
        entry = self._table.get(msg_id)
        if entry is None or self._crc(data[1:-2] + entry[1]) != data[-2] | (data[-1] << 8):
            return None
        return msg_id, entry

    def read(self, data: bytes) -> "FrameInfo | None":
        hit = self._frame(data)
        if hit is None:
            return None
        msg_id, (name, _, target_off, _) = hit
        target = None
        if target_off is not None:  # MAVLink 2 truncates trailing zero bytes of the payload
            target = data[_V2_HEADER_LEN + target_off] if target_off < data[1] else 0
        return FrameInfo(name, msg_id, data[5], target, 1)

    def field(self, data: bytes, names: tuple[str, ...], field: str):
        """``(message name, value of field)`` when ``data`` is one clean frame of a message in
        ``names`` with that scalar field, else None (ask pymavlink)."""
        hit = self._frame(data)
        if hit is None or hit[1][0] not in names:
            return None
        msg_id, (name, _, _, size) = hit
        where = self._fields[msg_id].get(field)
        if where is None or not where[1].isalpha():
            return None
        payload = data[_V2_HEADER_LEN:-2][:size].ljust(size, b"\0")
        return name, struct.unpack_from("<" + where[1], payload, where[0])[0]


class FrameInspector:
    """Classifies one datagram as a fresh robust pymavlink parser would (thread-safe).

    A parser is reused (one per thread) while it is clean: after a datagram that parsed
    into whole frames with nothing left over its state equals a fresh parser's (counters
    aside), so only datagrams with bad or leftover bytes cost a new one. Saves about a
    third of the per-datagram parse time.
    """

    def __init__(self, module: ModuleType | None = None) -> None:
        self._mod = module if module is not None else dialect_module()
        self._local = threading.local()
        self.header = HeaderReader(self._mod)

    def _parser(self):
        parser = getattr(self._local, "parser", None)
        if parser is None:
            parser = self._local.parser = self._mod.MAVLink(None)
            parser.robust_parsing = True
        return parser

    def inspect(self, data: bytes) -> FrameInfo:
        """Name, source, target and frame count of a datagram: the header fast path for one
        clean MAVLink 2 frame, else pymavlink's parse (same answer, tested)."""
        info = self.header.read(data)
        return info if info is not None else self.parse(data)

    def parse(self, data: bytes) -> FrameInfo:
        """pymavlink's robust parse of ``data`` alone (``parse_buffer`` semantics)."""
        parser = self._parser()
        sig0 = parser.signing.sig_count
        try:
            first = parser.parse_char(data)
            msgs = [] if first is None else [first]
            while first is not None and parser.buf_len() > 0:  # more frames, or leftovers
                m = parser.parse_char(b"")
                if m is None:
                    break
                msgs.append(m)
        except Exception:  # pymavlink raises on some corrupt input even when robust
            self._local.parser = None
            return FrameInfo(UNPARSED, bad_bytes=True)
        good = [m for m in msgs if m.get_type() != "BAD_DATA"]
        bad = len(good) != len(msgs) or parser.buf_len() > 0
        signed = parser.signing.sig_count > sig0
        if bad:
            self._local.parser = None  # leftover bytes or error state: the next datagram gets a fresh parser
        if not good:
            return FrameInfo(UNPARSED, bad_bytes=True)
        first = good[0]
        header = first.get_header()
        return FrameInfo(first.get_type(), first.get_msgId(), header.srcSystem,
                         getattr(first, "target_system", None), len(good), signed, bad)
