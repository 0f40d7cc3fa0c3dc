"""A MAVSDK 4.x autopilot-server process as an external autopilot against our MEC.

MAVSDK (PyPI ``mavsdk`` >= 4, ctypes over libcmavsdk, no mavsdk_server binary) plays the
vehicle with its *server* plugins: ActionServer (arm, takeoff, DO_SET_MODE in PX4
encoding), TelemetryServer (GLOBAL_POSITION_INT), MissionRawServer (mission upload,
MISSION_ITEM_REACHED) and MavlinkDirectServer (receives SET_POSITION_TARGET_GLOBAL_INT,
sends NAMED_VALUE_FLOAT LEAK_D). Run as a script, this file is that vehicle process.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

MAVSDK_SYSID = 31


# ----------------------------------------------------------------------------- the vehicle process
def vehicle_main(mec_port: int, mission_path: str, east_m: float, north_m: float, lifetime_s: float,
                 within_m: float | None = None) -> None:
    """A point-mass quadrotor whose MAVLink side is entirely MAVSDK's autopilot server.

    With ``within_m`` it prints a ``within`` event (distance, path flown, time) the first
    time it is that close to the leak."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action_server import action_server as acs
    from mavsdk.plugins.mavlink_direct_server import mavlink_direct_server as mds
    from mavsdk.plugins.mission_raw_server import mission_raw_server as mrs
    from mavsdk.plugins.telemetry_server import telemetry_server as ts

    from missions import geodesy, load_mission

    mission = load_mission(mission_path)
    origin = mission.config.geodetic_origin
    leak = np.asarray(mission.config.leak.position_m)
    cfg = Configuration.create_with_component_type(ComponentType.AUTOPILOT)
    cfg.system_id = MAVSDK_SYSID
    sdk = Mavsdk(cfg)
    sdk.add_any_connection(f"udpout://127.0.0.1:{mec_port}")
    comp = sdk.server_component()
    tel, act = ts.TelemetryServer(comp), acs.ActionServer(comp)
    mis, direct = mrs.MissionRawServer(comp), mds.MavlinkDirectServer(comp)
    act.set_armable(True, True)
    act.set_disarmable(True, True)
    act.set_allow_takeoff(True)
    act.set_allowable_flight_modes(acs.AllowableFlightModes(True, True, True))
    lock = threading.Lock()
    st = {"pos": np.array([east_m, north_m, 0.0]), "target": None, "mode": None, "armed": False,
          "items": [], "idx": 0}

    def emit(event, **kw):
        print(json.dumps({"event": event, **kw}), flush=True)

    def local(lat, lon):
        e, n, _ = geodesy.geodetic_to_local(origin, lat, lon, origin.alt_m)
        return float(e), float(n)

    def on_arm(result, arm, _ud):
        with lock:
            st["armed"] = bool(arm.arm)
        emit("armed", value=bool(arm.arm))

    def on_takeoff(result, ok, _ud):
        with lock:
            st["mode"], st["target"] = "TAKEOFF", st["pos"][:2].tolist() + [10.0]
        act.set_flight_mode(acs.FlightMode.TAKEOFF)
        emit("takeoff")

    def on_mode(result, mode, _ud):
        with lock:
            st["mode"] = mode.name
            if mode.name == "MISSION":
                st["idx"] = 0
        emit("mode", value=mode.name)

    def on_mission(result, plan, _ud):
        items = [(local(i.x / 1e7, i.y / 1e7), i.z, i.frame, i.command) for i in plan.mission_items]
        with lock:
            st["items"], st["idx"] = items, 0
        emit("mission", n=len(items), frames=sorted({i[2] for i in items}), commands=sorted({i[3] for i in items}))

    def on_setpoint(msg, _ud):
        f = json.loads(msg.fields_json)
        e, n = local(f["lat_int"] / 1e7, f["lon_int"] / 1e7)
        with lock:
            if st["mode"] == "OFFBOARD":
                st["target"] = [e, n, float(f["alt"])]

    act.subscribe_arm_disarm(on_arm)
    act.subscribe_takeoff(on_takeoff)
    act.subscribe_flight_mode_change(on_mode)
    mis.subscribe_incoming_mission(on_mission)
    direct.subscribe_message("SET_POSITION_TARGET_GLOBAL_INT", on_setpoint)
    emit("ready")
    dt, speed = 0.05, 40.0  # m/s: a fast point mass keeps the test short
    t0 = time.monotonic()
    t_end = t0 + lifetime_s
    next_leak = 0.0
    path_m, within_sent = 0.0, within_m is None
    while time.monotonic() < t_end:
        with lock:
            if st["mode"] == "MISSION" and st["idx"] < len(st["items"]):
                (e, n), z = st["items"][st["idx"]][:2]
                st["target"] = [e, n, z]
            tgt = st["target"]
            if st["armed"] and tgt is not None:
                step = np.asarray(tgt) - st["pos"]
                dist = float(np.linalg.norm(step))
                st["pos"] = st["pos"] + (step if dist <= speed * dt else step * speed * dt / dist)
                path_m += float(np.hypot(*(step[:2] if dist <= speed * dt else step[:2] * speed * dt / dist)))
                if dist < 0.05:
                    if st["mode"] == "TAKEOFF":
                        st["mode"] = "HOLD"
                        act.set_flight_mode(acs.FlightMode.HOLD)
                    elif st["mode"] == "MISSION" and st["idx"] < len(st["items"]):
                        st["idx"] += 1
                        mis.set_current_item_complete()
                        emit("reached", seq=st["idx"] - 1)
            pos = st["pos"].copy()
        lat, lon, alt = geodesy.local_to_geodetic(origin, pos[0], pos[1], pos[2])
        tel.publish_position(ts.Position(float(lat), float(lon), float(alt), float(pos[2])), ts.VelocityNed(0, 0, 0),
                             ts.Heading(0.0))
        now = time.monotonic()
        if now >= next_leak:
            next_leak = now + 0.1
            d = float(np.hypot(*(pos[:2] - leak)))
            if not within_sent and d <= within_m:
                within_sent = True
                emit("within", d=d, path_m=path_m, t_s=now - t0)
            direct.send_message(mds.MavlinkMessage("NAMED_VALUE_FLOAT", MAVSDK_SYSID, 1, 0, 0, json.dumps(
                {"time_boot_ms": int(now * 1000) & 0xFFFFFFFF, "name": "LEAK_D", "value": d})))
        time.sleep(dt)
    emit("exit")
    sdk.destroy()


# ----------------------------------------------------------------------------- the test
def _events(proc, sink):
    for line in proc.stdout:
        line = line.strip()
        if line.startswith("{"):
            sink.append(json.loads(line))


def test_mavsdk_autopilot_server_guided_by_mec(tmp_path):
    pytest.importorskip("mavsdk.plugins.mission_raw_server")
    from gcs_mec.external import ExternalFleet, GuidanceConfig
    from gcs_mec.mec.endpoint import MavEndpoint
    from gcs_mec.planner import DetourPlanner
    from missions import builtin_mission, load_mission
    from uav_firmware_sim.dialect import mavlink_module

    mav = mavlink_module()
    mission = load_mission(builtin_mission("paper_plant"))
    leak = np.asarray(mission.leak_cell)
    start = mission.grid.center_m(leak + np.array([-20, 25]))
    assert mission.grid.is_free(mission.grid.cell_of(start))
    endpoint = MavEndpoint(("127.0.0.1", 0))
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, __file__, str(endpoint.address[1]), str(mission.path),
                             str(start[0]), str(start[1]), "40"], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True, env=env)
    events: list[dict] = []
    threading.Thread(target=_events, args=(proc, events), daemon=True).start()
    planner = DetourPlanner(mission.grid, mission.config.planner, v_max_cells=mission.v_max_cells)
    fleet = ExternalFleet(mission, endpoint.send, time.monotonic, GuidanceConfig(obstacle_twin=False),
                          planner=planner, gbest_source=lambda rep: (leak, 0.5, True))

    def run_until(cond, timeout_s):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and proc.poll() is None:
            for msg, _ in endpoint.poll(0.01):
                fleet.on_message(msg)
            fleet.poll()
            if cond():
                return True
        return False

    try:
        assert run_until(lambda: MAVSDK_SYSID in fleet.agents and fleet.agents[MAVSDK_SYSID].round >= 4, 30.0), \
            (fleet.statuses(), events)
        agent = fleet.agents[MAVSDK_SYSID]
        assert agent.autopilot == 0  # MAV_AUTOPILOT_GENERIC, PX4-encoded modes
        assert {"armed", "takeoff"} <= {e["event"] for e in events}
        assert {"event": "mode", "value": "OFFBOARD"} in events
        d = [r.distance_m for r in fleet.reports]
        start_d = float(np.hypot(*(start - np.asarray(mission.config.leak.position_m))))
        assert abs(d[0] - start_d) < 2.0  # the MEC reads the vehicle's LEAK_D
        # a detour mission toward the leak: accepted (MISSION_ACK), flown, guided again
        assert agent.plan_detour(leak)
        assert run_until(lambda: agent.detours_uploaded == 1 and agent.phase == "guiding", 30.0), \
            (agent.status(), events)
        mission_ev = [e for e in events if e["event"] == "mission"]
        assert mission_ev and mission_ev[-1]["frames"] == [mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT] \
            and mission_ev[-1]["commands"] == [mav.MAV_CMD_NAV_WAYPOINT]
        assert {"event": "mode", "value": "MISSION"} in events
        assert sum(e["event"] == "reached" for e in events) == mission_ev[-1]["n"]
        assert {"event": "mode", "value": "OFFBOARD"} in events[events.index(mission_ev[-1]):]
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
        endpoint.close()


if __name__ == "__main__":
    vehicle_main(int(sys.argv[1]), sys.argv[2], float(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5]),
                 float(sys.argv[6]) if len(sys.argv) > 6 else None)
