"""The vehicle edge: the UDP ports facing the vehicles, carried over Zenoh to/from the bs edge."""

from __future__ import annotations

import logging
import math
import socket
import time
from collections.abc import Callable

from link_emulator.ratelimit import FloodGuard

from .config import EmulatorConfig, Keys, pack_header, subscription_keys, sysid_of_key, unpack_header
from .latency import ReleaseScheduler
from .loop import LinkLoop
from .stats import LinkStats, RateLimitedWarning
from .timing import TimingHistogram
from .udp_io import HeldSender, UdpReactor, bind_udp
from .zenoh_io import Bus

log = logging.getLogger(__name__)


def kernel_stamps_usable(config: EmulatorConfig, clock: Callable[[], float]) -> bool:
    """Ingress stamped by the kernel (``UdpReactor(stamped=True)``): only on the wall clock the
    kernel's stamps are on (``time.time``), and not in lockstep (there a datagram leaves when
    decided, its ingress time is a record only)."""
    return clock is time.time and not config.lockstep


def read_sample(key: str, attachment: bytes | None, prefix: str, known, stats: LinkStats, warn: RateLimitedWarning,
                who: str, unknown: str) -> tuple[int, tuple] | None:
    """``(sysid, header fields)`` of a link sample on ``prefix``/<sysid>, or None (counted and
    warned) when the sysid is not in ``known`` or the header does not parse."""
    sysid = sysid_of_key(key, prefix)
    if sysid not in known:
        stats.count("unknown_sysid")
        warn("%s: sample on %s for %s", who, key, unknown)
        return None
    try:
        return sysid, unpack_header(attachment)
    except ValueError as exc:
        stats.count("bad_header")
        warn("%s: %s on %s", who, exc, key)
        return None


class VehicleEdge:
    """UDP ports facing the vehicles; carries datagrams over Zenoh to/from the bs-edge."""

    def __init__(self, config: EmulatorConfig, bus: Bus, stats: LinkStats, clock: Callable[[], float],
                 loop: LinkLoop | None = None) -> None:
        """``loop``: one thread for both edges (``loop.LinkLoop``: its reactor and release heap), else own threads."""
        self.cfg, self.bus, self.stats, self.clock = config, bus, stats, clock
        self.keys = Keys(config.run_id)
        if loop is not None:
            self.scheduler, self.reactor = loop.timers, loop
        else:
            self.scheduler = ReleaseScheduler(clock, config.spin_s, name="vehicle-edge-release")
            self.reactor = UdpReactor(name="vehicle-edge-udp", stamped=kernel_stamps_usable(config, clock))
        self.ingress_wait = TimingHistogram()  # read time - kernel receive time, per datagram (stamped reactor)
        self.sockets: dict[int, socket.socket] = {}
        self._sender = HeldSender()
        self.addresses: dict[int, tuple] = {}
        self._warn = RateLimitedWarning(log)
        self.flood = FloodGuard(config.rate_limit, clock, log, "vehicle-edge")
        try:
            for sysid in config.sysids:
                self.sockets[sysid] = bind_udp(config.vehicle_host, config.vehicle_port(sysid))
        except OSError:
            self._close_sockets()
            raise
        self.ports: dict[int, int] = {s: sock.getsockname()[1] for s, sock in self.sockets.items()}
        # per-datagram counts without LinkStats' lock: one thread writes each (the reader; the releases)
        self.rx_count = self.tx_count = 0
        stats.count_live("vehicle_rx", lambda: self.rx_count)
        stats.count_live("vehicle_tx", lambda: self.tx_count)
        # Both edges on one session (LinkEmulator): link/up goes to the bs edge by a direct call
        # (``BaseStationEdge.arrive_up``) and to other sessions only, saving a thread hop.
        self.local_up: Callable[..., None] | None = None
        # lockstep on one session: the datagrams one reactor pass read are decided as one batch
        # at the pass's end (``BaseStationEdge.decide_arrivals``), not one by one
        self.local_pass: Callable[[], None] | None = None

    def start(self) -> None:
        for sysid, sock in self.sockets.items():
            self.reactor.add(sock, lambda data, addr, t_rx=None, s=sysid: self._on_vehicle(s, data, addr, t_rx))
        if self.local_pass is not None:
            self.reactor.on_pass = self.local_pass
            if not self.cfg.lockstep:
                self.reactor.pass_batch = 1  # decided at every pass's end (BaseStationEdge.decide_pass)
        for key in subscription_keys(self.keys.down_prefix, self.cfg):
            self.bus.subscribe(key, self._on_down)
        self.scheduler.start()
        self.reactor.start()

    def stop(self) -> None:
        discarded = self.scheduler.stop(drain=False)  # first: no send on a closed socket
        self.reactor.stop()
        if discarded:
            self.stats.count("discarded_at_stop", discarded)

    def _close_sockets(self) -> None:
        for sock in self.sockets.values():
            sock.close()

    def _on_vehicle(self, sysid: int, data: bytes, addr: tuple, t_rx: float | None = None) -> None:
        """A datagram from a vehicle; ``t_rx``: the kernel's receive time (the ingress stamp), None: now."""
        if self.flood.enabled and not (self.flood.admit_address((sysid, *addr)) and self.flood.admit_sysid(sysid)):  # per port
            self.stats.count("rate_limited")  # a flooder never becomes the vehicle's address
            return
        if self.addresses.get(sysid) != addr:
            if sysid in self.addresses:
                self.stats.count("vehicle_address_changed")
            self.addresses[sysid] = addr
        self.rx_count += 1
        if t_rx is None:
            ingress_t_s = self.clock()
        else:
            ingress_t_s = t_rx
            self.ingress_wait.add(self.clock() - t_rx)
        key = self.keys.up(sysid)
        if self.local_up is None:
            self.bus.publish(key, data, pack_header("up", sysid, ingress_t_s))
            return
        if self.bus.remote_wanted(key):  # observers still see the key (no header packed for nobody)
            self.bus.publish(key, data, pack_header("up", sysid, ingress_t_s), remote_only=True)
        if self.local_pass is not None:
            self.local_up(sysid, data, ingress_t_s, defer=True)  # decided at the end of the reactor's pass
        else:
            self.local_up(sysid, data, ingress_t_s)

    def _on_down(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        got = read_sample(key, attachment, self.keys.down_prefix, self.sockets, self.stats, self._warn,
                          "vehicle-edge", "no local vehicle")
        if got is not None:
            self.deliver_down(got[0], payload, got[1][3])

    def deliver_down(self, sysid: int, payload: bytes, release_t_s: float) -> None:
        """Send ``payload`` to vehicle ``sysid`` (one of this edge's) at ``release_t_s`` (NaN: now)."""
        if self.cfg.lockstep:  # leaves when decided (the deciding thread, in decision order)
            self._send(sysid, payload)
            return
        if math.isnan(release_t_s):
            release_t_s = self.clock()
        self.scheduler.schedule(release_t_s, self._send, sysid, payload)

    def deliver_down_many(self, items: list[tuple[int, bytes, float]]) -> None:
        """:meth:`deliver_down` of a decided batch's ``(sysid, payload, release_t_s)`` (the bs
        edge on this session): one ``schedule_many`` (one lock, one wake-up check) for all."""
        if self.cfg.lockstep:
            for sysid, payload, _ in items:
                self._send(sysid, payload)
            return
        now = None
        entries = []
        for sysid, payload, t in items:
            if math.isnan(t):
                now = self.clock() if now is None else now
                t = now
            entries.append((t, self._send, sysid, payload))
        self.scheduler.schedule_many(entries)

    def _send(self, sysid: int, data: bytes) -> None:
        addr = self.addresses.get(sysid)
        if addr is None:
            self.stats.count("no_vehicle_address")
            return
        try:
            self._sender.sendto(self.sockets[sysid], data, addr)  # the GIL held: no convoy on a release batch
            self.tx_count += 1
        except OSError as exc:
            self.stats.count("send_errors")
            self._warn("vehicle-edge: send to %s failed: %s", addr, exc)
