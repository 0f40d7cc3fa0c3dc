"""SwarmAgent on real SimVehicles (VehicleHost, real UDP) against the real MEC Coordinator.

No emulator here: the vehicles talk straight to the MEC endpoint, so the rounds are
deterministic enough to check the protocol frame by frame. The agent's rules themselves (dt2
retries, the MEC gone, traps, detours, p2p, lockstep control) are checked without sockets on
its sans-IO core (test_agent_core.py); the retries over real I/O in tests/gcs_mec/test_sitl_lockstep.py.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from gcs_mec.mec.coordinator import Coordinator, CoordinatorConfig, MecClock
from gcs_mec.mec.endpoint import MavEndpoint
from missions import load_mission
from uav_firmware_sim.host import VehicleHost
from uav_firmware_sim.swarm_agent import SwarmAgent
from mission_helpers import write_easy_mission

@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    return load_mission(write_easy_mission(tmp_path_factory.mktemp("agent_mission")))


class _Truth:
    """Evaluator stand-in: ground truth straight from the in-process vehicles."""

    def __init__(self, host):
        self.host = host
        self.truth = {}

    def truth_snapshot(self):
        return {v.sysid: {"x_m": v.position_m[0], "y_m": v.position_m[1]} for v in self.host.vehicles}

    def drain_packets(self):
        return []

    def drain_packet_columns(self):
        return []


def _stack(mission, mode, n, accept=None, speedup=10.0):
    ep = MavEndpoint(("127.0.0.1", 0), accept=accept)
    agents = {}

    def factory(v):
        agents[v.sysid] = SwarmAgent(v, mode, n, 1)
        return agents[v.sysid]

    host = VehicleHost(mission, n, 1, f"udpout:127.0.0.1:{ep.address[1]}", 0, speedup=speedup, seed=5, tick_hz=200,
                       app_factory=factory)
    host.start_thread()
    cfg = CoordinatorConfig(mode=mode, sysids=tuple(range(1, n + 1)), iteration_s=1.0, max_iterations=50,
                            threshold=0.9, radius_m=10.0, altitude_m=10.0)
    coord = Coordinator(mission, cfg, ep, MecClock(speedup), bus=_Truth(host))
    assert coord.wait_ready(threading.Event())
    return ep, host, agents, coord


def test_dt1_rounds_upload_downlink_and_fly_the_brain(mission):
    # speed-up 5: a round tick may come 100 ms (wall) late before the agent starts the round alone
    ep, host, agents, coord = _stack(mission, "dt1", 4, speedup=5.0)
    try:
        ran = 0
        while coord.round < 7:  # a starved MEC skips to the current slot (the agents run those rounds alone)
            coord.run_round(coord.round + 1)
            ran += 1
        for s, a in agents.items():
            c = a.counters
            assert c["rounds"] >= ran and a.round >= coord.round
            # one upload per round until located, and a SWARM_GBEST for (nearly) every upload but those of
            # rounds the agent had to start alone (their tick late: the MEC may have closed or skipped them)
            assert c["uploads"] + (8 if a.state.located else 0) >= ran - 1 or a.state.located
            assert c["gbest_rx"] >= c["uploads"] - 1 - c["lost_ticks"]
            v = host.vehicles[s - 1]
            assert v.mode in ("OFFBOARD", "MISSION", "LOITER")
            if v.mode == "OFFBOARD":  # GUIDED target = the brain's cell centre
                assert np.allclose(v.target3_m[:2], mission.grid.center_m(a.state.pos))
        # every agent that got a downlink caches the MEC's best-so-far gbest
        for a in agents.values():
            if a.counters["gbest_rx"]:
                assert np.array_equal(a.state.gbest, coord.gbest_cell) or a.state.located
        assert ep.stats.rx_by_type["SWARM_STATE"] >= 8
    finally:
        host.close()
        ep.close()


def test_make_app_reads_its_configuration_from_the_environment(mission, monkeypatch):
    from uav_firmware_sim import swarm_agent

    monkeypatch.setenv("SWARM_DT_MODE", "rw2")
    monkeypatch.setenv("SWARM_DT_AGENTS", "7")
    monkeypatch.setenv("SWARM_DT_SYSID_BASE", "3")
    ep = MavEndpoint(("127.0.0.1", 0))
    host = VehicleHost(mission, 1, 3, f"udpout:127.0.0.1:{ep.address[1]}", 0, app_factory=swarm_agent.make_app)
    try:
        app = host.vehicles[0].app
        assert app.mode.name == "rw2" and app.n == 7 and app.sysid_base == 3 and app.max_retries == 5
    finally:
        host.close()
        ep.close()


def test_brain_flags_configure_the_agent_over_the_environment(mission, monkeypatch):
    """``--brain --brain-mode --swarm-agents --swarm-sysid-base --lockstep`` bind the agent's
    configuration; the flags win over ``SWARM_DT_*``, which they default to."""
    from uav_firmware_sim import cli

    monkeypatch.setenv("SWARM_DT_MODE", "rw2")
    monkeypatch.setenv("SWARM_DT_AGENTS", "7")
    args = cli.build_parser().parse_args(["--mission", "m", "--connect", "udpout:127.0.0.1:1", "--count", "2",
                                          "--brain", "--brain-mode", "dt2", "--swarm-sysid-base", "3", "--lockstep"])
    factory = cli._brain_factory(args)
    ep = MavEndpoint(("127.0.0.1", 0))
    host = VehicleHost(mission, 1, 3, f"udpout:127.0.0.1:{ep.address[1]}", 0, app_factory=factory)
    try:
        app = host.vehicles[0].app
        assert (app.mode.name, app.n, app.sysid_base, app.core.cfg.lockstep) == ("dt2", 7, 3, True)
    finally:
        host.close()
        ep.close()
