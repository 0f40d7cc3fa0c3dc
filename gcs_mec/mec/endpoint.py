"""The MEC's MAVLink endpoint: one UDP socket, dialect parsing, a per-sysid address table.

Frames are parsed with the generated ``swarm_dt`` dialect (one parser per remote address,
so sequence numbers stay per link) and handed up as ``(msg, addr)``; replies go to the
address a system id was last heard from. Bad datagrams are counted and logged, never
raised. Frame acceptance: a ``gate`` (``uav_firmware_sim.signing.FrameGate``: attached to
every parser and to the packer, so outgoing frames are signed; every decoded frame,
BAD_DATA included, goes through ``gate.accept``; rejections counted by reason, logged at
the 1st, 2nd, 4th, 8th ... of a reason) and/or an extra policy (``accept(msg, addr) ->
bool``); a traffic tap (``tap(direction, sysid, raw, t_wall_s)``, e.g. the .tlog
writer) are pluggable. Flood protection: a ``flood`` guard (``link_emulator.ratelimit.FloodGuard``)
is asked per datagram by source address before parsing and per frame by sysid after the gate;
refusals count as ``rate_limited_address`` / ``rate_limited_sysid``.
"""

from __future__ import annotations

import logging
import select
import socket
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

from uav_firmware_sim.dialect import parse_datagram

from .messages import MEC_COMPID, MEC_SYSID, mav

log = logging.getLogger(__name__)

Addr = tuple[str, int]


class EndpointError(Exception):
    """The endpoint could not be opened (carries the address and the OS error)."""

    def __init__(self, address: Addr, problem: str):
        super().__init__(f"MAVLink endpoint {address[0]}:{address[1]}: {problem}")
        self.address = address
        self.problem = problem


def parse_udp_url(url: str) -> Addr:
    """``udpin:127.0.0.1:14550`` / ``udp:HOST:PORT`` / ``HOST:PORT`` -> (host, port)."""
    text = url.split(":", 1)[1] if url.split(":", 1)[0] in ("udpin", "udp", "udpout") else url
    host, _, port = text.rpartition(":")
    try:
        return (host or "127.0.0.1", int(port))
    except ValueError:
        raise ValueError(f"bad UDP address {url!r} (expected udpin:HOST:PORT)") from None


@dataclass
class EndpointStats:
    rx_datagrams: int = 0
    rx_frames: int = 0
    tx_frames: int = 0
    bad_datagrams: int = 0
    rejected_frames: int = 0
    unroutable: int = 0
    rejected_by_reason: Counter = field(default_factory=Counter)
    rx_by_type: Counter = field(default_factory=Counter)
    tx_by_type: Counter = field(default_factory=Counter)


class MavEndpoint:
    """UDP MAVLink 2 endpoint of the MEC (system MEC_SYSID 254, component MEC_COMPID 191)."""

    def __init__(self, address: Addr = ("127.0.0.1", 14550), *, sysid: int = MEC_SYSID, compid: int = MEC_COMPID,
                 accept: Callable | None = None, tap: Callable | None = None, clock=time.time, gate=None,
                 flood=None):
        self.address = address
        try:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
            self.sock.bind(address)
        except OSError as exc:
            raise EndpointError(address, exc.strerror or str(exc)) from None
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        # wake(): another thread (the Zenoh bus, when a record the round waits for came) ends a poll early
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self.packer = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.gate = gate
        if gate is not None:
            gate.attach(self.packer)  # outgoing frames signed with the mission key
        self.parsers: dict[Addr, object] = {}
        self.addr_of: dict[int, Addr] = {}
        self.accept = accept
        self.tap = tap
        self.clock = clock
        self.flood = flood
        self.stats = EndpointStats()
        self._log_counts: dict[str, int] = {}

    # ------------------------------------------------------------------ receive
    def poll(self, timeout_s: float) -> list[tuple[object, Addr]]:
        """Wait up to ``timeout_s`` for datagrams; return every accepted frame."""
        out: list[tuple[object, Addr]] = []
        try:
            ready, _, _ = select.select([self.sock, self._wake_r], [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            return out
        if self._wake_r in ready:
            try:
                self._wake_r.recv(4096)
            except OSError:
                pass
            if self.sock not in ready:
                return out
        if not ready:
            return out
        for _ in range(4096):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ICMP port unreachable surfaced on Linux
                log.debug("recvfrom: %s", exc)
                continue
            self.stats.rx_datagrams += 1
            if self.flood is not None and not self.flood.admit_address(addr):
                self.stats.rejected_by_reason["rate_limited_address"] += 1
                continue
            out.extend(self._parse(data, addr))
        return out

    def _parse(self, data: bytes, addr: Addr) -> list[tuple[object, Addr]]:
        parser = self.parsers.get(addr)
        if parser is None:
            parser = self.parsers[addr] = self._new_parser()
        try:
            msgs = parse_datagram(parser, data)
        except Exception as exc:  # pymavlink raises MAVError and struct errors on junk
            self.stats.bad_datagrams += 1
            self.stats.rejected_by_reason["malformed"] += 1
            self._rate_log("junk", "rejected datagram from %s:%d (%d bytes): %s", addr[0], addr[1], len(data), exc)
            return []
        if parser.buf_len() > 0:  # a datagram carries whole frames: a truncated tail is junk
            self.stats.bad_datagrams += 1
            self.stats.rejected_by_reason["malformed"] += 1
            self._rate_log("trailing", "dropped %d trailing bytes of a datagram from %s:%d", parser.buf_len(),
                           addr[0], addr[1])
            self.parsers[addr] = self._new_parser()
        out = []
        gate, flood, accept, tap, stats = self.gate, self.flood, self.accept, self.tap, self.stats
        for msg in msgs:
            if gate is not None:
                verdict = gate.accept(msg)  # the one acceptance decision, BAD_DATA included
                if not verdict.accepted:
                    stats.rejected_by_reason[verdict.reason] += 1
                    if verdict.reason == "malformed":
                        stats.bad_datagrams += 1
                    else:
                        stats.rejected_frames += 1
                    continue
            name = msg.get_type()
            if name == "BAD_DATA":
                stats.bad_datagrams += 1
                stats.rejected_by_reason["malformed"] += 1
                self._rate_log("bad", "bad MAVLink data from %s:%d: %s", addr[0], addr[1], getattr(msg, "reason", ""))
                continue
            sysid = msg.get_srcSystem()
            if flood is not None and not flood.admit_sysid(sysid):
                stats.rejected_frames += 1
                stats.rejected_by_reason["rate_limited_sysid"] += 1
                continue
            if accept is not None and not accept(msg, addr):
                stats.rejected_frames += 1
                stats.rejected_by_reason["policy"] += 1
                self._rate_log("policy", "frame %s from sysid %d at %s:%d rejected by policy", name, sysid,
                               addr[0], addr[1])
                continue
            self.addr_of[sysid] = addr
            stats.rx_frames += 1
            stats.rx_by_type[name] += 1
            if tap is not None:
                tap("rx", sysid, msg.get_msgbuf(), self.clock())
            out.append((msg, addr))
        return out

    def _new_parser(self):
        parser = mav.MAVLink(None)
        parser.robust_parsing = True
        if self.gate is not None:
            self.gate.attach(parser)  # signature then timestamp, state changed only by accepted frames
        return parser

    def _rate_log(self, key: str, fmt: str, *args) -> None:
        """WARNING at the 1st, 2nd, 4th, 8th ... occurrence of ``key`` (a flood cannot fill the log)."""
        n = self._log_counts[key] = self._log_counts.get(key, 0) + 1
        log.log(logging.DEBUG if n & (n - 1) else logging.WARNING, fmt + " (%d so far)", *args, n)

    def wake(self) -> None:
        """End a :meth:`poll` that is waiting now or the next one at once (thread-safe)."""
        try:
            self._wake_w.send(b"w")
        except OSError:  # full (a wake-up is pending anyway) or closed
            pass

    # --------------------------------------------------------------------- send
    def send(self, sysid: int, msg) -> bool:
        """Pack ``msg`` with the MEC's identity and send it to where ``sysid`` was heard."""
        addr = self.addr_of.get(sysid)
        if addr is None:
            self.stats.unroutable += 1
            log.debug("no address for sysid %d; %s not sent", sysid, msg.get_type())
            return False
        raw = msg.pack(self.packer)
        try:
            self.sock.sendto(raw, addr)
        except OSError as exc:
            log.warning("sendto sysid %d at %s:%d failed: %s", sysid, addr[0], addr[1], exc)
            return False
        self.stats.tx_frames += 1
        self.stats.tx_by_type[msg.get_type()] += 1
        if self.tap is not None:
            self.tap("tx", sysid, raw, self.clock())
        return True

    def close(self) -> None:
        for sock in (self.sock, self._wake_r, self._wake_w):
            try:
                sock.close()
            except OSError:
                pass
