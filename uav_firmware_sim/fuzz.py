"""Fuzzed MAVLink datagrams for robustness tests and benchmarks (never used in flight).

:func:`datagrams` yields a deterministic (seeded), endless mix of the kinds of bad input a
MAVLink endpoint meets on an open UDP port. The framing (header, CRC, signature block) is
always pymavlink's: the malformed kinds are built by packing with pymavlink and then
breaking the bytes.

| kind | what |
|---|---|
| ``random`` | 1..300 random bytes |
| ``truncated`` | a valid frame cut short |
| ``bad_crc`` | a valid frame with a CRC byte flipped |
| ``random_payload`` | a known message id, a valid CRC over a random payload (any field values, NaN floats included) |
| ``unknown_id`` | a message id the dialect does not define, valid CRC |
| ``mavlink1`` | a MAVLink 1 frame (random payload, valid v1 CRC) |
| ``oversized`` | 300..4000 bytes: a frame followed by junk, or junk alone |
| ``signed_garbage`` | signed with a random key, or the signed flag with a random 13-byte block |
| ``corrupt`` | a valid frame with one random byte changed (header, payload or CRC) |
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from .dialect import mavlink_module

KINDS = ("random", "truncated", "bad_crc", "random_payload", "unknown_id", "mavlink1", "oversized",
         "signed_garbage", "corrupt")


class Fuzzer:
    """Seeded generator of fuzzed datagrams; ``next()`` returns ``(kind, bytes)``."""

    def __init__(self, seed: int = 0, kinds: tuple[str, ...] = KINDS) -> None:
        self.mav = mavlink_module()
        self.rng = np.random.default_rng(seed)
        self.kinds = tuple(kinds)
        self.classes = sorted(self.mav.mavlink_map.values(), key=lambda c: c.id)
        self.unknown_ids = [i for i in range(1, 60000, 97) if i not in self.mav.mavlink_map]
        self.packers = [self.mav.MAVLink(None, srcSystem=int(s), srcComponent=1) for s in range(1, 256)]
        self.v1 = self.mav.MAVLink(None, srcSystem=9, srcComponent=1)
        self.signer = self.mav.MAVLink(None, srcSystem=11, srcComponent=1)
        self.signer.signing.sign_outgoing, self.signer.signing.link_id = True, 1
        self.signer.signing.timestamp = 1
        self.counts = {k: 0 for k in self.kinds}

    def _bytes(self, n: int) -> bytes:
        return self.rng.integers(0, 256, int(n), dtype=np.uint8).tobytes()

    def _packer(self):
        return self.packers[int(self.rng.integers(len(self.packers)))]

    def _frame(self, cls=None, msg_id: int | None = None, crc_extra: int | None = None, packer=None,
               force_mavlink1: bool = False) -> bytes:
        """pymavlink framing of a random payload for ``cls`` (or a raw id / CRC extra)."""
        cls = cls or self.classes[int(self.rng.integers(len(self.classes)))]
        length = int(cls.unpacker.size)
        msg = self.mav.MAVLink_message(cls.id if msg_id is None else msg_id, cls.msgname)
        payload = self._bytes(length)
        return bytes(msg._pack(packer or self._packer(), cls.crc_extra if crc_extra is None else crc_extra, payload,
                               force_mavlink1=force_mavlink1))

    def next(self) -> tuple[str, bytes]:
        kind = self.kinds[int(self.rng.integers(len(self.kinds)))]
        self.counts[kind] += 1
        return kind, getattr(self, "_" + kind)()

    def __iter__(self) -> Iterator[tuple[str, bytes]]:
        while True:
            yield self.next()

    # -- the kinds -----------------------------------------------------------------
    def _random(self) -> bytes:
        data = self._bytes(self.rng.integers(1, 301))
        return (b"\xfd" + data[1:]) if self.rng.random() < 0.5 else data  # half start like MAVLink 2

    def _truncated(self) -> bytes:
        f = self._frame()
        return f[: int(self.rng.integers(1, len(f)))]

    def _bad_crc(self) -> bytes:
        f = bytearray(self._frame())
        f[-1 - int(self.rng.integers(2))] ^= int(self.rng.integers(1, 256))
        return bytes(f)

    def _random_payload(self) -> bytes:
        return self._frame()

    def _unknown_id(self) -> bytes:
        mid = self.unknown_ids[int(self.rng.integers(len(self.unknown_ids)))]
        return self._frame(msg_id=mid, crc_extra=int(self.rng.integers(256)))

    def _mavlink1(self) -> bytes:
        v1 = [c for c in self.classes[:40] if c.id < 256]
        return self._frame(cls=v1[int(self.rng.integers(len(v1)))], packer=self.v1, force_mavlink1=True)

    def _oversized(self) -> bytes:
        head = self._frame() if self.rng.random() < 0.5 else b""
        return head + self._bytes(self.rng.integers(300, 4001))

    def _signed_garbage(self) -> bytes:
        if self.rng.random() < 0.5:
            self.signer.signing.secret_key = self._bytes(32)
            return self._frame(packer=self.signer)
        f = bytearray(self._frame())
        f[2] |= 0x01  # MAVLINK_IFLAG_SIGNED, then a random link id / timestamp / signature
        return bytes(f) + self._bytes(13)

    def _corrupt(self) -> bytes:
        f = bytearray(self._frame())
        f[int(self.rng.integers(len(f)))] ^= int(self.rng.integers(1, 256))
        return bytes(f)


__all__ = ["KINDS", "Fuzzer"]
