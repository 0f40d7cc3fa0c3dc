"""The two edges: vehicle side (UDP <-> Zenoh) and base-station side (fate, latency, MEC UDP)."""

from __future__ import annotations

import json
import logging
import math
import socket
import threading
from collections.abc import Callable

from missions.schema import Latency

from .config import MEC_SYSID, EmulatorConfig, Keys, pack_header, unpack_header
from .fate import KEYED_MSGS, FateModel, TruthTable
from .frames import SWARM_STATE_ID, FrameInfo, FrameInspector
from .latency import ReleaseScheduler, draw_latency_s, release_time_s
from .packets import PacketBuffer, encode_batch
from .stats import LinkStats
from .udp_io import UdpReactor, bind_udp
from .zenoh_io import Bus

log = logging.getLogger(__name__)


def _sysid_of_key(key: str, prefix: str) -> int | None:
    tail = key[len(prefix):] if key.startswith(prefix) else ""
    return int(tail) if tail.isdigit() else None


class _RateLimitedWarning:
    """Logs the first few occurrences of a problem, then every 100th."""

    def __init__(self, logger: logging.Logger, first: int = 5) -> None:
        self._log, self._first, self._n = logger, first, 0

    def __call__(self, fmt: str, *args) -> None:
        self._n += 1
        if self._n <= self._first or self._n % 100 == 0:
            self._log.warning(fmt + " (occurrence %d)", *args, self._n)


class VehicleEdge:
    """UDP ports facing the vehicles; carries datagrams over Zenoh to/from the bs-edge."""

    def __init__(self, config: EmulatorConfig, bus: Bus, stats: LinkStats, clock: Callable[[], float]) -> None:
        self.cfg, self.bus, self.stats, self.clock = config, bus, stats, clock
        self.keys = Keys(config.run_id)
        self.scheduler = ReleaseScheduler(clock, config.spin_s, name="vehicle-edge-release")
        self.reactor = UdpReactor(name="vehicle-edge-udp")
        self.sockets: dict[int, socket.socket] = {}
        self.addresses: dict[int, tuple] = {}
        self._warn = _RateLimitedWarning(log)
        try:
            for sysid in config.sysids:
                self.sockets[sysid] = bind_udp(config.vehicle_host, config.vehicle_port(sysid))
        except OSError:
            self._close_sockets()
            raise
        self.ports: dict[int, int] = {s: sock.getsockname()[1] for s, sock in self.sockets.items()}

    def start(self) -> None:
        for sysid, sock in self.sockets.items():
            self.reactor.add(sock, lambda data, addr, s=sysid: self._on_vehicle(s, data, addr))
        self.bus.subscribe(self.keys.down_prefix + "*", self._on_down)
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

    def _on_vehicle(self, sysid: int, data: bytes, addr: tuple) -> None:
        if self.addresses.get(sysid) != addr:
            if sysid in self.addresses:
                self.stats.count("vehicle_address_changed")
            self.addresses[sysid] = addr
        self.stats.count("vehicle_rx")
        self.bus.publish(self.keys.up(sysid), data, pack_header("up", sysid, self.clock()))

    def _on_down(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        sysid = _sysid_of_key(key, self.keys.down_prefix)
        if sysid not in self.sockets:
            self.stats.count("unknown_sysid")
            self._warn("vehicle-edge: sample on %s for no local vehicle", key)
            return
        try:
            _, _, _, release_t_s = unpack_header(attachment)
        except ValueError as exc:
            self.stats.count("bad_header")
            self._warn("vehicle-edge: %s on %s", exc, key)
            return
        if math.isnan(release_t_s):
            release_t_s = self.clock()
        self.scheduler.schedule(release_t_s, self._send, sysid, payload)

    def _send(self, sysid: int, data: bytes) -> None:
        addr = self.addresses.get(sysid)
        if addr is None:
            self.stats.count("no_vehicle_address")
            return
        try:
            self.sockets[sysid].sendto(data, addr)
            self.stats.count("vehicle_tx")
        except OSError as exc:
            self.stats.count("send_errors")
            self._warn("vehicle-edge: send to %s failed: %s", addr, exc)


class BaseStationEdge:
    """Decides every fate, draws latencies, talks UDP to the MEC (one socket per vehicle)."""

    def __init__(
        self,
        config: EmulatorConfig,
        bus: Bus,
        stats: LinkStats,
        clock: Callable[[], float],
        *,
        fate: FateModel,
        truth: TruthTable | None,
        latency: Latency,
        inspector: FrameInspector,
    ) -> None:
        self.cfg, self.bus, self.stats, self.clock = config, bus, stats, clock
        self.keys = Keys(config.run_id)
        self.fate, self.truth, self.latency, self.inspector = fate, truth, latency, inspector
        self.sysids = frozenset(config.sysids)
        self.mec_addr = _resolve(config.mec_host, config.mec_port)
        bind_host = config.mec_bind_host or ("127.0.0.1" if self.mec_addr[0].startswith("127.") else "0.0.0.0")
        self.scheduler = ReleaseScheduler(clock, config.spin_s, name="bs-edge-release")
        self.reactor = UdpReactor(name="bs-edge-udp")
        self._lock = threading.Lock()
        self._prev_release: dict[tuple, float] = {}
        self._warn = _RateLimitedWarning(log)
        self.sockets: dict[int, socket.socket] = {}
        try:
            for sysid in config.sysids:
                self.sockets[sysid] = bind_udp(bind_host, 0)
        except OSError:
            for sock in self.sockets.values():
                sock.close()
            raise
        self.mec_side_ports: dict[int, int] = {s: sock.getsockname()[1] for s, sock in self.sockets.items()}
        self._parked: list[tuple] = []  # lockstep: (round, sysids, args) waiting for their truth records
        self.packets = PacketBuffer()
        self.packet_batches = 0
        self._flush_stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name="bs-edge-packets", daemon=True)

    def start(self) -> None:
        for sysid, sock in self.sockets.items():
            self.reactor.add(sock, lambda data, addr, s=sysid: self._on_mec(s, data, addr))
        if self.truth is not None:
            self.bus.subscribe(self.keys.truth_prefix + "*", self._on_truth)
        self.bus.subscribe(self.keys.up_prefix + "*", self._on_up)
        self.scheduler.start()
        self.reactor.start()
        if self.cfg.publish_packets:
            self._flusher.start()

    def stop(self) -> None:
        discarded = self.scheduler.stop(drain=False)  # first: no send on a closed socket
        self.reactor.stop()
        if discarded:
            self.stats.count("discarded_at_stop", discarded)
        self._flush_stop.set()
        if self._flusher.is_alive():
            self._flusher.join(timeout=5.0)
        if self.cfg.publish_packets:
            self.flush_packets()  # the last rows go out before the final stats

    # -- link/packets batches ---------------------------------------------------------------
    def _flush_loop(self) -> None:
        while not self._flush_stop.wait(self.cfg.packet_batch_s):
            self.flush_packets()

    def flush_packets(self) -> int:
        """Publish the buffered rows as one batch (nothing when empty); returns the row count."""
        rows = self.packets.take()
        if not rows:
            return 0
        try:
            self.bus.publish(self.keys.packets, encode_batch(rows, self.packet_batches), lossless=True)
            self.packet_batches += 1
        except Exception as exc:  # a closed session at shutdown: count, never raise
            self.stats.count("packet_rows_unpublished", len(rows))
            self._warn("bs-edge: packet batch not published: %s", exc)
        return len(rows)

    # -- latency and ordering -------------------------------------------------------------
    def _delay_s(self, sysid: int, stream: str, legs: tuple) -> float:
        rng = self.fate.rngs[sysid][stream]
        total = 0.0
        for leg in legs:  # always draw, so the stream does not depend on --no-latency
            total += float(draw_latency_s(leg.fixed_s, leg.jitter_s, rng, speedup=self.cfg.speedup))
        return total if self.cfg.latency_enabled else 0.0

    def _release(self, stream_key: tuple, ingress_t_s: float, delay_s: float, delivered: bool) -> float:
        prev = self._prev_release.get(stream_key, -math.inf)
        t = float(release_time_s(ingress_t_s, delay_s, prev, self.latency.reorder))
        if delivered:
            self._prev_release[stream_key] = max(prev, t)
        return t

    MAX_CONTROL_TRIES = 16  # reliable control at PER ~1 (a dead zone): delivered after this many tries,
    # as the batch engine, which has no control traffic, never loses it (counted: control_forced)

    def _draw(self, direction: str, sysid: int, per: float, data: bytes, info: FrameInfo, t_in: float) -> bool:
        """Fate of one frame. With ``reliable_control`` (lockstep), a frame that is not one of the
        swarm's exchanges is retried in the link until delivered (at most ``MAX_CONTROL_TRIES``):
        each failed try draws from the vehicle's own stream (never the keyed swarm fates) and is
        recorded as a dropped datagram."""
        ok = self.fate.draw(sysid, direction, per, data, info.msg)
        if not self.cfg.reliable_control or info.msg in KEYED_MSGS:
            return ok
        tries = 1
        while not ok and tries < self.MAX_CONTROL_TRIES:
            self._account(direction, sysid, MEC_SYSID, info, False, data, t_in, t_in, per)
            self.stats.count("control_retries")
            ok = self.fate.draw(sysid, direction, per, data, info.msg)
            tries += 1
        if not ok:
            self.stats.count("control_forced")
        return True

    # -- uplink and peer (from the vehicle edge) ------------------------------------------
    def _on_up(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        sysid = _sysid_of_key(key, self.keys.up_prefix)
        if sysid not in self.sysids:
            self.stats.count("unknown_sysid")
            self._warn("bs-edge: sample on %s for an unknown vehicle", key)
            return
        try:
            _, _, ingress_t_s, _ = unpack_header(attachment)
        except ValueError as exc:
            self.stats.count("bad_header")
            self._warn("bs-edge: %s on %s", exc, key)
            return
        info = self._inspect(payload)
        targets = self._peer_targets(sysid, info)
        if self._park(sysid, targets, payload, info, (key, payload, attachment)):
            return
        if targets:
            for receiver in targets:
                self._peer_copy(sysid, receiver, payload, info, ingress_t_s)
            return
        lat = self.latency.uplink
        with self._lock:
            per = self.fate.per(sysid, "ul")
            ok = self._draw("up", sysid, per, payload, info, ingress_t_s)
            t_rel = self._release(("up", sysid), ingress_t_s, self._delay_s(sysid, "lat_up", (lat,)), ok)
            if ok:
                self.scheduler.schedule(t_rel, self._send_mec, sysid, payload)
        self._account("up", sysid, MEC_SYSID, info, ok, payload, ingress_t_s, t_rel, per)

    def _park(self, sysid: int, targets, payload: bytes, info: FrameInfo, args: tuple) -> bool:
        """Lockstep with a PER map: a swarm exchange of round k is decided at the true cells of
        round k, so it waits until the truth records of its sender (and peer receivers) for that
        round are in (the truth and the frame take different paths here)."""
        if not self.cfg.reliable_control or self.truth is None or self.fate.per_override is not None:
            return False
        rnd = self.fate.round_of(payload, info.msg)
        if rnd is None:
            return False
        who = (sysid, *targets)
        with self._lock:
            if all(self.truth.round_of(s) >= rnd for s in who):
                return False
            self._parked.append((rnd, who, args))
        self.stats.count("parked_for_truth")
        return True

    def _release_parked(self) -> None:
        with self._lock:
            ready = [p for p in self._parked if all(self.truth.round_of(s) >= p[0] for s in p[1])]
            self._parked = [p for p in self._parked if p not in ready]
        for _, _, args in ready:
            self._on_up(*args)

    def _peer_targets(self, sysid: int, info: FrameInfo) -> list[int]:
        target = info.target_system
        if target is None:
            return []
        if target in self.sysids and target != sysid:
            return [target]
        if target == 0 and info.msg_id == SWARM_STATE_ID:
            return [s for s in sorted(self.sysids) if s != sysid]
        return []

    def _peer_copy(self, sender: int, receiver: int, payload: bytes, info: FrameInfo, ingress_t_s: float) -> None:
        legs = (self.latency.uplink, self.latency.downlink)
        with self._lock:
            per_ul = self.fate.per(sender, "ul")
            ok_ul = self.fate.draw(sender, "peer_ul", per_ul, payload, info.msg, peer=receiver)
            per_dl = self.fate.per(receiver, "dl")
            ok_dl = self.fate.draw(receiver, "peer_dl", per_dl, payload, info.msg, peer=sender)
            ok = ok_ul and ok_dl
            t_rel = self._release(("peer", sender, receiver), ingress_t_s, self._delay_s(sender, "lat_peer", legs), ok)
        self.stats.peer_leg("ul", ok_ul)
        self.stats.peer_leg("dl", ok_dl)
        if ok:
            self.bus.publish(self.keys.down(receiver), payload, pack_header("peer", sender, ingress_t_s, t_rel))
        per = 1.0 - (1.0 - per_ul) * (1.0 - per_dl)
        self._account("peer", sender, receiver, info, ok, payload, ingress_t_s, t_rel, per, ul_leg=ok_ul)

    def _send_mec(self, sysid: int, data: bytes) -> None:
        try:
            self.sockets[sysid].sendto(data, self.mec_addr)
        except OSError as exc:
            self.stats.count("send_errors")
            self._warn("bs-edge: send to MEC %s failed: %s", self.mec_addr, exc)

    # -- downlink (from the MEC) ----------------------------------------------------------
    def _on_mec(self, sysid: int, data: bytes, addr: tuple) -> None:
        ingress_t_s = self.clock()
        if addr[:2] != self.mec_addr[:2]:
            self.stats.count("foreign_source")
        info = self._inspect(data)
        lat = self.latency.downlink
        with self._lock:
            per = self.fate.per(sysid, "dl")
            ok = self._draw("down", sysid, per, data, info, ingress_t_s)
            t_rel = self._release(("down", sysid), ingress_t_s, self._delay_s(sysid, "lat_down", (lat,)), ok)
        if ok:
            self.bus.publish(self.keys.down(sysid), data, pack_header("down", MEC_SYSID, ingress_t_s, t_rel))
        self._account("down", sysid, MEC_SYSID, info, ok, data, ingress_t_s, t_rel, per)

    # -- truth, inspection, accounting -----------------------------------------------------
    def _on_truth(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        key_sysid = _sysid_of_key(key, self.keys.truth_prefix)
        try:
            rec = json.loads(payload)
            sysid = rec["sysid"]
            x_m, y_m = float(rec["x_m"]), float(rec["y_m"])
            if not isinstance(sysid, int) or sysid not in self.sysids or (key_sysid is not None and key_sysid != sysid):
                raise ValueError(f"sysid {sysid!r} on {key} is not a vehicle of this run")
            if not (math.isfinite(x_m) and math.isfinite(y_m)):
                raise ValueError("non-finite position")
        except (ValueError, KeyError, TypeError) as exc:
            self.stats.count("truth_rejected")
            self._warn("bs-edge: truth record on %s rejected: %s", key, exc)
            return
        rnd = rec.get("round")
        self.truth.update(sysid, x_m, y_m, rnd if isinstance(rnd, int) else None)
        self.stats.count("truth_reports")
        if self._parked:
            self._release_parked()

    def _inspect(self, data: bytes) -> FrameInfo:
        info = self.inspector.inspect(data)
        if not info.parsed:
            self.stats.count("unparsed")
        elif info.bad_bytes:
            self.stats.count("trailing_garbage")
        if info.signed:
            self.stats.count("signed")
        return info

    def _account(self, direction: str, sysid: int, peer: int, info: FrameInfo, ok: bool, data: bytes, t_in: float,
                 t_rel: float, per: float, ul_leg: bool | None = None) -> None:
        latency_s = t_rel - t_in if ok else None
        self.stats.record(direction, sysid, info.msg, ok, len(data), latency_s, peer=peer)
        if self.cfg.publish_packets:  # FIELDS order of packets.py
            self.packets.add((t_in, direction, sysid, peer, info.msg, ok, latency_s, len(data), per, ul_leg))


def _resolve(host: str, port: int) -> tuple:
    try:
        return socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4]
    except socket.gaierror as exc:
        raise ValueError(f"cannot resolve MEC host {host!r}: {exc.strerror}") from None


