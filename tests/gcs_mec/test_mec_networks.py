"""Several MAVLink networks (gcs_mec.mec.networks, link_emulator NetworkLayout): real UDP sockets,
pymavlink framing. Vehicle 251 is system 1 of network 1; the MEC's core sees only vehicle ids."""

from __future__ import annotations

import socket
import time

import pytest

from gcs_mec.mec import messages as m
from gcs_mec.mec.endpoint import MavEndpoint
from gcs_mec.mec.networks import NetworkEndpoints
from gcs_mec.swarm.orchestrator import host_slices
from link_emulator.emulator.config import FOREIGN_ID_BASE, EmulatorConfig, NetworkLayout
from uav_firmware_sim.dialect import MEC_COMPID, MEC_SYSID, mavlink_module

mav = mavlink_module()


def test_layout_maps_vehicles_to_networks_and_back():
    one = NetworkLayout(250)
    assert one.count == 1 and one.vehicle_id(0, 7) == 7 == one.wire_sysid(7) and one.vehicle_id(0, 253) == 253
    lay = NetworkLayout(1000)
    assert lay.count == 4 and lay.vehicles(3) == range(751, 1001)
    for vid in (1, 250, 251, 500, 751, 1000):
        net, wire = lay.network_of(vid), lay.wire_sysid(vid)
        assert 1 <= wire <= 250 and lay.vehicle_id(net, wire) == vid
    assert (lay.network_of(300), lay.wire_sysid(300)) == (1, 50)
    stranger = lay.vehicle_id(2, 252)  # not a swarm system: an id that cannot be another network's vehicle
    assert stranger >= FOREIGN_ID_BASE and (lay.network_of(stranger), lay.wire_sysid(stranger)) == (2, 252)
    with pytest.raises(ValueError):
        NetworkLayout(10, size=251)


def test_emulator_config_routes_each_vehicle_to_its_networks_mec():
    cfg = EmulatorConfig(n_vehicles=300, mec_port=5000, mec_network_ports=(5001,))
    assert (cfg.mec_port_of(250), cfg.mec_port_of(251)) == (5000, 5001)
    assert cfg.network_peers(260, MEC_SYSID, True) == []  # 254 is the MEC on every network, never a peer
    assert cfg.network_peers(260, 3, False) == [253] and cfg.network_peers(3, 5, False) == [5]
    assert sorted(cfg.network_peers(260, 0, True)) == [s for s in range(251, 301) if s != 260]
    with pytest.raises(ValueError, match="vehicle sysids 1..300 must lie in 1..250"):
        EmulatorConfig(n_vehicles=300)  # above 250 only with a network per 250
    with pytest.raises(ValueError, match="at most 500 vehicles"):
        EmulatorConfig(n_vehicles=501, mec_network_ports=(5001,))


def test_hosts_never_straddle_a_network():
    assert host_slices(200, 100) == [(0, 100, 1), (100, 100, 101)]  # one network: as before
    slices = host_slices(600, 100)
    assert sum(c for _, c, _ in slices) == 600 and len(slices) == 3 + 3 + 1
    for first, count, sysid in slices:
        assert first // 250 == (first + count - 1) // 250 and sysid == first % 250 + 1


def _recv(sock) -> object:
    sock.settimeout(5.0)
    data, _ = sock.recvfrom(4096)
    return mav.MAVLink(None).parse_buffer(data)[0]


def test_frames_cross_the_boundary_in_vehicle_ids():
    taps = []
    eps = NetworkEndpoints(NetworkLayout(300), lambda j, tap: MavEndpoint(("127.0.0.1", 0), tap=tap),
                           tap=lambda d, s, raw, t: taps.append((d, s)))
    vehicles = []
    try:
        assert len(set(eps.addresses)) == 2
        for j, wire in ((0, 1), (1, 1), (1, 50)):  # vehicles 1, 251 and 300: two share the wire sysid 1
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(("127.0.0.1", 0))
            packer = mav.MAVLink(None, srcSystem=wire, srcComponent=1)
            state = mav.MAVLink_swarm_state_message(MEC_SYSID, MEC_COMPID, 4, 10.5, 20.5, 33.0, 10.5, 20.5, 33.0, 0)
            sock.sendto(state.pack(packer), eps.addresses[j])
            vehicles.append(sock)
        got, deadline = [], time.monotonic() + 5.0
        while len(got) < 3 and time.monotonic() < deadline:
            got += eps.poll(0.05)
        assert sorted(m.from_mavlink(msg).sysid for msg, _ in got) == [1, 251, 300]
        assert sorted(s for _, s in taps) == [1, 251, 300]  # tlog/<vid>.tlog: one file per vehicle
        assert eps.rx_frames == [1, 2] and eps.stats.rx_by_type["SWARM_STATE"] == 3
        assert 251 in eps.addr_of and eps.addr_of[251] == vehicles[1].getsockname() and 2 not in eps.addr_of
        # out: to the vehicle's network, addressed to its wire sysid
        assert eps.send(251, m.to_gbest(251, 4, 1.0, 2.0, 3.0, 49.0, 7.0))
        reply = _recv(vehicles[1])
        assert reply.get_type() == "SWARM_GBEST" and reply.target_system == 1 and reply.get_srcSystem() == MEC_SYSID
        assert eps.send(1, m.to_gbest(1, 4, 1.0, 2.0, 3.0, 49.0, 7.0)) and _recv(vehicles[0]).target_system == 1
        assert eps.tx_frames == [1, 1] and eps.stats.tx_frames == 2
        assert not eps.send(299, m.to_heartbeat())  # never heard: unroutable, counted
        assert eps.stats.unroutable == 1
        summary = eps.networks_summary()
        assert [(n["vehicles"], n["systems_heard"]) for n in summary] == [(250, 1), (50, 2)]
    finally:
        eps.close()
        for s in vehicles:
            s.close()


@pytest.mark.parametrize("extra, problem", [
    (["--mode", "p2p"], "--mode p2p: peers reach each other only on one MAVLink network"),
    (["--listen", "udpin:127.0.0.1:14550"], "--listen: external vehicles join network 0"),
    (["--swarm", "1001"], "--swarm"),
])
def test_what_several_networks_cannot_do_is_a_usage_error(extra, problem):
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-m", "gcs_mec", "--swarm", "300", *extra, "--no-rerun"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and problem in p.stderr and "Traceback" not in p.stderr, p.stderr
