"""Batched bs-edge decisions equal per-datagram ones; shards of one run share the Zenoh keys."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from link_emulator.emulator import EmulatorConfig, LinkEmulator
from link_emulator.emulator.config import shard_sysids
from link_emulator.emulator.decide import BatchDecider
from link_emulator.emulator.fate import FateModel, TruthTable
from link_emulator.emulator.frames import FrameInfo
from missions.grid import OccupancyGrid
from link_emulator.emulator.latency import draw_latency_s, release_time_s, release_times_s
from missions.schema import Latency, LatencyDirection

from test_emulator import NO_LATENCY, command_to, drain, heartbeat, swarm_state, udp_socket, wait_for, zenoh_client, zenoh_endpoint

LAT = Latency(uplink=LatencyDirection(fixed_s=0.005, jitter_s=0.002),
              downlink=LatencyDirection(fixed_s=0.003, jitter_s=0.004))


def _random_txs(rng: np.random.Generator, n: int, sysids=(1, 2, 3)) -> list[tuple]:
    info = FrameInfo("HEARTBEAT", 0, 1, None, 1)
    txs, t = [], 1000.0
    for _ in range(n):
        t += float(rng.exponential(0.0005))
        direction = str(rng.choice(["up", "down", "peer"]))
        sender = int(rng.choice(sysids))
        peer = int(rng.choice([s for s in sysids if s != sender])) if direction == "peer" else 250
        txs.append((direction, sender, peer, info, b"x", t))
    return txs


def _reference(fate: FateModel, txs, latency: Latency, reorder: bool) -> tuple[list, list]:
    """The per-datagram decisions (one draw per call), as the edges made them before batching."""
    prev: dict = {}
    oks, rels = [], []
    for direction, sysid, peer, _, _, t_in in txs:
        if direction == "peer":
            ok = fate.draw(sysid, "peer_ul", fate.per(sysid, "ul")) & fate.draw(peer, "peer_dl", fate.per(peer, "dl"))
            legs, stream, key = (latency.uplink, latency.downlink), "lat_peer", ("peer", sysid, peer)
        else:
            fs, pd, stream = {"up": ("up", "ul", "lat_up"), "down": ("down", "dl", "lat_down")}[direction]
            ok = fate.draw(sysid, fs, fate.per(sysid, pd))
            legs, key = ((latency.uplink,) if direction == "up" else (latency.downlink,)), (direction, sysid)
        delay = 0.0
        for leg in legs:
            delay += float(draw_latency_s(leg.fixed_s, leg.jitter_s, fate.rngs[sysid][stream]))
        p = prev.get(key, -math.inf)
        t = float(release_time_s(t_in, delay, p, reorder))
        if ok:
            prev[key] = max(p, t)
        oks.append(bool(ok))
        rels.append(t)
    return oks, rels


@pytest.mark.parametrize("reorder", [False, True])
def test_batches_decide_exactly_as_one_datagram_at_a_time(reorder):
    latency = LAT.model_copy(update={"reorder": reorder})
    txs = _random_txs(np.random.default_rng(5), 900)

    def fate() -> FateModel:
        return FateModel((1, 2, 3), 11, truth=None, per_maps=None, base_station_cell=None, per_override=0.4)

    want_ok, want_t = _reference(fate(), txs, latency, reorder)
    decider = BatchDecider(fate(), latency)
    got_ok, got_t = [], []
    i = 0
    for size in [1, 7, 300, 2, 90, 500]:  # batch boundaries must not matter
        ok, t, per, _ = decider.decide(txs[i : i + size])
        got_ok += ok
        got_t += t
        i += size
    assert i == len(txs)
    assert got_ok == want_ok and 0.2 < np.mean(got_ok) < 0.6
    assert got_t == want_t  # bit for bit
    if not reorder:  # order kept per stream among the delivered
        for key in (("up", 1, 250), ("down", 2, 250), ("peer", 1, 3)):
            rel = [t for tx, t, ok in zip(txs, got_t, got_ok) if ok and tx[:3] == key]
            assert len(rel) > 10 and rel == sorted(rel)


def test_a_batch_of_per_lookups_equals_one_lookup_each():
    """``FateModel.pers`` (the misses in one ``per_at``) gives ``per``'s values: on the map, off
    it (PER 1), a vehicle without truth (the base station's cell), an unchanged cell (cached)."""
    rng = np.random.default_rng(2)
    maps = {"ul": rng.uniform(0.0, 1.0, (20, 30)), "dl": rng.uniform(0.0, 1.0, (20, 30))}
    truth = TruthTable(OccupancyGrid(np.zeros((20, 30), dtype=bool), 10.0, (0.0, 0.0)))

    def fate() -> FateModel:
        return FateModel(range(1, 9), 1, truth=truth, per_maps=maps, base_station_cell=np.array([3, 4]))

    batch, one = fate(), fate()
    pairs = {(s, d): None for s in range(1, 9) for d in ("ul", "dl")}
    for step in range(4):
        for s in range(1, 8):  # vehicle 8: no truth record
            x, y = (-25.0, 50.0) if s == 7 else (10.0 * s + step * 0.5, 20.0 * s + step * (2.0 if s < 4 else 7.0))  # 4-6 change cells  # 7: off the map
            cell = truth.cell(s)
            truth.update(s, x, y)
            if step and s == 1:
                assert truth.cell(s) is cell  # the same cell: the same array (the cache holds)
        got = batch.pers(pairs)
        assert got == {k: one.per(*k) for k in pairs}
        assert got[(7, "ul")] == 1.0 and got[(8, "dl")] == float(maps["dl"][4, 3])


def test_release_times_lost_packets_hold_nobody_up():
    t, prev = release_times_s([0.0, 1.0, 2.0, 3.0], [5.0, 1.0, 0.5, 0.1], 0.0, False, [False, True, True, True])
    assert t.tolist() == [5.0, 2.0, 2.5, 3.1] and prev == 3.1
    t, prev = release_times_s([0.0], [1.0], 7.0, False, [False])
    assert t.tolist() == [7.0] and prev == 7.0


def test_shard_slices_cover_the_run_once():
    sysids = tuple(range(1, 201))
    for count in (1, 2, 3, 7):
        parts = [shard_sysids(sysids, i, count) for i in range(count)]
        assert sum(parts, ()) == sysids and max(map(len, parts)) - min(map(len, parts)) <= 1


def test_two_shards_one_run_p2p_crosses_shards():
    """Two emulator processes' worth (in-process here) serve vehicles 1-2 and 3-4 of one run."""
    ep, mec = zenoh_endpoint(), udp_socket()
    common = dict(n_vehicles=4, vehicle_port_base=0, mec_port=mec.getsockname()[1], per_override=0.0, latency=NO_LATENCY)
    a = LinkEmulator(EmulatorConfig(shard=(0, 2), zenoh_listen=(ep,), **common)).start()
    b = LinkEmulator(EmulatorConfig(shard=(1, 2), zenoh_connect=(ep,), **common)).start()
    vehicles = {s: udp_socket() for s in range(1, 5)}
    port = {**a.vehicle_ports, **b.vehicle_ports}
    try:
        assert sorted(a.vehicle_ports) == [1, 2] and sorted(b.vehicle_ports) == [3, 4]
        for s, sock in vehicles.items():  # every vehicle announces itself, through its own shard
            sock.sendto(heartbeat(s), ("127.0.0.1", port[s]))
        assert len(drain(mec, quiet_s=0.2, expect=4)) == 4
        deadline = time.monotonic() + 5.0
        got4: list = []
        while not got4 and time.monotonic() < deadline:  # until shard b's subscriptions reached shard a
            vehicles[1].sendto(swarm_state(1, target=4, round_=3), ("127.0.0.1", port[1]))
            got4 = drain(vehicles[4], quiet_s=0.1)
        assert got4, "a unicast from shard 1 never reached vehicle 4 on shard 2"
        vehicles[3].sendto(swarm_state(3, target=0, round_=8), ("127.0.0.1", port[3]))  # broadcast from shard 2
        got = {s: drain(vehicles[s], quiet_s=0.2, expect=1) for s in (1, 2, 4)}
        assert all(len(v) == 1 for v in got.values()), {s: len(v) for s, v in got.items()}
        assert wait_for(lambda: b.stats()["totals"]["peer"]["attempts"] == 3)
        sa, sb = a.stats(), b.stats()
    finally:
        b.stop(), a.stop()
        for s in [mec, *vehicles.values()]:
            s.close()
    assert set(sa["vehicles"]) >= {"1", "2"} and not {"3", "4"} & {k for k, v in sa["vehicles"].items() if "up" in v}
    assert sb["vehicles"]["3"]["up"]["attempts"] == 1 and sb["totals"]["up"]["attempts"] == 2
    assert sb["events"].get("unknown_sysid", 0) == 0 and sa["events"].get("unknown_sysid", 0) == 0


def test_stats_of_a_batch_equal_row_by_row_stats():
    from link_emulator.emulator.stats import LinkStats

    rng = np.random.default_rng(2)
    rows = []
    for _ in range(500):
        direction = str(rng.choice(["up", "down", "peer"]))
        ok = bool(rng.random() < 0.7)
        rows.append((direction, int(rng.integers(1, 4)), str(rng.choice(["HEARTBEAT", "UNPARSED"])), ok,
                     int(rng.integers(10, 60)), float(rng.random()) if ok else None,
                     int(rng.integers(1, 4)) if direction == "peer" else 250))
    one, many = LinkStats("r", "bs-edge", clock=lambda: 0.0), LinkStats("r", "bs-edge", clock=lambda: 0.0)
    for r in rows:
        one.record(*r)
    many.record_many(rows[:123])
    many.record_many(rows[123:])
    a, b = one.snapshot(), many.snapshot()
    assert a["totals"] == b["totals"] and a["vehicles"] == b["vehicles"] and a["messages"] == b["messages"]
    for d in ("up", "down", "peer"):
        assert a["latency"][d]["n"] == b["latency"][d]["n"] and a["latency"][d]["max_s"] == b["latency"][d]["max_s"]
        assert a["latency"][d]["mean_s"] == pytest.approx(b["latency"][d]["mean_s"], rel=1e-12)


def test_gather_window_is_at_most_half_the_smallest_modelled_delay():
    from link_emulator.emulator.config import gather_window_s

    lat = Latency(uplink=LatencyDirection(fixed_s=0.005, jitter_s=0.002), downlink=LatencyDirection(fixed_s=0.008))
    assert gather_window_s(EmulatorConfig(), lat) == 0.001  # the default, well inside the 5 ms
    assert gather_window_s(EmulatorConfig(speedup=10.0), lat) == pytest.approx(0.00025)  # 0.5 ms modelled
    assert gather_window_s(EmulatorConfig(latency_enabled=False), lat) == 0.0
    assert gather_window_s(EmulatorConfig(batch_window_s=0.0), lat) == 0.0
    assert gather_window_s(EmulatorConfig(), NO_LATENCY) == 0.0


def test_a_burst_is_gathered_into_few_batches_and_released_on_time():
    """600 datagrams in a burst: the decider takes them in a few gathered batches (not one
    each), every one is carried, none leaves before its modelled 10 ms."""
    fixed = LatencyDirection(fixed_s=0.010, jitter_s=0.0)
    mec = udp_socket()
    cfg = EmulatorConfig(n_vehicles=2, vehicle_port_base=0, mec_port=mec.getsockname()[1], per_override=0.0,
                         zenoh_listen=(zenoh_endpoint(),), latency=Latency(uplink=fixed, downlink=fixed))
    em = LinkEmulator(cfg).start()
    vehicle = udp_socket()
    try:
        sent = {}
        for i in range(600):
            data = heartbeat(1 + i % 2, i)
            sent[data] = time.time()
            vehicle.sendto(data, ("127.0.0.1", em.vehicle_ports[1 + i % 2]))
        got = drain(mec, quiet_s=0.3, expect=600)
        batches = em.bs_edge.batches
    finally:
        em.stop()
        mec.close(), vehicle.close()
    assert len(got) == 600
    assert batches < 200, batches  # one per datagram before the gather window
    assert all(t_rx - sent[data] >= 0.010 - 2e-4 for data, _, t_rx in got)  # never early


def test_one_session_hands_over_directly_and_other_sessions_still_see_the_keys():
    """Role both on one session: the edges pass datagrams by direct calls, yet a client on the
    endpoint still gets every link/up and link/down sample, each once."""
    ep, mec = zenoh_endpoint(), udp_socket()
    cfg = EmulatorConfig(n_vehicles=2, vehicle_port_base=0, mec_port=mec.getsockname()[1], per_override=0.0,
                         zenoh_listen=(ep,), latency=NO_LATENCY, run_id="direct")
    em = LinkEmulator(cfg).start()
    seen: list[str] = []
    client = zenoh_client(ep)
    subs = [client.declare_subscriber(f"swarm/direct/link/{d}/*", lambda s: seen.append(str(s.key_expr))) for d in ("up", "down")]
    vehicle = udp_socket()
    try:
        assert em.vehicle_edge.local_up is not None and em.vehicle_edge.bus is em.bs_edge.bus
        deadline = time.monotonic() + 5.0
        while not seen and time.monotonic() < deadline:  # until the client's subscription reached the session
            vehicle.sendto(heartbeat(1), ("127.0.0.1", em.vehicle_ports[1]))
            time.sleep(0.05)
        got = drain(mec, quiet_s=0.2)
        assert got, "nothing reached the MEC"
        n_up = sum(k.endswith("link/up/1") for k in seen)
        mec.sendto(command_to(1, 0), got[0][1])
        assert drain(vehicle, quiet_s=0.2, expect=1)
        assert wait_for(lambda: any(k.endswith("link/down/1") for k in seen))
        sent_up = em.stats()["events"]["vehicle_rx"]
    finally:
        for sub in subs:
            sub.undeclare()
        client.close()
        em.stop()
        mec.close(), vehicle.close()
    assert n_up <= sent_up and len(got) == sent_up  # the bs edge got each datagram once (no Zenoh echo)
    assert sum(k.endswith("link/down/1") for k in seen) == 1


def test_remote_only_puts_go_out_only_while_another_session_subscribes():
    """``ZenohBus.publish(remote_only=True)`` skips the put while no other session subscribes
    (the matching listener; ``remote_wanted``), and a client that subscribes gets the samples from then on."""
    from link_emulator.emulator.zenoh_io import ZenohBus

    ep = zenoh_endpoint()
    bus = ZenohBus(listen=(ep,))
    key = "swarm/remote/link/up/1"
    got: list[bytes] = []
    try:
        bus.publish(key, b"nobody", remote_only=True)
        assert not bus.remote_wanted(key)
        bus.subscribe("swarm/remote/link/up/*", lambda k, p, a: got.append(p))  # this session's own: not remote
        bus.publish(key, b"local", remote_only=True)
        assert not bus.remote_wanted(key) and not got
        client = zenoh_client(ep)
        seen: list[bytes] = []
        sub = client.declare_subscriber("swarm/remote/link/up/*", lambda s: seen.append(s.payload.to_bytes()))
        assert wait_for(lambda: bus.remote_wanted(key))
        bus.publish(key, b"remote", remote_only=True)
        assert wait_for(lambda: seen == [b"remote"]) and not got
        sub.undeclare()
        assert wait_for(lambda: not bus.remote_wanted(key))
        client.close()
    finally:
        bus.close()
