"""Flood limits inside a real emulator (UDP sockets, Zenoh): vehicle ports and the MEC side."""

from __future__ import annotations

import time

from test_emulator import drain, heartbeat, parse, running, udp_socket, wait_for, command_to


def test_a_flooder_at_a_vehicle_port_is_limited_and_the_other_vehicle_loses_nothing():
    with running(n=2, per_override=0.0, rate_limit_hz=50.0, rate_burst=10.0) as (em, mec, vehicles):
        flooder = udp_socket()
        try:
            for i in range(500):  # far above 50/s at vehicle 1's port, from a foreign socket
                flooder.sendto(heartbeat(1, i), ("127.0.0.1", em.vehicle_ports[1]))
            for i in range(20):  # vehicle 2 at 33/s: under the limit
                vehicles[2].sendto(heartbeat(2, i), ("127.0.0.1", em.vehicle_ports[2]))
                time.sleep(0.03)
            assert wait_for(lambda: em.stats()["events"].get("vehicle_rx", 0) >= 20 + 10, 5.0)
            got = drain(mec, expect=30)
        finally:
            flooder.close()
        stats = em.stats()
    from_2 = [d for d, _, _ in got if parse(d).get_srcSystem() == 2]
    assert len(from_2) == 20  # nothing of the honest vehicle was dropped
    rl = stats["rate_limit"]["vehicle_edge"]
    assert rl["rate_limited_address"] >= 500 - 10 - 60 and rl["rate_limited_sysid"] == 0
    assert stats["events"]["rate_limited"] == rl["rate_limited_address"]
    assert len(rl["by_address"]) == 1 and stats["config"]["rate_limit"] == {"rate_hz": 50.0, "burst": 10.0}


def test_mec_side_flood_is_limited_per_sysid():
    with running(n=1, per_override=0.0, rate_limit_hz=50.0, rate_burst=10.0) as (em, mec, vehicles):
        vehicles[1].sendto(heartbeat(1), ("127.0.0.1", em.vehicle_ports[1]))  # the vehicle edge learns its address
        assert len(drain(mec, expect=1)) == 1
        for i in range(300):
            mec.sendto(command_to(1, i), ("127.0.0.1", em.mec_side_ports[1]))
        got = drain(vehicles[1], expect=10)
        stats = em.stats()
    rl = stats["rate_limit"]["mec_side"]
    assert 10 <= len(got) <= 10 + 50 * 1.0 + 5  # the burst and at most ~1 s at the rate
    assert rl["rate_limited_address"] + len(got) == 300


def test_the_mec_downlink_to_many_vehicles_is_limited_per_vehicle_not_per_mec_address():
    with running(n=4, per_override=0.0, rate_limit_hz=50.0, rate_burst=10.0) as (em, mec, vehicles):
        for s in vehicles:
            vehicles[s].sendto(heartbeat(s), ("127.0.0.1", em.vehicle_ports[s]))
        assert len(drain(mec, expect=4)) == 4
        for i in range(10):  # 40 datagrams from one MEC address, 10 (the burst) per vehicle
            for s in vehicles:
                mec.sendto(command_to(s, i), ("127.0.0.1", em.mec_side_ports[s]))
        got = {s: len(drain(v, expect=10)) for s, v in vehicles.items()}
        stats = em.stats()
    assert got == {1: 10, 2: 10, 3: 10, 4: 10} and stats["events"].get("rate_limited", 0) == 0
