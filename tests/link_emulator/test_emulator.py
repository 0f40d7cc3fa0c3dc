"""Link emulator in-process: real UDP sockets, real Zenoh sessions on loopback, pymavlink frames."""

from __future__ import annotations

import contextlib
import json
import socket
import struct
import threading
import time

import numpy as np
import pytest
import zenoh

from link_emulator.emulator import EmulatorConfig, LinkEmulator, Role
from missions import builtin_mission, load_mission
from missions.schema import Latency, LatencyDirection
from uav_firmware_sim.dialect import MEC_COMPID, MEC_SYSID, mavlink_module

MAV = mavlink_module()
NO_LATENCY = Latency(uplink=LatencyDirection(fixed_s=0.0, jitter_s=0.0), downlink=LatencyDirection(fixed_s=0.0, jitter_s=0.0))


# -- helpers ------------------------------------------------------------------------------
def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def zenoh_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_tcp_port()}"


def udp_socket(timeout_s: float = 2.0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    s.bind(("127.0.0.1", 0))
    s.settimeout(timeout_s)
    return s


def heartbeat(sysid: int, seq: int = 0) -> bytes:
    mav = MAV.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return mav.heartbeat_encode(2, 3, 0, seq, 0).pack(mav)  # custom_mode carries a sequence number


def swarm_state(sysid: int, target: int, round_: int = 1) -> bytes:
    mav = MAV.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return mav.swarm_state_encode(target, 0, round_, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 0).pack(mav)


def command_to(sysid: int, seq: int = 0) -> bytes:
    mav = MAV.MAVLink(None, srcSystem=MEC_SYSID, srcComponent=MEC_COMPID)
    return mav.command_long_encode(sysid, 1, 400, 0, float(seq), 0, 0, 0, 0, 0, 0).pack(mav)


def parse(data: bytes):
    return MAV.MAVLink(None).parse_buffer(data)[0]


def drain(sock: socket.socket, quiet_s: float = 0.3, limit_s: float = 10.0, expect: int = 0) -> list[tuple[bytes, tuple, float]]:
    """Receive ``expect`` datagrams (within ``limit_s``), then more until ``quiet_s`` is silent."""
    out, end = [], time.monotonic() + limit_s
    while time.monotonic() < end:
        sock.settimeout(quiet_s if len(out) >= expect else max(0.01, end - time.monotonic()))
        try:
            data, addr = sock.recvfrom(65535)
        except socket.timeout:
            break
        out.append((data, addr, time.time()))
    return out


def wait_for(pred, timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


@contextlib.contextmanager
def running(n: int = 1, mission=None, per_maps=None, **kw):
    mec = udp_socket()
    kw.setdefault("latency", NO_LATENCY)
    cfg = EmulatorConfig(
        n_vehicles=n, vehicle_port_base=0, mec_port=mec.getsockname()[1], zenoh_listen=(zenoh_endpoint(),), **kw
    )
    em = LinkEmulator(cfg, mission, per_maps=per_maps).start()
    vehicles = {s: udp_socket() for s in cfg.sysids}
    try:
        yield em, mec, vehicles
    finally:
        em.stop()
        for s in [mec, *vehicles.values()]:
            s.close()


def send(em, vehicles, sysid: int, data: bytes) -> float:
    t = time.time()
    vehicles[sysid].sendto(data, ("127.0.0.1", em.vehicle_ports[sysid]))
    return t


def up_attempts(em) -> int:
    return em.stats()["totals"]["up"]["attempts"]


def zenoh_client(endpoint: str) -> zenoh.Session:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(cfg)


# -- drop statistics and determinism ---------------------------------------------------------
def _send_paced(em, vehicles, sysid, n, make=heartbeat, burst=50, pause_s=0.004):
    for i in range(n):
        send(em, vehicles, sysid, make(sysid, i))
        if i % burst == burst - 1:
            time.sleep(pause_s)


def test_constant_per_delivered_share_within_binomial_bound():
    n, per = 2000, 0.3
    with running(per_override=per, seed=3) as (em, mec, vehicles):
        _send_paced(em, vehicles, 1, n)
        assert wait_for(lambda: up_attempts(em) == n, 10.0), em.stats()["events"]
        got = drain(mec, expect=em.stats()["totals"]["up"]["delivered"])
        stats = em.stats()
    assert stats["events"]["vehicle_rx"] == n  # nothing lost before the fate draw
    sigma = np.sqrt(n * per * (1 - per))
    assert abs(len(got) - n * (1 - per)) <= 4 * sigma
    assert stats["totals"]["up"]["delivered"] == len(got)
    assert stats["vehicles"]["1"]["up"]["attempts"] == n
    assert stats["messages"]["up"]["HEARTBEAT"]["delivered"] == len(got)


def _delivered_seqs(seed: int, n: int = 300) -> list[int]:
    with running(per_override=0.5, seed=seed) as (em, mec, vehicles):
        _send_paced(em, vehicles, 1, n)
        assert wait_for(lambda: up_attempts(em) == n, 10.0)
        got = drain(mec, expect=em.stats()["totals"]["up"]["delivered"])
        return sorted(parse(d).custom_mode for d, _, _ in got)


def test_same_seed_same_drops_other_seed_other_drops():
    a, b, c = _delivered_seqs(7), _delivered_seqs(7), _delivered_seqs(8)
    assert a == b
    assert a != c


# -- latency and order ----------------------------------------------------------------------
def _one_way_delays(em, mec, vehicles, n=40, spacing_s=0.01):
    delays = []
    for i in range(n):
        t0 = send(em, vehicles, 1, heartbeat(1, i))
        mec.settimeout(1.0)
        mec.recvfrom(1000)
        delays.append(time.time() - t0)
        time.sleep(spacing_s)
    return np.array(delays)


def _down_delays(em, mec, vehicles, n=20):
    send(em, vehicles, 1, heartbeat(1))
    _, addr = mec.recvfrom(1000)
    vehicles[1].settimeout(1.0)
    delays = []
    for i in range(n):
        t0 = time.time()
        mec.sendto(command_to(1, i), addr)
        vehicles[1].recvfrom(1000)
        delays.append(time.time() - t0)
        time.sleep(0.01)
    return np.array(delays)


def test_fixed_latency_within_2ms_of_model():
    fixed = LatencyDirection(fixed_s=0.020, jitter_s=0.0)
    with running(per_override=0.0, latency=Latency(uplink=fixed, downlink=fixed)) as (em, mec, vehicles):
        up = _one_way_delays(em, mec, vehicles)
        down = _down_delays(em, mec, vehicles)
        modelled = em.stats()["latency"]
    for d in (up, down):
        assert d.min() >= 0.020 - 1e-4  # never early
        # Robust to a loaded shared host (other jobs starve threads for tens of ms at times):
        assert np.percentile(d, 25) <= 0.021 and np.median(d) <= 0.022
    for direction in ("up", "down"):
        assert modelled[direction]["mean_s"] == pytest.approx(0.020, abs=1e-6)  # epoch-time float rounding


def test_jittered_latency_inside_model_bounds():
    lat = LatencyDirection(fixed_s=0.010, jitter_s=0.020)
    with running(per_override=0.0, latency=Latency(uplink=lat, downlink=lat, reorder=True)) as (em, mec, vehicles):
        up = _one_way_delays(em, mec, vehicles, n=60)
        modelled = em.stats()["latency"]["up"]
    assert up.min() >= 0.010 - 1e-4
    assert np.median(up) <= 0.032
    assert up.max() - up.min() >= 0.010  # the jitter is really drawn
    assert 0.010 <= modelled["mean_s"] <= 0.030 and modelled["max_s"] <= 0.030
    assert modelled["mean_s"] == pytest.approx(0.020, abs=0.004)  # ~ fixed + jitter / 2, 60 draws


def _arrival_order(reorder: bool, n: int = 150) -> list[int]:
    lat = LatencyDirection(fixed_s=0.002, jitter_s=0.030)
    with running(per_override=0.0, latency=Latency(uplink=lat, downlink=lat, reorder=reorder)) as (em, mec, vehicles):
        for i in range(n):
            send(em, vehicles, 1, heartbeat(1, i))
            time.sleep(0.001)
        return [parse(d).custom_mode for d, _, _ in drain(mec, expect=n)]


def test_order_kept_unless_reorder():
    kept = _arrival_order(False)
    assert kept == list(range(150))
    shuffled = _arrival_order(True)
    assert sorted(shuffled) == list(range(150)) and shuffled != list(range(150))


# -- routing ------------------------------------------------------------------------------
def test_per_vehicle_routing_to_mec_and_back():
    with running(n=3, per_override=0.0) as (em, mec, vehicles):
        addr_of = {}
        for sysid in vehicles:
            send(em, vehicles, sysid, heartbeat(sysid))
            data, addr = mec.recvfrom(1000)
            addr_of[parse(data).get_srcSystem()] = addr
        assert len(set(addr_of.values())) == 3  # one distinct MEC-side address per vehicle
        assert {s: a[1] for s, a in addr_of.items()} == em.mec_side_ports
        for sysid, addr in addr_of.items():
            mec.sendto(command_to(sysid), addr)
        for sysid, sock in vehicles.items():
            got = drain(sock, quiet_s=0.2, expect=1)
            assert [parse(d).target_system for d, _, _ in got] == [sysid]
        down = em.stats()["vehicles"]
    assert all(down[str(s)]["down"]["delivered"] == 1 for s in vehicles)


def test_p2p_broadcast_and_unicast():
    with running(n=4, per_override=0.0) as (em, mec, vehicles):
        for sysid in vehicles:  # vehicles announce themselves (udpin-style address learning)
            send(em, vehicles, sysid, heartbeat(sysid))
        assert len(drain(mec, quiet_s=0.2, expect=4)) == 4
        send(em, vehicles, 1, swarm_state(1, target=0, round_=9))
        send(em, vehicles, 2, swarm_state(2, target=3, round_=5))
        expect = {1: 0, 2: 1, 3: 2, 4: 1}
        got = {s: [parse(d) for d, _, _ in drain(sock, quiet_s=0.2, expect=expect[s])] for s, sock in vehicles.items()}
        assert drain(mec, quiet_s=0.1) == []  # p2p frames do not reach the MEC
        stats = em.stats()
    assert [m.round for m in got[1]] == []
    assert [(m.get_srcSystem(), m.round) for m in got[2]] == [(1, 9)]
    assert sorted((m.get_srcSystem(), m.round) for m in got[3]) == [(1, 9), (2, 5)]
    assert [(m.get_srcSystem(), m.round) for m in got[4]] == [(1, 9)]
    assert stats["totals"]["peer"]["attempts"] == 4 and stats["totals"]["peer"]["delivered"] == 4
    assert stats["peer_legs"]["ul"]["attempts"] == 4 and stats["peer_legs"]["dl"]["attempts"] == 4
    assert stats["vehicles"]["3"]["peer_rx"]["delivered"] == 2


def test_split_roles_over_explicit_zenoh_endpoints():
    ep, mec = zenoh_endpoint(), udp_socket()
    common = dict(n_vehicles=1, vehicle_port_base=0, mec_port=mec.getsockname()[1], per_override=0.0, latency=NO_LATENCY)
    bs = LinkEmulator(EmulatorConfig(role=Role.BS_EDGE, zenoh_listen=(ep,), **common)).start()
    ve = LinkEmulator(EmulatorConfig(role=Role.VEHICLE_EDGE, zenoh_connect=(ep,), **common)).start()
    v = udp_socket()
    try:
        got = None
        for _ in range(50):  # until the two sessions have exchanged their subscriptions
            v.sendto(heartbeat(1), ("127.0.0.1", ve.vehicle_ports[1]))
            with contextlib.suppress(socket.timeout):
                mec.settimeout(0.1)
                got = mec.recvfrom(1000)
                break
        assert got is not None
        mec.sendto(command_to(1), got[1])
        v.settimeout(2.0)
        assert parse(v.recvfrom(1000)[0]).target_system == 1
    finally:
        ve.stop(), bs.stop(), v.close(), mec.close()


def test_both_edges_through_a_zenoh_router():
    ep, mec = zenoh_endpoint(), udp_socket()
    rcfg = zenoh.Config()
    rcfg.insert_json5("mode", '"router"')
    rcfg.insert_json5("listen/endpoints", json.dumps([ep]))
    rcfg.insert_json5("scouting/multicast/enabled", "false")
    router = zenoh.open(rcfg)  # stands in for zenohd
    cfg = EmulatorConfig(vehicle_port_base=0, mec_port=mec.getsockname()[1], per_override=0.0, latency=NO_LATENCY, zenoh_connect=(ep,))
    assert cfg.endpoints("bs") == ((), (ep,)) and cfg.endpoints("vehicle") == ((), (ep,))
    em = LinkEmulator(cfg).start()
    v = udp_socket()
    try:
        v.sendto(heartbeat(1, 5), ("127.0.0.1", em.vehicle_ports[1]))
        data, addr = mec.recvfrom(1000)
        assert parse(data).custom_mode == 5
        mec.sendto(command_to(1), addr)
        assert parse(v.recvfrom(1000)[0]).target_system == 1
    finally:
        em.stop(), v.close(), mec.close(), router.close()


# -- truth-driven PER ----------------------------------------------------------------------
def test_truth_cell_decides_per():
    mission = load_mission(builtin_mission("paper_plant"))
    per = np.zeros(mission.grid.shape)
    per[:, :100] = 1.0  # x < 100 m: no coverage
    maps = {"ul": per, "dl": per}
    with running(n=2, mission=mission, per_maps=maps, seed=1) as (em, mec, vehicles):
        ep = em.config.zenoh_listen[0]
        host = zenoh_client(ep)
        try:
            host.put("swarm/default/truth/1", json.dumps({"sysid": 1, "x_m": 50.5, "y_m": 300.5, "z_m": 10.0, "t_s": 0.0}))
            host.put("swarm/default/truth/2", json.dumps({"sysid": 2, "x_m": 300.5, "y_m": 300.5, "z_m": 10.0, "t_s": 0.0}))
            host.put("swarm/default/truth/2", b"{not json")
            host.put("swarm/default/truth/9", json.dumps({"sysid": 9, "x_m": 1, "y_m": 1, "z_m": 0, "t_s": 0}))
            assert wait_for(lambda: em.stats()["events"].get("truth_reports", 0) == 2)
        finally:
            host.close()
        stats = em.stats()
        assert stats["events"]["truth_rejected"] == 2
        assert stats["truth_cells"] == {"1": [50, 300], "2": [300, 300]}
        for i in range(100):
            send(em, vehicles, 1, heartbeat(1, i))
            send(em, vehicles, 2, heartbeat(2, i))
        assert wait_for(lambda: up_attempts(em) == 200)
        srcs = [parse(d).get_srcSystem() for d, _, _ in drain(mec, expect=100)]
        ports = em.mec_side_ports
        for i in range(50):  # downlink towards each vehicle
            mec.sendto(command_to(1, i), ("127.0.0.1", ports[1]))
            mec.sendto(command_to(2, i), ("127.0.0.1", ports[2]))
        assert wait_for(lambda: em.stats()["totals"]["down"]["attempts"] == 100)
        v2, v1 = drain(vehicles[2], quiet_s=0.2, expect=50), drain(vehicles[1], quiet_s=0.2)
        vstats = em.stats()["vehicles"]
    assert srcs.count(1) == 0 and srcs.count(2) == 100
    assert len(v1) == 0 and len(v2) == 50
    assert vstats["1"]["up"] == {**vstats["1"]["up"], "attempts": 100, "delivered": 0}
    assert vstats["2"]["down"]["delivered"] == 50


# -- robustness -----------------------------------------------------------------------------
def test_malformed_datagrams_counted_and_forwarded_not_crashing():
    with running(per_override=0.0) as (em, mec, vehicles):
        send(em, vehicles, 1, b"\x00garbage not mavlink")
        send(em, vehicles, 1, heartbeat(1)[:-4])  # truncated frame
        send(em, vehicles, 1, heartbeat(1, 42))
        got = [d for d, _, _ in drain(mec, expect=3)]
        stats = em.stats()
    assert stats["events"]["unparsed"] == 2
    assert stats["messages"]["up"]["UNPARSED"]["attempts"] == 2
    assert got[-1] == heartbeat(1, 42) and len(got) == 3  # transparent: the receiver's parser decides


def test_signed_frame_forwarded_byte_for_byte():
    mav = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.signing.secret_key = bytes(range(32))
    mav.signing.link_id, mav.signing.sign_outgoing, mav.signing.timestamp = 3, True, 123456
    frame = mav.swarm_state_encode(MEC_SYSID, MEC_COMPID, 4, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 0).pack(mav)
    assert len(frame) > 13 and frame[2] & 0x01  # really signed
    with running(per_override=0.0) as (em, mec, vehicles):
        send(em, vehicles, 1, frame)
        data, addr = mec.recvfrom(1000)
        mec.sendto(frame, addr)  # and the same bytes downlink
        back, _ = vehicles[1].recvfrom(1000)
        stats = em.stats()
    assert data == frame and back == frame
    assert stats["events"]["signed"] == 2


def test_stats_and_packets_published_on_zenoh():
    from link_emulator.emulator.packets import FIELDS, decode_columns, rows_of

    stats_records, batches = [], []
    lock = threading.Lock()

    def on_stats(sample):
        with lock:
            stats_records.append(json.loads(sample.payload.to_bytes()))

    def on_packet(sample):
        with lock:
            batches.append(decode_columns(sample.payload.to_bytes()))

    n_up = 300
    with running(n=2, per_override=0.3, stats_period_s=0.1, run_id="r7", packet_batch_s=0.02) as (em, mec, vehicles):
        sub_session = zenoh_client(em.config.zenoh_listen[0])
        subs = [sub_session.declare_subscriber("swarm/r7/link/packets", on_packet),
                sub_session.declare_subscriber("swarm/r7/link/stats", on_stats)]
        # declared in order on one session: once a stats record arrives, the emulator knows both
        # subscriptions (an event instead of a fixed 0.3 s)
        assert wait_for(lambda: stats_records, 5.0), "no link/stats record"
        _send_paced(em, vehicles, 1, n_up)
        send(em, vehicles, 2, b"not mavlink")
        got = drain(mec, expect=1)
        mec.sendto(command_to(2), ("127.0.0.1", em.mec_side_ports[2]))  # one downlink
        assert wait_for(lambda: em.stats()["totals"]["down"]["attempts"] == 1, 3.0)
        assert wait_for(lambda: any(r["totals"]["up"]["attempts"] == n_up + 1 for r in stats_records), 3.0)
    final = em.stop()
    assert wait_for(lambda: any(r.get("final") for r in stats_records), 2.0)
    for s in subs:
        s.undeclare()
    sub_session.close()
    # every attempt has exactly one row, in batches with contiguous sequence numbers
    assert [b["seq"] for b in batches] == list(range(len(batches))) and len(batches) > 1
    assert all(len(b[f]) == b["n"] for b in batches for f in FIELDS)
    rows = [r for b in batches for r in rows_of(b)]
    up = [r for r in rows if r["dir"] == "up"]
    assert len(up) == final["totals"]["up"]["attempts"] == n_up + 1
    assert sum(r["delivered"] for r in up) == final["totals"]["up"]["delivered"] == len(got)
    hb = [r for r in up if r["msg"] == "HEARTBEAT"]
    assert len(hb) == n_up and {r["sysid"] for r in hb} == {1} and all(r["bytes"] == len(heartbeat(1)) for r in hb)
    assert all((r["latency_s"] is None) != r["delivered"] for r in up) and {r["per"] for r in up} == {0.3}
    assert [r["msg"] for r in up if r["sysid"] == 2] == ["UNPARSED"]
    down = [r for r in rows if r["dir"] == "down"]
    assert len(down) == 1 and down[0]["msg"] == "COMMAND_LONG" and down[0]["sysid"] == 2 and down[0]["peer"] == MEC_SYSID
    assert stats_records[-1]["run"] == "r7"


def test_bad_config_is_a_value_error_with_all_problems():
    with pytest.raises(ValueError, match=r"^vehicles: .*greater than or equal to 1; speedup: .*greater than 0$"):
        EmulatorConfig(n_vehicles=0, speedup=0.0)  # every problem, on one line
    with pytest.raises(ValueError, match="run id 'a/b'.*zenoh_mode.*per: .*less than or equal to 1"):
        EmulatorConfig(run_id="a/b", zenoh_mode="x", per_override=2.0)
    with pytest.raises(ValueError, match="shard 3/2"):
        EmulatorConfig(n_vehicles=4, shard=(2, 2))
    with pytest.raises(ValueError, match="vehicles: Extra inputs are not permitted"):
        EmulatorConfig(vehicles=3)  # a misspelt field is an error, not ignored
    with pytest.raises(ValueError, match=r"245\.\.254 must lie in 1\.\.250"):
        EmulatorConfig(n_vehicles=10, sysid_base=245)  # past the vehicles' ceiling, into the MEC's id
    EmulatorConfig(n_vehicles=10, sysid_base=241)  # 241..250: the whole vehicle range is usable


def test_header_roundtrip_and_rejection():
    from link_emulator.emulator.config import pack_header, unpack_header

    assert unpack_header(pack_header("peer", 7, 1.5, 2.5)) == ("peer", 7, 1.5, 2.5)
    with pytest.raises(ValueError):
        unpack_header(b"\x09" + bytes(19))
    with pytest.raises(ValueError):
        unpack_header(struct.pack("<B", 1))


def test_scheduler_dense_releases_in_order_never_early_and_spin_capped():
    from link_emulator.emulator.latency import ReleaseScheduler

    sched = ReleaseScheduler(time.time, spin_s=0.0002, spin_budget=0.1)
    fired = []
    sched.start()
    t0 = time.time() + 0.05
    n = 3000  # one release every 100 us: the head is nearly always within the spin window
    for k in range(n):
        sched.schedule(t0 + k * 1e-4, lambda k=k: fired.append((k, time.time())))
    assert wait_for(lambda: len(fired) == n, 5.0)
    sched.stop()
    assert [k for k, _ in fired] == list(range(n))
    assert all(t >= t0 + k * 1e-4 for k, t in fired)  # never early
    assert sched.spin_skips > 0  # the budget cut spinning short
