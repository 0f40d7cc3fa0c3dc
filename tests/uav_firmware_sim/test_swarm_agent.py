"""SwarmAgent on real SimVehicles (VehicleHost, real UDP) against the real MEC Coordinator.

No emulator here: the vehicles talk straight to the MEC endpoint, so the rounds are
deterministic enough to check the protocol frame by frame.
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
from udp_helpers import until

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
    ep, host, agents, coord = _stack(mission, "dt1", 4)
    try:
        for k in range(8):
            coord.run_round(k)
        for s, a in agents.items():
            c = a.counters
            assert c["rounds"] >= 8
            # one upload per round until located, and a SWARM_GBEST for (nearly) every upload
            assert c["uploads"] + (8 if a.state.located else 0) >= 7 or a.state.located
            assert c["gbest_rx"] >= c["uploads"] - 1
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


def test_dt2_retries_when_the_first_upload_is_lost(mission):
    seen: dict[tuple[int, int], int] = {}

    def drop_first_upload_of_sysid_2(msg, addr):
        if msg.get_type() == "SWARM_STATE" and msg.get_srcSystem() == 2:
            key = (2, int(msg.round))
            seen[key] = seen.get(key, 0) + 1
            return seen[key] > 1  # the first frame of every round "is lost"
        return True

    # speedup 2: the MEC closes at 0.5 iteration, retries start at 0.55 -> 25 ms wall for the GBEST to arrive
    # (vehicles and MEC share one interpreter here: GIL switches alone can take 5-10 ms)
    ep, host, agents, coord = _stack(mission, "dt2", 3, accept=drop_first_upload_of_sysid_2, speedup=2.0)
    try:
        for k in range(6):
            coord.run_round(k)
        a2 = agents[2]
        if not a2.state.located:
            assert a2.counters.get("retries", 0) >= 4
            assert a2.counters.get("gbest_rx", 0) >= 3  # the retry got through and was answered
        # others need none; one stray retry is allowed when a starved CPU delays a GBEST past 0.55 iteration
        assert agents[1].counters.get("retries", 0) <= 1
        assert ep.stats.rejected_frames >= 4
    finally:
        host.close()
        ep.close()


@pytest.mark.parametrize("mode", ["dt1", "dt2"])
def test_mec_silent_dt1_goes_on_alone_dt2_holds_and_retries_then_both_resync(mission, mode):
    """The MEC stops (crash): nothing polled, nothing sent for ~15 rounds. dt1 agents keep running
    rounds alone and moving (local PSO with the cached gbest, then the random walk); dt2 agents hold
    once the outage is established and keep uploading with retries. The MEC's next round tick
    resynchronises both (docs/faults.md, "The MEC crashes")."""
    n = 4
    ep, host, agents, coord = _stack(mission, mode, n)
    try:
        for k in range(3):
            coord.run_round(k)
        before = {s: dict(a.counters) for s, a in agents.items()}
        rx_before = ep.stats.rx_frames

        def gained(s: int, key: str) -> int:
            return agents[s].counters.get(key, 0) - before[s].get(key, 0)

        def alone_long_enough() -> bool:  # >= 10 silent rounds for every free agent (an event, not 1.5 s)
            free = [s for s, a in agents.items() if not a.state.located]
            return bool(free) and all(
                gained(s, "lost_ticks") >= 10 and gained(s, "rounds") >= 10
                and (gained(s, "moves") >= 5 if mode == "dt1"
                     else agents[s].counters.get("outage_holds", 0) >= 5 and gained(s, "retries") >= (n - 2) * 5)
                for s in free)

        until(alone_long_enough, 10.0, 0.02)  # the MEC stays silent meanwhile (speed-up 10: ~1 s)
        free = [s for s, a in agents.items() if not a.state.located]
        assert free
        for s in free:
            c, b = agents[s].counters, before[s]
            assert c["lost_ticks"] - b["lost_ticks"] >= 10 and c["rounds"] - b["rounds"] >= 10
            moves = c["moves"] - b["moves"]
            if mode == "dt1":  # one decision per round, no downlink
                assert moves >= 5 and c.get("outage_holds", 0) == 0
            else:  # dt2: at most the first max_lost_ticks rounds move (every other one), then hold
                assert c["outage_holds"] >= 5 and moves <= 3
                assert c["retries"] - b["retries"] >= (n - 2) * 5
        assert ep.poll(0.2), "the agents keep uploading to the silent MEC"
        assert ep.stats.rx_frames > rx_before
        coord.run_round(coord.round + 1)  # the MEC is back: it skips to the current slot
        k_back = coord.round
        coord.run_round(k_back + 1)
        for s in free:
            a = agents[s]
            assert a.round >= k_back and a.counters["gbest_rx"] > before[s]["gbest_rx"]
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
