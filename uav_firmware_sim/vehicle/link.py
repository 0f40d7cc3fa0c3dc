"""One UDP MAVLink link of a vehicle: socket, framing (pymavlink), counters, flood guard.

URLs (pymavlink style): ``udpout:HOST:PORT`` sends to HOST:PORT from an ephemeral port
(like a PX4 SITL offboard port); ``udpin:HOST:PORT`` / ``udp:HOST:PORT`` binds and answers
whoever talked last. Each datagram is parsed on its own (a truncated tail is dropped).
"""

from __future__ import annotations

import logging
import socket
from collections import Counter
from dataclasses import dataclass

from ..dialect import parse_datagram

log = logging.getLogger(__name__)

MAX_DATAGRAMS_PER_POLL = 64


class LinkUrlError(ValueError):
    """A connection URL that is not udpout:/udpin:/udp:HOST:PORT."""


@dataclass(frozen=True)
class LinkUrl:
    kind: str  # "udpout" | "udpin"
    host: str
    port: int

    @classmethod
    def parse(cls, url: str) -> "LinkUrl":
        parts = url.replace("://", ":").split(":")
        if len(parts) != 3 or parts[0] not in ("udpout", "udpin", "udp"):
            raise LinkUrlError(f"bad link URL {url!r} (expected udpout:HOST:PORT or udpin:HOST:PORT)")
        try:
            port = int(parts[2])
        except ValueError:
            raise LinkUrlError(f"bad port in link URL {url!r}") from None
        if not 0 <= port <= 65535:
            raise LinkUrlError(f"port out of range in link URL {url!r}")
        return cls("udpin" if parts[0] in ("udpin", "udp") else "udpout", parts[1] or "127.0.0.1", port)

    def with_port(self, port: int) -> "LinkUrl":
        return LinkUrl(self.kind, self.host, port)

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


class UdpLink:
    """A vehicle's MAVLink endpoint on one UDP socket (pymavlink framing both ways)."""

    def __init__(self, name: str, url: LinkUrl, mavlink_mod, sysid: int, compid: int,
                 max_rx_per_s: float = 2000.0, gate=None) -> None:
        self.name = name
        self.url = url
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        if url.kind == "udpin":
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind((url.host, url.port))
            self.remote: tuple[str, int] | None = None
        else:
            self.sock.bind(("127.0.0.1" if url.host.startswith("127.") else "0.0.0.0", 0))
            self.remote = (url.host, url.port)
        self._mod = mavlink_mod
        self.tx = mavlink_mod.MAVLink(self, sysid, compid)  # .send() calls self.write()
        self.rx = mavlink_mod.MAVLink(None, sysid, compid)
        self.rx.robust_parsing = True
        if gate is None:
            from ..signing import FrameGate

            gate = FrameGate(name=name)
        self.gate = gate  # uav_firmware_sim.signing.FrameGate: the one acceptance decision
        gate.attach(self.tx)
        gate.attach(self.rx)
        self.counters: Counter[str] = Counter()
        self.max_rx_per_s = max_rx_per_s
        self._bucket = max_rx_per_s
        self._bucket_t: float | None = None
        self._logged: set[str] = set()
        self.drained = True  # the last poll found the socket empty

    # -- transmit --------------------------------------------------------------------
    def write(self, buf: bytes) -> None:
        """File-like sink used by pymavlink's MAVLink.send()."""
        if self.remote is None:
            self.counters["tx_no_peer"] += 1
            return
        try:
            self.sock.sendto(buf, self.remote)
            self.counters["tx_frames"] += 1
        except OSError as exc:  # ECONNREFUSED, ENOBUFS ...: a lossy link, never fatal
            self.counters["tx_errors"] += 1
            self._log_once("tx", "%s: send to %s failed: %s", self.name, self.remote, exc)

    def send(self, msg) -> None:
        self.tx.send(msg)

    # -- receive ---------------------------------------------------------------------
    def poll(self, wall_s: float, max_datagrams: int = MAX_DATAGRAMS_PER_POLL) -> list:
        """Read up to ``max_datagrams`` pending datagrams; return decoded, well-formed MAVLink 2
        messages. ``drained`` says whether the socket was found empty."""
        out: list = []
        self._refill(wall_s)
        self.drained = False
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                self.drained = True
                break
            except OSError as exc:  # ICMP port unreachable surfaces here on Linux
                self.counters["rx_errors"] += 1
                self._log_once("rx", "%s: recv failed: %s", self.name, exc)
                self.drained = True
                break
            self.counters["rx_datagrams"] += 1
            if self._bucket < 1.0:
                self.counters["rx_flood_dropped"] += 1
                self._log_once("flood", "%s: flood, dropping datagrams (limit %.0f/s)", self.name, self.max_rx_per_s)
                continue
            self._bucket -= 1.0
            if self.url.kind == "udpin":
                self.remote = addr
            out.extend(self._parse(data))
        return out

    def _refill(self, wall_s: float) -> None:
        if self._bucket_t is None:
            self._bucket_t = wall_s
        self._bucket = min(self.max_rx_per_s, self._bucket + (wall_s - self._bucket_t) * self.max_rx_per_s)
        self._bucket_t = wall_s

    def _parse(self, data: bytes) -> list:
        msgs = []
        try:
            parsed = parse_datagram(self.rx, data)
        except Exception as exc:  # pymavlink raises on some malformed input even when robust
            parsed = []
            self.counters["rx_malformed"] += 1
            self._log_once("malformed", "%s: malformed datagram: %s", self.name, exc)
        for m in parsed:
            verdict = self.gate.accept(m)  # the single call site deciding acceptance
            if not verdict.accepted:
                key = {"malformed": "rx_malformed", "unknown_id": "rx_unknown_id"}.get(
                    verdict.reason, f"rx_rejected_{verdict.reason}")
                self.counters[key] += 1
                self._log_once(key, "%s: frame rejected: %s", self.name, verdict.reason)
            elif m._msgbuf[:1] != b"\xfd":
                self.counters["rx_mavlink1"] += 1
                self._log_once("v1", "%s: MAVLink 1 frame dropped", self.name)
            else:
                self.counters["rx_frames"] += 1
                msgs.append(m)
        if self.rx.buf_len() > 0:  # truncated frame at the end of the datagram
            self.counters["rx_truncated"] += 1
            self._log_once("trunc", "%s: truncated frame (%d bytes) dropped", self.name, self.rx.buf_len())
            self.rx.buf = bytearray()
            self.rx.buf_index = 0
            self.rx.expected_length = self._mod.HEADER_LEN_V1 + 2
        return msgs

    def _log_once(self, key: str, fmt: str, *args) -> None:
        if key not in self._logged:
            self._logged.add(key)
            log.warning(fmt + " (further occurrences only counted)", *args)

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()
