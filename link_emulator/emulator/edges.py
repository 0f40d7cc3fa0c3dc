"""The base-station edge (fate, latency, MEC UDP); the vehicle edge is in ``vehicle_edge``."""

from __future__ import annotations

import json
import logging
import math
import socket
import threading
import time
from collections import deque
from collections.abc import Callable

from missions.schema import Latency

from link_emulator.ratelimit import FloodGuard

from .config import (MEC_SYSID, EmulatorConfig, Keys, gather_window_s, pack_header, shard_label, subscription_keys,
                     sysid_of_key)
from .fate import KEYED_MSGS, FateModel, TruthTable
from .decide import BatchDecider
from .faults import FaultSchedule, Outage, parse_fault_request
from .frames import FrameInfo, FrameInspector
from .latency import ReleaseScheduler, name_os_thread
from .loop import LinkLoop
from .packets import PacketBuffer, encode_batch
from .stats import LinkStats, RateLimitedWarning
from .timing import TimingHistogram
from .udp_io import HeldSender, UdpReactor, bind_udp, resolve_udp
from .vehicle_edge import kernel_stamps_usable, read_sample
from .zenoh_io import Bus

log = logging.getLogger(__name__)
_monotonic = time.monotonic


class BaseStationEdge:
    """Decides every fate, draws latencies, talks UDP to the MEC (one socket per vehicle).

    Arrivals (``link/up`` samples on Zenoh's thread, MEC datagrams on the UDP thread) go
    into an inbox. An arrival that finds nothing queued and nobody deciding is decided at
    once on its own thread; under load the backlog goes to the decider thread, which takes
    everything queued as one batch (``decide.BatchDecider``: vectorised draws per stream).
    Release times are computed from the ingress stamps, so batching adds no latency as long
    as a turn is shorter than the modelled delay. Under load (an arrival within the gather
    window of the previous one) the decider waits one window (:func:`gather_window_s`, at
    most half the smallest modelled delay) before it takes the backlog: a few large batches
    instead of one small batch per datagram, with the same draws (batch boundaries never
    change a value) and no added latency.
    """

    MAX_BATCH = 512  # bounds one turn (GIL hold) so the release threads stay on time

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
        loop: LinkLoop | None = None,
    ) -> None:
        """``loop``: one thread for both edges (``loop.LinkLoop``: its reactor and release heap), else own threads."""
        self.cfg, self.bus, self.stats, self.clock = config, bus, stats, clock
        self.keys = Keys(config.run_id)
        self.fate, self.truth, self.latency, self.inspector = fate, truth, latency, inspector
        self.sysids = frozenset(config.sysids)  # served here (this shard)
        self.swarm = frozenset(config.all_sysids)  # every vehicle of the run (p2p targets, truth)
        self.mec_addr = resolve_udp(config.mec_host, config.mec_port)
        self.mec_addrs = {s: resolve_udp(config.mec_host, config.mec_port_of(s)) for s in config.sysids}  # by network
        bind_host = config.mec_bind_host or ("127.0.0.1" if self.mec_addr[0].startswith("127.") else "0.0.0.0")
        if loop is not None:
            self.scheduler, self.reactor = loop.timers, loop
        else:
            self.scheduler = ReleaseScheduler(clock, config.spin_s, name="bs-edge-release")
            self.reactor = UdpReactor(name="bs-edge-udp", stamped=kernel_stamps_usable(config, clock))
        self.ingress_wait = TimingHistogram()  # read time - kernel receive time, per MEC datagram (stamped reactor)
        self.faults = FaultSchedule(seed=config.seed)
        self.decider = BatchDecider(fate, latency, speedup=config.speedup, latency_enabled=config.latency_enabled,
                                    faults=self.faults)
        self._inbox: deque = deque()
        self._window_s = gather_window_s(config, latency)
        self._last_arrival_s = -math.inf  # time.monotonic() of the previous arrival
        self._wake = threading.Event()
        self._decide_lock = threading.Lock()  # whoever holds it decides (decider thread or an idle arrival)
        self._stopping = False
        self._decide_thread = threading.Thread(target=self._decide_loop, name="bs-edge-decide", daemon=True)
        self.batches = 0
        self._warn = RateLimitedWarning(log)
        self.flood = FloodGuard(config.rate_limit, clock, log, "bs-edge (MEC side)")
        self.sockets: dict[int, socket.socket] = {}
        self._sender = HeldSender()
        try:
            for sysid in config.sysids:
                self.sockets[sysid] = bind_udp(bind_host, 0)
        except OSError:
            for sock in self.sockets.values():
                sock.close()
            raise
        self.mec_side_ports: dict[int, int] = {s: sock.getsockname()[1] for s, sock in self.sockets.items()}
        self._parked: list[tuple] = []  # lockstep: (round, sysids, arrival) waiting for their truth records
        self._park_lock = threading.Lock()
        self.packets = PacketBuffer()
        self.packet_batches = 0
        self._flush_stop = threading.Event()
        self._flush_lock = threading.Lock()
        self._flusher = threading.Thread(target=self._flush_loop, name="bs-edge-packets", daemon=True)
        self._local_down: Callable[[list], None] | None = None  # VehicleEdge.deliver_down_many on one session
        self._local_vehicles: frozenset[int] = frozenset()

    def connect_local(self, deliver_down_many: Callable[[list], None], sysids) -> None:
        """Both edges on one session: link/down for ``sysids`` goes to the vehicle edge by one
        direct call per decided batch (``VehicleEdge.deliver_down_many``; and to other sessions
        only); other targets (other shards) over Zenoh."""
        self._local_down, self._local_vehicles = deliver_down_many, frozenset(sysids)

    def start(self) -> None:
        for sysid, sock in self.sockets.items():
            self.reactor.add(sock, lambda data, addr, t_rx=None, s=sysid: self._on_mec(s, data, addr, t_rx))
        if self.cfg.lockstep:
            self.reactor.on_pass = self.decide_arrivals
        else:  # what one pass read is decided on this thread at the pass's end (no hop to the decider)
            self.reactor.on_pass, self.reactor.pass_batch = self.decide_pass, 1
        if self.truth is not None:
            self.bus.subscribe(self.keys.truth_prefix + "*", self._on_truth)
        t0 = self.clock()
        for start_s, duration_s in self.cfg.blackouts:  # sim seconds from now
            start = t0 + start_s / self.cfg.speedup
            self.faults.add(Outage(start, start + duration_s / self.cfg.speedup))
        self.bus.subscribe(self.keys.fault, self._on_fault)
        for key in subscription_keys(self.keys.up_prefix, self.cfg):
            self.bus.subscribe(key, self._on_up)
        self._decide_thread.start()
        self.scheduler.start()
        self.reactor.start()
        if self.cfg.publish_packets:
            self._flusher.start()

    def stop(self) -> None:
        self._stopping = True  # the decider decides what has arrived, then exits
        self._wake.set()
        if self._decide_thread.is_alive():
            self._decide_thread.join(timeout=5.0)
        discarded = self.scheduler.stop(drain=False)  # first: no send on a closed socket
        self.reactor.stop()
        discarded += len(self._inbox)  # arrived after the decider's last turn
        if discarded:
            self.stats.count("discarded_at_stop", discarded)
        self._flush_stop.set()
        if self._flusher.is_alive():
            self._flusher.join(timeout=5.0)
        if self.cfg.publish_packets:
            self.flush_packets()  # the last rows go out before the final stats

    # -- link/packets batches ---------------------------------------------------------------
    def _flush_loop(self) -> None:
        name_os_thread()
        while not self._flush_stop.wait(self.cfg.packet_batch_s):
            self.flush_packets()

    PACKET_CHUNK = 256  # rows per link/packets sample: one encode holds the GIL ~0.06 ms (3000 rows in one: 2.9 ms,
    # during which the datagram path waited: the added-latency tail at 45 k datagrams/s)

    def flush_packets(self) -> int:
        """Publish the buffered rows in batches of at most PACKET_CHUNK (nothing when empty);
        returns the row count."""
        with self._flush_lock:  # the flusher thread and (lockstep) the deciding thread: seq stays in order
            rows = self.packets.take()
            for k in range(0, len(rows), self.PACKET_CHUNK):
                if k:
                    time.sleep(0)  # the GIL to the datagram path between chunks
                chunk = rows[k:k + self.PACKET_CHUNK]
                try:
                    payload = encode_batch(chunk, self.packet_batches, shard=shard_label(self.cfg))
                    self.bus.publish(self.keys.packets, payload, lossless=True)
                    self.packet_batches += 1
                except Exception as exc:  # a closed session at shutdown: count, never raise
                    self.stats.count("packet_rows_unpublished", len(chunk))
                    self._warn("bs-edge: packet batch not published: %s", exc)
            return len(rows)

    # -- arrivals: into the inbox ------------------------------------------------------------
    def _on_up(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        got = read_sample(key, attachment, self.keys.up_prefix, self.sysids, self.stats, self._warn,
                          "bs-edge", "an unknown vehicle")
        if got is not None:
            self.arrive_up(got[0], payload, got[1][2])

    def arrive_up(self, sysid: int, payload: bytes, ingress_t_s: float, defer: bool = False) -> None:
        """An uplink datagram of vehicle ``sysid`` (one of this edge's), stamped at ingress;
        ``defer``: only queued, the caller calls :meth:`decide_arrivals` at the end of its batch."""
        item = ("up", sysid, payload, ingress_t_s)
        if not self._park(sysid, payload, item):
            self._arrive(item, defer)

    def _on_mec(self, sysid: int, data: bytes, addr: tuple, t_rx: float | None = None) -> None:
        """A datagram from the MEC for vehicle ``sysid``; ``t_rx``: the kernel's receive time, None: now."""
        if t_rx is None:
            ingress_t_s = self.clock()
        else:
            ingress_t_s = t_rx
            self.ingress_wait.add(self.clock() - t_rx)
        # per socket and source: the MEC sends every vehicle's downlink from one address
        if self.flood.enabled and not (self.flood.admit_address((sysid, *addr), ingress_t_s)
                                       and self.flood.admit_sysid(sysid, ingress_t_s)):
            self.stats.count("rate_limited")
            return
        if addr[:2] != self.mec_addrs[sysid][:2]:
            self.stats.count("foreign_source")
        self._arrive(("down", sysid, data, ingress_t_s), True)  # decided at the pass's end (on_pass)

    def decide_arrivals(self) -> None:
        """Lockstep: decide what a reactor pass queued (``defer``), here when the decider is
        idle (no thread hop), else by the decider."""
        if not self._inbox:
            return
        if self._decide_lock.acquire(blocking=False):
            try:
                self._drain()
            finally:
                self._decide_lock.release()
        if self._inbox and not self._wake.is_set():
            self._wake.set()

    def decide_pass(self) -> None:
        """Not lockstep: decide what a reactor pass queued, on the reactor's thread (waiting
        for the lock if the other edge's reader is deciding). A pass holds what queued in the
        socket while the last one was decided, so batches grow with the load by themselves
        (vectorised draws, fewer turns) and no datagram waits for a thread hop or a gather
        window. Kernel ingress stamps make the wait for the lock part of the modelled delay."""
        if not self._inbox:
            return
        with self._decide_lock:
            self._drain()

    def _arrive(self, item: tuple, defer: bool = False) -> None:
        """Queue an arrival. With nothing else queued and the decider idle, decide it right
        here (no thread hop: the low-rate latency of the per-datagram path); otherwise wake
        the decider, which then takes the whole backlog as one batch. ``defer``: only queue it
        (a reactor pass in lockstep: :meth:`decide_arrivals` follows)."""
        inbox = self._inbox
        inbox.append(item)
        if defer:
            return
        now = _monotonic()
        quiet = now - self._last_arrival_s >= self._window_s  # low rate: no batch to wait for
        self._last_arrival_s = now
        if quiet and len(inbox) == 1 and self._decide_lock.acquire(blocking=False):
            try:
                self._drain()
            finally:
                self._decide_lock.release()
            if not inbox:
                return
        if not self._wake.is_set():
            self._wake.set()

    # -- the decider thread ------------------------------------------------------------------
    def _decide_loop(self) -> None:
        name_os_thread()
        while True:
            self._wake.wait(0.5)
            if self._window_s > 0.0 and not self._stopping:
                time.sleep(self._window_s)  # let the batch fill (see the class docstring)
            self._wake.clear()
            with self._decide_lock:
                self._drain()
            if self._stopping and not self._inbox:
                return

    def _drain(self) -> None:
        """Decide everything queued, in batches of at most MAX_BATCH (caller holds the lock)."""
        inbox = self._inbox
        while inbox:
            batch = []
            try:
                while len(batch) < self.MAX_BATCH:
                    batch.append(inbox.popleft())
            except IndexError:
                pass
            try:
                self._decide(batch)
            except Exception:  # never lose the thread; the batch is counted
                self.stats.count("decide_errors", len(batch))
                log.exception("bs-edge: deciding a batch of %d failed", len(batch))

    def _decide(self, batch: list[tuple]) -> None:
        txs = []
        for kind, sysid, payload, t_in in batch:
            info = self._inspect(payload)
            if kind == "up":
                targets = self._peer_targets(sysid, info)
                if targets:
                    txs.extend(("peer", sysid, r, info, payload, t_in) for r in targets)
                    continue
            txs.append((kind, sysid, MEC_SYSID, info, payload, t_in))
        ok, t_rel, per, (ul_ok, dl_ok) = self.decider.decide(txs)
        if self.cfg.reliable_control:
            ok, t_rel = list(ok), list(t_rel)
            self._retry_control(txs, ok, t_rel, per)
        keyed_peer = [tx[0] == "peer" and self.fate.keyed(tx[3].msg) for tx in txs]
        legs = iter(list(ul_ok)[len(ul_ok) - sum(keyed_peer):])  # the decider lists the keyed legs last
        ul_legs = [next(legs, None) if k else None for k in keyed_peer]
        sends, local = [], []
        for tx, delivered, t in zip(txs, ok, t_rel):
            if not delivered:
                continue
            direction, sysid, peer, _, payload, t_in = tx
            if direction == "up":
                sends.append((t, self._send_mec, sysid, payload))
            elif direction == "down":
                self._down(sysid, payload, ("down", MEC_SYSID, t_in, t), local)
            else:
                self._down(peer, payload, ("peer", sysid, t_in, t), local)
        if local:
            self._local_down(local)  # the vehicle edge's releases of this batch, in one call
        if self.cfg.lockstep:  # leave when decided, in release-time order (see EmulatorConfig.lockstep)
            for _, fn, *args in sorted(sends, key=lambda e: e[0]):
                fn(*args)
        else:
            self.scheduler.schedule_many(sends)
        if ul_ok:
            self.stats.peer_legs_many(ul_ok, dl_ok)
        self._account(txs, ok, t_rel, per, ul_legs)
        self.batches += 1

    def _down(self, sysid: int, payload: bytes, header: tuple, local: list) -> None:
        """Publish a link/down sample (``header``: ``pack_header``'s arguments, the release time
        last); for a vehicle of this session's vehicle edge, to other sessions only (when any
        subscribes) and ``(sysid, payload, release_t_s)`` into ``local`` (handed over directly)."""
        key = self.keys.down(sysid)
        if self._local_down is None or sysid not in self._local_vehicles:
            self.bus.publish(key, payload, pack_header(*header))
            return
        if self.bus.remote_wanted(key):
            self.bus.publish(key, payload, pack_header(*header), remote_only=True)
        local.append((sysid, payload, header[3]))

    MAX_CONTROL_TRIES = 16  # reliable control at PER ~1 (a dead zone): delivered after this many tries,
    # as the batch engine, which has no control traffic, never loses it (counted: control_forced)

    def _retry_control(self, txs: list, ok: list, t_rel: list, per: list) -> None:
        """Lockstep (``reliable_control``): a frame that is not one of the swarm's exchanges is
        retried in the link until delivered (at most ``MAX_CONTROL_TRIES``): each failed try draws
        from the vehicle's own stream (never the keyed swarm fates) and is recorded as dropped."""
        for i, tx in enumerate(txs):
            if ok[i] or tx[0] == "peer" or tx[3].msg in KEYED_MSGS:
                continue
            delivered, t = False, tx[5]
            for _ in range(self.MAX_CONTROL_TRIES - 1):
                self.stats.count("control_retries")
                r_ok, r_t, r_per, _ = self.decider.decide([tx])
                if r_ok[0]:
                    delivered, t = True, r_t[0]
                    break
                self._account([tx], [False], [tx[5]], [r_per[0]], [None])
            if not delivered:
                self.stats.count("control_forced")
            self._account([tx], [False], [tx[5]], [per[i]], [None])  # the first try, lost
            ok[i], t_rel[i] = True, t  # the caller sends it and records the delivered try

    def _park(self, sysid: int, payload: bytes, item: tuple) -> bool:
        """Lockstep with a PER map: a swarm exchange of round k is decided at the true cells of
        round k, so it waits until the truth records of its sender (and peer receivers) for that
        round are in (the truth and the frame take different paths here)."""
        if not self.cfg.reliable_control or self.truth is None or self.fate.per_override is not None:
            return False
        info = self.inspector.inspect(payload)
        rnd = self.fate.round_of(payload, info.msg)
        if rnd is None:
            return False
        who = (sysid, *self._peer_targets(sysid, info))
        with self._park_lock:
            if all(self.truth.round_of(s) >= rnd for s in who):
                return False
            self._parked.append((rnd, who, item))
        self.stats.count("parked_for_truth")
        return True

    def _release_parked(self) -> None:
        with self._park_lock:
            ready = [p for p in self._parked if all(self.truth.round_of(s) >= p[0] for s in p[1])]
            self._parked = [p for p in self._parked if p not in ready]
        for _, _, item in ready:
            self._arrive(item)

    def _peer_targets(self, sysid: int, info: FrameInfo) -> list[int]:
        target = info.target_system
        if target is None:
            return []
        if self.cfg.mec_network_ports:  # several MAVLink networks: a wire sysid of the sender's own network
            return self.cfg.network_peers(sysid, target, info.msg == "SWARM_STATE")
        if target in self.swarm and target != sysid:
            return [target]
        if target == 0 and info.msg == "SWARM_STATE":
            return [s for s in sorted(self.swarm) if s != sysid]
        return []

    def _send_mec(self, sysid: int, data: bytes) -> None:
        try:
            self._sender.sendto(self.sockets[sysid], data, self.mec_addrs[sysid])  # the GIL held (HeldSender)
        except OSError as exc:
            self.stats.count("send_errors")
            self._warn("bs-edge: send to MEC %s failed: %s", self.mec_addrs[sysid], exc)

    # -- truth, inspection, accounting -----------------------------------------------------
    def _on_truth(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        key_sysid = sysid_of_key(key, self.keys.truth_prefix)
        try:
            rec = json.loads(payload)
            sysid = rec["sysid"]
            x_m, y_m = float(rec["x_m"]), float(rec["y_m"])
            if not isinstance(sysid, int) or sysid not in self.swarm or (key_sysid is not None and key_sysid != sysid):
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

    def _on_fault(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        try:
            outage = parse_fault_request(payload, self.clock(), self.cfg.speedup, self.swarm)
        except ValueError as exc:
            self.stats.count("fault_rejected")
            self._warn("bs-edge: fault request on %s rejected: %s", key, exc)
            return
        if not self.faults.add(outage):
            self.stats.count("fault_rejected")
            self._warn("bs-edge: fault request on %s rejected: too many outages", key)
            return
        self.stats.count("fault_requests")
        log.warning("bs-edge: link fault PER %.2f for %s, %.3f s wall from now", outage.per,
                    "all" if outage.sysids is None else sorted(outage.sysids), outage.end_t_s - self.clock())

    def _inspect(self, data: bytes) -> FrameInfo:
        info = self.inspector.inspect(data)
        if not info.parsed:
            self.stats.count("unparsed")
        elif info.bad_bytes:
            self.stats.count("trailing_garbage")
        if info.signed:
            self.stats.count("signed")
        return info

    def _account(self, txs: list[tuple], ok: list[bool], t_rel: list[float], per: list[float], ul_legs=None) -> None:
        """``ul_legs``: per tx, a peer copy's sender leg (the p2p UL count), else None."""
        stats_rows, packet_rows = [], []
        legs = ul_legs if ul_legs is not None else [None] * len(txs)
        for (direction, sysid, peer, info, payload, t_in), delivered, t, p, leg in zip(txs, ok, t_rel, per, legs):
            latency_s = t - t_in if delivered else None
            stats_rows.append((direction, sysid, info.msg, delivered, len(payload), latency_s, peer))
            packet_rows.append((t_in, direction, sysid, peer, info.msg, delivered, latency_s, len(payload), p, leg))
        self.stats.record_many(stats_rows)
        if self.cfg.publish_packets:  # FIELDS order of packets.py
            self.packets.extend(packet_rows)
            if self.cfg.lockstep and any(r[4] in KEYED_MSGS for r in packet_rows):
                self.flush_packets()  # a lockstep round waits for this record: no batch period
