"""MAVLink inspection for accounting and routing only (never for the drop decision).

Every datagram is parsed by pymavlink (a fresh robust parser of the swarm_dt dialect), so
odd input (MAVLink 1, a bad CRC, an unknown message id, a short frame, trailing bytes) is
classified exactly as pymavlink classifies it; framing and CRC are never re-implemented here.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from types import ModuleType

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
        self._mod = module if module is not None else dialect_module()

    def inspect(self, data: bytes) -> FrameInfo:
        """Name, source, target and frame count of a datagram (pymavlink parse)."""
        return self.parse(data)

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
