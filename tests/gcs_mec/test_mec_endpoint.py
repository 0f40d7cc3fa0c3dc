"""The MEC endpoint, registry and mission upload client with real UDP and real vehicles."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from gcs_mec.mec import messages as m
from gcs_mec.mec.endpoint import EndpointError, MavEndpoint, parse_udp_url
from gcs_mec.mec.mission_client import MissionUploader
from gcs_mec.mec.registry import EXTERNAL, SWARM, Registry
from missions import builtin_mission, geodesy, load_mission
from uav_firmware_sim.dialect import MEC_COMPID, MEC_SYSID, mavlink_module
from uav_firmware_sim.host import VehicleHost

mav = mavlink_module()


def _pump(ep: MavEndpoint, until, timeout_s: float = 5.0, on=None):
    deadline = time.monotonic() + timeout_s
    got = []
    while time.monotonic() < deadline:
        for msg, addr in ep.poll(0.02):
            got.append((msg, addr))
            if on is not None:
                on(msg, addr)
        if until(got):
            return got
    raise AssertionError(f"timed out; got {[g[0].get_type() for g in got]}")


def test_endpoint_parses_routes_and_counts_bad_input():
    ep = MavEndpoint(("127.0.0.1", 0))
    try:
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        peer.bind(("127.0.0.1", 0))
        packer = mav.MAVLink(None, srcSystem=7, srcComponent=1)
        state = mav.MAVLink_swarm_state_message(MEC_SYSID, MEC_COMPID, 4, 10.5, 20.5, 33.0, 10.5, 20.5, 33.0, 16)
        peer.sendto(state.pack(packer), ep.address)
        peer.sendto(b"\xfd\x09garbage that is not mavlink", ep.address)
        got = _pump(ep, lambda g: len(g) >= 1)
        obj = m.from_mavlink(got[0][0])
        assert isinstance(obj, m.StateReport) and obj.sysid == 7 and obj.round == 4 and obj.retry
        assert ep.addr_of[7] == peer.getsockname()
        # the reply goes to where sysid 7 was heard, packed with the MEC's identity
        assert ep.send(7, m.to_gbest(7, 4, 1.0, 2.0, 3.0, 49.0, 7.0))
        data, _ = peer.recvfrom(4096)
        reply = mav.MAVLink(None).parse_buffer(data)[0]
        assert reply.get_type() == "SWARM_GBEST" and reply.get_srcSystem() == MEC_SYSID and reply.round == 4
        _pump(ep, lambda g: True, 0.2)
        assert ep.stats.bad_datagrams >= 1 and ep.stats.rx_by_type["SWARM_STATE"] == 1
        assert not ep.send(99, m.to_heartbeat()) and ep.stats.unroutable == 1
    finally:
        ep.close()


def test_policy_rejections_are_counted_not_raised():
    ep = MavEndpoint(("127.0.0.1", 0), accept=lambda msg, addr: msg.get_srcSystem() != 13)
    try:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for sysid in (13, 14):
            s.sendto(mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav.MAVLink(None, srcSystem=sysid)), ep.address)
        got = _pump(ep, lambda g: len(g) >= 1)
        _pump(ep, lambda g: True, 0.2)
        assert [g[0].get_srcSystem() for g in got] == [14] and ep.stats.rejected_frames == 1
    finally:
        ep.close()


def test_endpoint_errors_carry_the_address():
    ep = MavEndpoint(("127.0.0.1", 0))
    try:
        with pytest.raises(EndpointError) as e:
            MavEndpoint(ep.address)
        assert e.value.address == ep.address and str(ep.address[1]) in str(e.value)
    finally:
        ep.close()
    assert parse_udp_url("udpin:127.0.0.1:14550") == ("127.0.0.1", 14550)
    with pytest.raises(ValueError):
        parse_udp_url("udpin:host:notaport")


def _hb():
    return mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)


def test_registry_join_timeout_rejoin_and_kinds():
    hb, state = _hb(), mav.MAVLink_swarm_state_message(250, 191, 4, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 0)
    reg = Registry([1, 2], timeout_s=1.0)
    assert reg.seen(1, ("127.0.0.1", 5), 0.0, hb).kind == "joined"
    assert reg.seen(1, ("127.0.0.1", 5), 0.5, state) is None and reg.get(1).last_seen_s == 0.5
    assert reg.seen(42, ("127.0.0.1", 6), 0.5, hb).kind == "joined"
    assert reg.get(1).kind == SWARM and reg.get(42).kind == EXTERNAL
    events = reg.sweep(2.0)
    assert sorted(e.sysid for e in events) == [1, 42] and not reg.get(1).alive
    assert reg.seen(1, ("127.0.0.1", 7), 2.05, state) is None and not reg.get(1).alive  # only a HEARTBEAT
    assert reg.seen(1, ("127.0.0.1", 7), 2.1, hb).kind == "rejoined" and reg.get(1).addr == ("127.0.0.1", 7)
    strict = Registry([1], admit=lambda sysid, msg: SWARM if sysid == 1 else None)
    assert strict.seen(9, None, 0.0, hb).kind == "refused" and 9 not in strict
    assert strict.admission_summary()["refused_systems"] == {"9": "refused"}


def test_registry_admits_on_heartbeat_only_and_caps_without_wrapping():
    hb, state = _hb(), mav.MAVLink_swarm_state_message(250, 191, 4, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 0)
    reg = Registry([1, 2], timeout_s=1.0, max_vehicles=4)
    for sysid in (7, 8, 9):
        assert reg.seen(sysid, None, 0.0, state) is None and sysid not in reg  # no HEARTBEAT, no record
    assert reg.dropped["no_heartbeat"] == 3
    assert reg.seen(50, None, 0.1, hb).kind == "joined" and reg.seen(51, None, 0.1, hb).kind == "joined"
    assert reg.seen(52, None, 0.2, hb).kind == "refused" and 52 not in reg  # two others: the cap
    assert reg.seen(52, None, 0.3, hb) is None and reg.dropped["max_vehicles"] == 2
    assert reg.seen(2, None, 0.4, hb).kind == "joined"  # the swarm's own slots stay reserved
    reg.sweep(5.0)  # everyone lost: their slots are kept for their rejoin, not handed out
    assert reg.seen(53, None, 5.1, hb).kind == "refused" and reg.seen(50, None, 5.1, hb).kind == "rejoined"
    summary = reg.admission_summary()
    assert summary["admitted"] == 3 and summary["refused_systems"] == {"52": "max_vehicles", "53": "max_vehicles"}
    with pytest.raises(ValueError):
        Registry([1, 2, 3], max_vehicles=2)


def test_detour_upload_to_a_real_vehicle_and_a_per_vehicle_failure(tmp_path):
    mission = load_mission(builtin_mission("paper_plant"))
    ep = MavEndpoint(("127.0.0.1", 0))
    host = VehicleHost(mission, 1, 5, f"udpout:127.0.0.1:{ep.address[1]}", speedup=1.0, tick_hz=100,
                       start_positions_m=np.array([[100.5, 100.5]]))
    host.start_thread()
    try:
        _pump(ep, lambda g: any(x[0].get_type() == "HEARTBEAT" for x in g))
        up = MissionUploader(ep.send, time.monotonic, timeout_s=0.2, max_resends=2)
        cells = np.array([[101, 101], [103, 104], [106, 106]])
        pts = mission.grid.center_m(cells)
        lat, lon, _ = geodesy.local_to_geodetic(mission.config.geodetic_origin, pts[:, 0], pts[:, 1], 0.0)
        up.start(5, [(float(a), float(b), 10.0) for a, b in zip(lat, lon)], tag="ok")
        ep.addr_of[77] = ("127.0.0.1", 9)  # discard port: nobody answers
        up.start(77, [(float(lat[0]), float(lon[0]), 10.0)], tag="lost")
        outcomes = []

        def on(msg, addr):
            obj = m.from_mavlink(msg)
            if isinstance(obj, m.MissionRequest):
                up.on_request(obj)
            elif isinstance(obj, m.MissionAck):
                out = up.on_ack(obj)
                if out is not None:
                    outcomes.append(out)

        def done(_):
            outcomes.extend(up.poll())
            return len(outcomes) == 2

        _pump(ep, done, 5.0, on)
        by = {o.tag: o for o in outcomes}
        assert by["ok"].ok and by["ok"].n_items == 3
        assert not by["lost"].ok and by["lost"].reason == "timeout" and by["lost"].resends == 2
        items = host.vehicles[0].missions.items
        got = mission.grid.cell_of(np.array([it.local_m[:2] for it in items]))
        assert np.array_equal(got, cells)
        assert all(it.frame == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT and it.z == pytest.approx(10.0) for it in items)
    finally:
        host.close()
        ep.close()


def test_wake_ends_a_poll_at_once():
    """``wake()`` from another thread (the Zenoh bus when a lockstep record came) ends a waiting poll."""
    import threading

    ep = MavEndpoint(("127.0.0.1", 0))
    try:
        threading.Timer(0.05, ep.wake).start()
        t0 = time.monotonic()
        assert ep.poll(10.0) == [] and time.monotonic() - t0 < 5.0
    finally:
        ep.close()


def test_registry_sweep_times_out_each_vehicle_when_due_though_it_skips_quiet_sweeps():
    """``Registry.sweep`` returns at once while no live record can be due (the oldest last-seen
    plus the timeout); each vehicle still times out at its first sweep past its own deadline."""
    reg = Registry((1, 2, 3), timeout_s=3.0)
    hb = m.mav.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3)
    assert reg.sweep(-1.0) == []  # nobody yet: the vehicles heard next are still looked at
    for s, t in ((1, 0.0), (2, 2.0), (3, 2.5)):
        reg.seen(s, ("127.0.0.1", 9000 + s), t, hb)
    assert reg.sweep(2.9) == [] and reg.sweep(3.0) == []
    assert [e.sysid for e in reg.sweep(3.01)] == [1]
    reg.seen(2, ("127.0.0.1", 9002), 4.0, hb)  # heard again: its deadline moves on
    assert reg.sweep(5.4) == [] and [e.sysid for e in reg.sweep(5.6)] == [3]
    reg.seen(1, ("127.0.0.1", 9001), 5.7, hb)  # rejoins
    assert reg.sweep(6.9) == [] and [e.sysid for e in reg.sweep(7.1)] == [2]
    assert [e.sysid for e in reg.sweep(8.8)] == [1] and reg.alive() == []
    reg.seen(3, ("127.0.0.1", 9003), 20.0, hb)  # back after a quiet spell with nobody alive
    assert reg.sweep(22.9) == [] and [e.sysid for e in reg.sweep(23.1)] == [3]
