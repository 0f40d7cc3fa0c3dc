"""MAVLink inspection for accounting and routing only (never for the drop decision).

Every datagram is parsed by pymavlink (a fresh robust parser of the swarm_dt dialect), so
odd input (MAVLink 1, a bad CRC, an unknown message id, a short frame, trailing bytes) is
classified exactly as pymavlink classifies it; framing and CRC are never re-implemented here.
"""

from __future__ import annotations

import logging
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

    def _parser(self):
        parser = getattr(self._local, "parser", None)
        if parser is None:
            parser = self._local.parser = self._mod.MAVLink(None)
            parser.robust_parsing = True
        return parser

    def inspect(self, data: bytes) -> FrameInfo:
        """Name, source, target and frame count of a datagram (pymavlink parse)."""
        return self.parse(data)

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
