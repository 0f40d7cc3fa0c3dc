"""MAVLink inspection for accounting and routing only (never for the drop decision).

Two paths give the same ``FrameInfo``:

- **fast path** (``FrameInspector.inspect``, clean MAVLink 2 datagrams): frames are walked
  with pymavlink's own header layout (``MAVLink.mav20_unpacker``, the ``PROTOCOL_MARKER_V2``,
  ``HEADER_LEN_V2``, ``MAVLINK_IFLAG_SIGNED``, ``MAVLINK_SIGNATURE_BLOCK_LEN`` constants of the
  generated dialect), each frame's CRC is checked with the dialect's ``x25crc`` and the
  message's ``crc_extra``, the name comes from ``mavlink_map[msgid].msgname`` and
  ``target_system`` from the message class's own payload ``unpacker`` (MAVLink 2 trailing-zero
  truncation is undone by zero padding, as pymavlink does). No message object is built:
  about 5 us instead of about 50 us per datagram.
- **full parse** (``FrameInspector.parse``): a fresh pymavlink parser over the datagram.
  Everything the fast path does not accept as clean (MAVLink 1, a bad CRC, an unknown
  message id, a short frame, trailing bytes) goes through it, so odd input is classified
  exactly as pymavlink classifies it. ``tests/link_emulator/test_emulator_frames.py``
  checks both paths agree on valid, signed, concatenated and corrupted frames.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from types import ModuleType

log = logging.getLogger(__name__)

UNPARSED = "UNPARSED"
SWARM_STATE_ID = 52000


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


@dataclass(frozen=True, slots=True)
class FrameInfo:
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


class FrameInspector:
    """Classifies one datagram (thread-safe, no state carried between datagrams)."""

    def __init__(self, module: ModuleType | None = None) -> None:
        self._mod = mod = module if module is not None else dialect_module()
        proto = mod.MAVLink(None)
        self._hdr = proto.mav20_unpacker  # pymavlink's MAVLink 2 header layout
        self._csum = proto.mav_csum_unpacker
        self._marker = mod.PROTOCOL_MARKER_V2
        self._hlen = mod.HEADER_LEN_V2
        self._sflag = mod.MAVLINK_IFLAG_SIGNED
        self._slen = mod.MAVLINK_SIGNATURE_BLOCK_LEN
        self._crc = mod.x25crc
        self._map = mod.mavlink_map
        self._target_index: dict[int, int | None] = {}  # msgid -> index of target_system in unpacker output

    def inspect(self, data: bytes) -> FrameInfo:
        """Fast header walk for clean MAVLink 2 datagrams, the full parse otherwise."""
        try:
            info = self._fast(data)
        except Exception:  # anything unexpected: let pymavlink decide
            info = None
        return info if info is not None else self.parse(data)

    def parse(self, data: bytes) -> FrameInfo:
        """Full pymavlink parse with a fresh parser (robust parsing)."""
        parser = self._mod.MAVLink(None)
        parser.robust_parsing = True
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some corrupt input even when robust
            return FrameInfo(UNPARSED, bad_bytes=True)
        good = [m for m in msgs if m.get_type() != "BAD_DATA"]
        bad = len(good) != len(msgs) or parser.buf_len() > 0
        if not good:
            return FrameInfo(UNPARSED, bad_bytes=True)
        first = good[0]
        header = first.get_header()
        return FrameInfo(
            msg=first.get_type(),
            msg_id=first.get_msgId(),
            sysid=header.srcSystem,
            target_system=getattr(first, "target_system", None),
            n_frames=len(good),
            signed=parser.signing.sig_count > 0,
            bad_bytes=bad,
        )

    def _fast(self, data: bytes) -> FrameInfo | None:
        """``FrameInfo`` of a datagram made only of CRC-valid MAVLink 2 frames of known ids, else None."""
        n, off, hlen = len(data), 0, self._hlen
        first = None
        frames = 0
        signed = False
        while off < n:
            if data[off] != self._marker or n - off < hlen + 2:
                return None
            _, mlen, incompat, _, _, src, _, id_lo, id_hi = self._hdr.unpack_from(data, off)
            msgid = id_lo | (id_hi << 16)
            sig = self._slen if incompat & self._sflag else 0
            end = off + hlen + mlen + 2 + sig
            cls = self._map.get(msgid)
            if cls is None or end > n:
                return None
            crc_end = off + hlen + mlen
            crc = self._crc(data[off + 1:crc_end])
            crc.accumulate(bytes((cls.crc_extra,)))
            if crc.crc != self._csum.unpack_from(data, crc_end)[0]:
                return None
            if first is None:
                first = (cls, msgid, src, data[off + hlen:crc_end])
            signed = signed or bool(sig)
            frames += 1
            off = end
        if first is None:
            return None
        cls, msgid, src, payload = first
        return FrameInfo(msg=cls.msgname, msg_id=msgid, sysid=src, target_system=self._target(cls, msgid, payload),
                         n_frames=frames, signed=signed, bad_bytes=False)

    def _target(self, cls, msgid: int, payload: bytes) -> int | None:
        try:
            idx = self._target_index[msgid]
        except KeyError:
            idx = None
            if "target_system" in cls.fieldnames:
                order = cls.orders[cls.fieldnames.index("target_system")]
                idx = sum(cls.lengths[:order])  # position in the wire-ordered unpack tuple (pymavlink's rule)
            self._target_index[msgid] = idx
        if idx is None:
            return None
        size = cls.unpacker.size
        buf = payload[:size] if len(payload) >= size else payload + bytes(size - len(payload))
        return cls.unpacker.unpack(buf)[idx]
