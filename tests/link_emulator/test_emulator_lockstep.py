"""The emulator's lockstep mode (``--lockstep``): a datagram leaves when decided (its modelled
latency recorded, not waited for), the swarm exchanges' records are published at once, and a
reactor pass's datagrams are decided as one batch. Real UDP sockets and a real Zenoh session."""

from __future__ import annotations

import socket
import threading
import time

from link_emulator.emulator.packets import decode_columns, rows_of
from link_emulator.emulator.udp_io import UdpReactor, bind_udp
from missions.schema import Latency, LatencyDirection

from test_emulator import drain, heartbeat, running, send, swarm_state, wait_for, zenoh_client

SLOW = Latency(uplink=LatencyDirection(fixed_s=3.0, jitter_s=0.0), downlink=LatencyDirection(fixed_s=3.0, jitter_s=0.0))


def test_lockstep_sends_at_once_and_publishes_swarm_records_at_once():
    """3 s of modelled latency and a 10 s record period: in lockstep the SWARM_STATE reaches the MEC
    and its record reaches a subscriber long before either, and the record carries the 3 s."""
    batches, lock = [], threading.Lock()

    def on_packet(sample):
        with lock:
            batches.append(decode_columns(sample.payload.to_bytes()))

    with running(n=2, per_override=0.0, latency=SLOW, lockstep=True, reliable_control=True, run_id="ls",
                 packet_batch_s=10.0) as (em, mec, vehicles):
        session = zenoh_client(em.config.zenoh_listen[0])
        sub = session.declare_subscriber("swarm/ls/link/packets", on_packet)
        try:
            # until the emulator knows the subscriber: a SWARM_STATE whose record arrives (at once)
            t0 = time.monotonic()
            assert wait_for(lambda: (send(em, vehicles, 1, swarm_state(1, 250)) and False) or batches, 5.0)
            got = drain(mec, quiet_s=0.2, limit_s=2.0, expect=1)
            assert got and time.monotonic() - t0 < 2.9, "the datagram waited for its modelled latency"
            rows = [r for b in batches for r in rows_of(b)]
            assert rows[0]["msg"] == "SWARM_STATE" and rows[0]["delivered"] and abs(rows[0]["latency_s"] - 3.0) < 1e-9
            send(em, vehicles, 2, heartbeat(2))  # not a swarm exchange: its record waits for the period
            assert drain(mec, quiet_s=0.2, limit_s=2.0, expect=1)
            time.sleep(0.3)
            with lock:
                assert not [r for b in batches for r in rows_of(b) if r["msg"] == "HEARTBEAT"]
        finally:
            sub.undeclare()
            session.close()


def test_reactor_pass_hands_a_burst_over_once():
    """Datagrams already queued on two sockets are all handled before one on_pass call."""
    socks = [bind_udp("127.0.0.1", 0) for _ in range(2)]
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    events, done = [], threading.Event()
    reactor = UdpReactor(name="test-reactor")
    for i, s in enumerate(socks):
        reactor.add(s, lambda data, addr, i=i: events.append(("dgram", i, data)))
    reactor.on_pass = lambda: (events.append(("pass",)), done.set())
    for k in range(10):
        tx.sendto(bytes([k]), socks[k % 2].getsockname())
    try:
        reactor.start()
        assert done.wait(5.0)
        assert [e[0] for e in events] == ["dgram"] * 10 + ["pass"]
    finally:
        reactor.stop()
        tx.close()
