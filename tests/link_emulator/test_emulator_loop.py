"""The one-thread path of the emulator (loop.py) and its parts: batched reads with kernel
stamps, sends with the GIL held, the inline release heap, the timing histograms."""

from __future__ import annotations

import math
import socket
import threading
import time

import pytest

from link_emulator.emulator import EmulatorConfig, LinkEmulator, Role
from link_emulator.emulator import udp_batch
from link_emulator.emulator.loop import InlineScheduler, LinkLoop, selector_timeout_s
from link_emulator.emulator.timing import TimingHistogram
from link_emulator.emulator.udp_io import HeldSender, bind_udp, enable_kernel_stamps
from missions.schema import Latency, LatencyDirection
from uav_firmware_sim.dialect import mavlink_module

MAV = mavlink_module()
needs_recvmmsg = pytest.mark.skipif(not udp_batch.available(), reason="recvmmsg through ctypes: Linux, 64-bit")


def test_histogram_quantiles_are_bin_upper_edges_and_max_is_exact():
    h = TimingHistogram()
    for i in range(1000):
        h.add(i * 1e-5)  # 0 .. 9.99 ms, one per 10 us bin
    h.add(0.5)
    h.add(-1.0)  # early: counted as 0
    s = h.summary_ms()
    assert s["n"] == 1002 and s["max_ms"] == 500.0
    assert s["p50_ms"] == pytest.approx(5.0, abs=0.02) and s["p99_ms"] == pytest.approx(9.9, abs=0.02)
    assert h.merged(h).n == 2004 and h.merged(h).quantile_s(0.5) == h.quantile_s(0.5)


@needs_recvmmsg
def test_batch_reader_gives_every_datagram_its_sender_and_a_kernel_stamp_in_order():
    rx, tx = bind_udp("127.0.0.1", 0), bind_udp("127.0.0.1", 0)
    try:
        assert enable_kernel_stamps(rx)
        t0 = time.time()
        for i in range(150):  # more than one recvmmsg batch (64)
            tx.sendto(b"d%03d" % i, rx.getsockname())
        got = []
        reader = udp_batch.BatchReader()
        assert reader.drain(rx, lambda d, a, t: got.append((d, a, t)), limit=100) == 100  # the limit holds
        assert reader.drain(rx, lambda d, a, t: got.append((d, a, t))) == 50
        assert [d for d, _, _ in got] == [b"d%03d" % i for i in range(150)]
        assert {a for _, a, _ in got} == {tx.getsockname()}
        stamps = [t for _, _, t in got]
        assert stamps == sorted(stamps) and t0 - 0.01 <= stamps[0] and stamps[-1] <= time.time()
    finally:
        rx.close()
        tx.close()


@needs_recvmmsg
def test_batch_sender_sends_every_datagram_in_order_to_its_own_address_and_counts_refusals():
    rxs, tx = [bind_udp("127.0.0.1", 0) for _ in range(3)], bind_udp("127.0.0.1", 0)
    try:
        for rx in rxs:
            rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        items = [(b"d%03d" % i + b"x" * (i % 40), rxs[i % 3].getsockname()) for i in range(150)]  # > one sendmmsg (64)
        items.insert(70, (b"y" * 3000, rxs[0].getsockname()))  # longer than a slot: sent on its own, in place
        items.insert(10, (b"refused", ("127.0.0.1", 0)))  # port 0: the kernel refuses it, the rest still go
        assert udp_batch.BatchSender().send(tx, items) == (151, 1)
        for k, rx in enumerate(rxs):
            rx.settimeout(2.0)
            want = [d for d, a in items if a == rx.getsockname()]
            got = [rx.recvfrom(4096) for _ in want]
            assert [d for d, _ in got] == want and {a for _, a in got} == {tx.getsockname()}
    finally:
        for sock in (*rxs, tx):
            sock.close()


def test_held_sender_sends_like_sendto_and_raises_oserror_on_a_closed_socket():
    rx, tx = bind_udp("127.0.0.1", 0), bind_udp("127.0.0.1", 0)
    rx.setblocking(True)
    rx.settimeout(2.0)
    sender = HeldSender()
    sender.sendto(tx, b"hello", rx.getsockname())
    assert rx.recvfrom(100) == (b"hello", tx.getsockname())
    tx.close()
    with pytest.raises(OSError):
        sender.sendto(tx, b"x", rx.getsockname())
    rx.close()


def test_inline_scheduler_runs_in_time_order_fifo_on_ties_and_counts_what_stop_discards():
    now = [10.0]
    woken = []
    sched = InlineScheduler(lambda: now[0], lambda: woken.append(1))
    out = []
    sched.schedule_many([(12.0, out.append, "c"), (11.0, out.append, "a"), (11.0, out.append, "b")])
    assert woken == [1]  # from a thread that is not the loop's: the new earliest entry wakes it
    assert sched.wait_s() == pytest.approx(1.0)
    now[0] = 11.5
    assert sched.run_due() == 2 and out == ["a", "b"]
    assert sched.lateness.n == 2 and sched.max_lateness_s == pytest.approx(0.5)
    assert sched.stop() == 1  # "c" never ran
    sched.schedule(13.0, out.append, "late")
    assert sched.stop() == 1 and sched.stop() == 0 and out == ["a", "b"]


def test_link_loop_serves_both_edges_on_one_thread_with_the_modelled_delay():
    fixed = LatencyDirection(fixed_s=0.02, jitter_s=0.0)
    mec = bind_udp("127.0.0.1", 0)
    mec.setblocking(True)
    mec.settimeout(3.0)
    cfg = EmulatorConfig(n_vehicles=2, role=Role.BOTH, vehicle_port_base=0, per_override=0.0, mec_port=mec.getsockname()[1],
                         zenoh_listen=("tcp/127.0.0.1:0",), latency=Latency(uplink=fixed, downlink=fixed), run_id="loop")
    vehicle = bind_udp("127.0.0.1", 0)
    vehicle.setblocking(True)
    vehicle.settimeout(3.0)
    mav = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
    with LinkEmulator(cfg) as em:
        if not udp_batch.available():
            pytest.skip("no LinkLoop here")
        assert isinstance(em.vehicle_edge.reactor, LinkLoop) and em.vehicle_edge.reactor is em.bs_edge.reactor
        names = {t.name for t in threading.enumerate()}
        assert "link-loop" in names and not {"vehicle-edge-udp", "bs-edge-udp", "vehicle-edge-release"} & names
        frame = mav.heartbeat_encode(2, 3, 0, 0, 0).pack(mav)
        t0 = time.time()
        vehicle.sendto(frame, ("127.0.0.1", em.vehicle_ports[1]))
        data, addr = mec.recvfrom(1000)
        t_up = time.time() - t0
        mec.sendto(data, addr)  # echoed: the downlink
        assert vehicle.recvfrom(1000)[0] == frame
        t_both = time.time() - t0
        stats = em.stats()
    assert data == frame and t_up >= 0.02 and t_both >= 0.04  # never early
    assert stats["totals"]["up"]["delivered"] == 1 and stats["totals"]["down"]["delivered"] == 1
    late = stats["timing"]["bs_edge"]["release_late"]
    assert late["shared"] is True and late["n"] == 2
    mec.close()
    vehicle.close()


def test_selector_timeout_never_wakes_after_the_wait():
    """selectors rounds ceil(t * 1e3) * 1e-3 and epoll rounds that up through nanoseconds: the
    timeout asked for must not come out past the wait (k * 1e-3 did for k = 9, 13, 18, ... ms)."""
    for k in range(1, 501):
        wait_s = k / 1e3 + 0.0004
        t = selector_timeout_s(wait_s)
        passed_ns = math.ceil((math.ceil(t * 1e3) * 1e-3) * 1e9)  # what epoll.poll is given, in ns
        assert passed_ns <= wait_s * 1e9, (k, t)
        assert t >= (k - 1) / 1e3  # at most one ms early: the rest is a precise sleep
