"""The MEC guides a standard-only vehicle (our SimVehicle, no swarm app) with common.xml.

Real UDP on 127.0.0.1, the MEC's real endpoint (gcs_mec.mec.endpoint), signed MAVLink 2
both ways (--require-signing semantics), the real OMPL detour planner.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from gcs_mec.external import ExternalFleet, GuidanceConfig
from gcs_mec.mec.endpoint import MavEndpoint
from missions import builtin_mission, load_mission
from uav_firmware_sim import signing as sg
from uav_firmware_sim.host import VehicleHost

KEY = sg.key_from_passphrase("external guidance test")
SYSID = 21


def run_until(endpoint, fleet, cond, timeout_s, on_reports=None):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        for msg, _addr in endpoint.poll(0.01):
            fleet.on_message(msg)
        reports = fleet.poll()
        if on_reports is not None and reports:
            on_reports(reports)
        if cond():
            return True
    return False


def free_cell_near(grid, center, r_cells):
    ang = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    for r in (r_cells, r_cells + 5, r_cells + 10):
        cells = (center + np.stack([r * np.cos(ang), r * np.sin(ang)], -1)).astype(np.int64)
        ok = np.flatnonzero(grid.is_free(cells))
        if ok.size:
            return cells[ok[0]]
    raise AssertionError("no free cell")


@pytest.fixture
def sitl():
    mission = load_mission(builtin_mission("paper_plant"))
    cfg = sg.SigningConfig(KEY, require=True)
    gate = sg.FrameGate(cfg, name="mec")
    endpoint = MavEndpoint(("127.0.0.1", 0), accept=lambda m, a: gate.accept(m).accepted)
    gate.attach(endpoint.packer)
    start = mission.grid.center_m(free_cell_near(mission.grid, mission.leak_cell, 30))
    host = VehicleHost(mission, 1, sysid_base=SYSID, connect=f"udpout:127.0.0.1:{endpoint.address[1]}",
                       speedup=10.0, seed=3, start_positions_m=np.array([start]), signing=cfg)
    host.start_thread()
    try:
        yield mission, endpoint, gate, host
    finally:
        host.close()
        endpoint.close()


def test_standard_vehicle_guided_detoured_and_paused_by_operator(sitl):
    from gcs_mec.planner import DetourPlanner

    mission, endpoint, gate, host = sitl
    vehicle = host.vehicles[0]
    planner = DetourPlanner(mission.grid, mission.config.planner, v_max_cells=mission.v_max_cells)
    leak = np.asarray(mission.leak_cell)
    # the swarm's twin (stand-in): gbest at the leak, so PSO pulls this agent there
    fleet = ExternalFleet(mission, endpoint.send, time.monotonic, GuidanceConfig(obstacle_twin=False),
                          planner=planner, gbest_source=lambda rep: (leak, 0.5, True))
    trace = []  # (observed cell, commanded target after that iteration)

    def observed(reports):
        for rep in reports:
            trace.append((mission.grid.cell_of(np.array([rep.x_m, rep.y_m])), fleet.agents[SYSID].target_cell.copy()))

    assert run_until(endpoint, fleet, lambda: len(trace) >= 6, 30.0, observed), fleet.statuses()
    agent = fleet.agents[SYSID]
    assert agent.phase == "guiding" and vehicle.armed and vehicle.airborne and vehicle.mode == "OFFBOARD"
    # every iteration starts where the previous one sent the vehicle
    for (_, target), (cell_next, _) in zip(trace, trace[1:]):
        assert np.abs(cell_next - target).max() <= 1, (cell_next, target)
    # the MEC's readings are the vehicle's LEAK_D (true distance +- noise)
    rep = fleet.reports[-1]
    true_d = np.hypot(rep.x_m - mission.grid.center_m(leak)[0], rep.y_m - mission.grid.center_m(leak)[1])
    assert abs(rep.distance_m - true_d) <= mission.config.sensor.distance_noise_m + mission.grid.resolution_m

    # a detour uploaded as an ordinary mission, flown in AUTO.MISSION, then back to guided
    assert agent.plan_detour(leak)
    seen_mission = []
    assert run_until(endpoint, fleet, lambda: (seen_mission.append(vehicle.mode == "MISSION") or False)
                     or (agent.detours_uploaded == 1 and agent.phase == "guiding"), 30.0), agent.status()
    assert any(seen_mission) and len(vehicle.missions.items) >= 1
    last = vehicle.missions.items[-1]
    assert (last.frame, last.command) == (6, 16)  # GLOBAL_RELATIVE_ALT_INT, NAV_WAYPOINT
    assert np.abs(vehicle.cell - mission.grid.cell_of(np.array(last.local_m[:2]))).max() <= 1

    # the operator takes over: the MEC stops commanding until it is handed back
    vehicle.set_mode("LOITER")
    assert run_until(endpoint, fleet, lambda: agent.phase == "paused", 10.0)
    sent = endpoint.stats.tx_by_type["SET_POSITION_TARGET_GLOBAL_INT"]
    run_until(endpoint, fleet, lambda: False, 0.6)
    assert endpoint.stats.tx_by_type["SET_POSITION_TARGET_GLOBAL_INT"] == sent
    vehicle.set_mode("OFFBOARD")
    assert run_until(endpoint, fleet, lambda: agent.phase == "guiding", 10.0)

    assert gate.summary()["accepted"] > 50 and gate.rejected_total() == 0
    # the vehicle's gate accepts every signed frame the MEC sent it (loopback: none lost), and
    # rejects none; a count, not a threshold, since how many setpoints go out depends on speed
    def mec_sent():
        return sum(endpoint.stats.tx_by_type.values())

    assert run_until(endpoint, fleet, lambda: host.gates[0].summary()["accepted"] >= mec_sent(), 5.0)
    assert mec_sent() > 10 and host.gates[0].summary()["accepted"] == mec_sent()
    assert host.gates[0].rejected_total() == 0


def test_shared_twin_never_wraps_a_vehicle_into_a_used_slot():
    """SharedTwin: the (n+1)-th vehicle is refused, not folded into slot 0 over the first one."""
    from gcs_mec.external.fleet import SharedTwin
    from gcs_mec.mec import messages as m

    grid = load_mission(builtin_mission("paper_plant")).grid
    twin = SharedTwin(max_agents=3)
    for sysid, d in ((1, 40.0), (2, 30.0), (3, 20.0)):
        twin.update(m.StateReport(sysid, 0, 100.5 + sysid, 100.5, d, 0.0, 0.0, d, 0), grid)
    before = twin.twin.pos.copy()
    cell, best_d, has = twin.update(m.StateReport(4, 0, 300.5, 300.5, 0.5, 0.0, 0.0, 0.5, 0), grid)
    assert twin.slots == {1: 0, 2: 1, 3: 2} and twin.refused == {4}
    assert np.array_equal(twin.twin.pos, before)  # slot 0 still holds vehicle 1
    assert has and best_d == 20.0 and tuple(cell) == tuple(grid.cell_of(np.array([103.5, 100.5])))
