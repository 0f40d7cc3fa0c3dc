"""SimVehicle over real UDP with a pymavlink ground station (heartbeat, commands, mission, params)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from udp_helpers import until
from vehicle_ground_helpers import Ground, mav, upload, waypoint

from missions import builtin_mission, load_mission
from missions.geodesy import local_to_geodetic
from uav_firmware_sim.host import VehicleHost

pytestmark = pytest.mark.timeout(30)
SPEEDUP = 20.0


@pytest.fixture(scope="module")
def mission():
    return load_mission(builtin_mission("paper_plant"))


@pytest.fixture
def sim(mission):
    g = Ground()
    host = VehicleHost(mission, 2, sysid_base=7, connect=g.url, connect_port_step=0, speedup=SPEEDUP, seed=3)
    host.start_thread()
    assert g.recv("HEARTBEAT", 3, 7) is not None
    yield g, host
    host.close()
    g.close()


def _local(g: Ground, sysid: int):
    m = g.recv("LOCAL_POSITION_NED", 2, sysid)
    return np.array([m.y, m.x, -m.z])  # ENU


def _airborne(g: Ground, sysid: int, alt_m: float = 10.0):
    assert g.command(sysid, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED
    assert g.command(sysid, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, alt_m).result == 0
    assert g.recv("GLOBAL_POSITION_INT", 4, sysid, lambda m: abs(m.relative_alt - alt_m * 1000) < 50)


def test_heartbeat_identity(sim):
    g, host = sim
    seen = {}
    deadline = time.monotonic() + 3
    while len(seen) < 2 and time.monotonic() < deadline:
        hb = g.recv("HEARTBEAT", 2)
        seen[hb.get_srcSystem()] = hb
    assert set(seen) == {7, 8}
    for hb in seen.values():
        assert hb.get_srcComponent() == 1
        assert hb.type == mav.MAV_TYPE_QUADROTOR and hb.autopilot == mav.MAV_AUTOPILOT_PX4
        assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.get_header().mlen is not None and hb._msgbuf[0] == 0xFD  # MAVLink 2


def test_arm_takeoff_reaches_altitude(sim):
    g, host = sim
    # takeoff while disarmed is refused, but still acknowledged
    assert g.command(7, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 12).result == mav.MAV_RESULT_TEMPORARILY_REJECTED
    _airborne(g, 7, 12.0)
    hb = g.recv("HEARTBEAT", 2, 7)
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    ext = g.recv("EXTENDED_SYS_STATE", 2, 7)
    assert ext.landed_state == mav.MAV_LANDED_STATE_IN_AIR
    assert host.vehicles[1].altitude_m == 0.0  # the other vehicle did not move


def test_mission_upload_fly_download(sim, mission):
    g, host = sim
    v = host.vehicles[0]
    start = v.position_m
    pts = [start + d for d in (np.array([20.0, 0.0]), np.array([20.0, 25.0]), np.array([-5.0, 10.0]))]
    o = mission.config.geodetic_origin
    items = []
    for i, p in enumerate(pts):
        lat, lon, _ = local_to_geodetic(o, p[0], p[1], 0.0)
        items.append(waypoint(7, i, float(lat), float(lon), 15.0))
    ack = upload(g, 7, items, skip_first=True)  # the vehicle must re-request the ignored item
    assert ack is not None and ack.type == mav.MAV_MISSION_ACCEPTED
    assert v.missions.counters["rerequests"] >= 1

    # download matches upload
    g.mav.mission_request_list_send(7, 1, 0)
    cnt = g.recv("MISSION_COUNT", 2, 7)
    assert cnt.count == 3
    for i, sent in enumerate(items):
        g.mav.mission_request_int_send(7, 1, i, 0)
        got = g.recv("MISSION_ITEM_INT", 2, 7, lambda m: m.seq == i)
        assert (got.x, got.y, got.z, got.command, got.frame) == (sent.x, sent.y, sent.z, sent.command, sent.frame)
    g.mav.mission_ack_send(7, 1, 0)

    assert g.command(7, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
    assert g.command(7, mav.MAV_CMD_MISSION_START, 0, 0).result == 0
    reached = []
    deadline = time.monotonic() + 10
    while len(reached) < 3 and time.monotonic() < deadline:
        m = g.recv("MISSION_ITEM_REACHED", deadline - time.monotonic(), 7)
        if m is not None and (not reached or m.seq != reached[-1]):
            reached.append(m.seq)
    assert reached == [0, 1, 2]
    at_end = g.recv("LOCAL_POSITION_NED", 3, 7, lambda m: np.allclose([m.y, m.x], pts[-1], atol=0.3)
                    and abs(-m.z - 15.0) < 0.3)  # the next position reports (no fixed settle time)
    assert at_end is not None, "never reported at the last waypoint"
    cur = g.recv("MISSION_CURRENT", 3, 7)
    assert cur.total == 3 and cur.mission_state == 5  # MISSION_STATE_COMPLETE


def test_mission_clear_and_bad_sequence(sim):
    g, host = sim
    g.mav.mission_clear_all_send(8, 1, 0)
    assert g.recv("MISSION_ACK", 2, 8).type == mav.MAV_MISSION_ACCEPTED
    g.mav.mission_request_int_send(8, 1, 5, 0)
    assert g.recv("MISSION_ACK", 2, 8).type == mav.MAV_MISSION_INVALID_SEQUENCE
    assert g.command(8, mav.MAV_CMD_MISSION_START, 0, 0).result == mav.MAV_RESULT_DENIED


def test_message_interval_changes_rate(sim):
    g, host = sim
    aid = mav.MAVLINK_MSG_ID_ATTITUDE
    assert g.command(7, mav.MAV_CMD_SET_MESSAGE_INTERVAL, aid, 50_000).result == 0  # 20 Hz
    g.drain()
    n_fast = g.count("ATTITUDE", 1.0, 7)
    assert 10 <= n_fast <= 24  # default is 4 Hz; host tick (20 Hz) caps it
    assert g.command(7, mav.MAV_CMD_GET_MESSAGE_INTERVAL, aid).result == 0
    assert g.recv("MESSAGE_INTERVAL", 2, 7).interval_us == 50_000
    assert g.command(7, mav.MAV_CMD_SET_MESSAGE_INTERVAL, aid, -1).result == 0
    g.drain()
    time.sleep(0.1)  # kept: a grace for frames already in flight; the silent window after it is the thing tested
    g.drain()
    assert g.count("ATTITUDE", 0.6, 7) == 0
    # the other vehicle is unaffected: still its default 4 Hz interval, and still streaming
    assert g.command(8, mav.MAV_CMD_GET_MESSAGE_INTERVAL, aid).result == 0
    assert g.recv("MESSAGE_INTERVAL", 2, 8).interval_us == 250_000
    assert g.recv("ATTITUDE", 2, 8) is not None
    # REQUEST_MESSAGE answered once; AUTOPILOT_VERSION via capabilities request
    assert g.command(7, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1).result == 0
    av = g.recv("AUTOPILOT_VERSION", 2, 7)
    for cap in ("MISSION_INT", "COMMAND_INT", "PARAM_FLOAT", "SET_POSITION_TARGET_LOCAL_NED", "MAVLINK2"):
        assert av.capabilities & getattr(mav, f"MAV_PROTOCOL_CAPABILITY_{cap}")
    assert g.command(7, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION).result == 0
    assert g.recv("HOME_POSITION", 2, 7) is not None


def test_params_list_read_set(sim, mission):
    g, host = sim
    v = host.vehicles[0]
    g.mav.param_request_list_send(7, 1)
    names = {}
    while len(names) < len(v.params):
        m = g.recv("PARAM_VALUE", 2, 7)
        assert m is not None, f"got only {len(names)} params"
        names[m.param_id] = m
    assert all(m.param_count == len(v.params) for m in names.values())
    assert names["PSO_W"].param_value == pytest.approx(mission.config.pso.w)
    assert names["SYSID_THISMAV"].param_value == 7
    assert names["PSO_C2"].param_type == mav.MAV_PARAM_TYPE_REAL32
    g.mav.param_request_read_send(7, 1, b"VMAX_M", -1)
    assert g.recv("PARAM_VALUE", 2, 7, lambda m: m.param_id == "VMAX_M").param_value == pytest.approx(
        mission.config.motion.v_max_m_per_iter)
    g.mav.param_set_send(7, 1, b"PSO_W", 0.7, mav.MAV_PARAM_TYPE_REAL32)
    assert g.recv("PARAM_VALUE", 2, 7, lambda m: m.param_id == "PSO_W").param_value == pytest.approx(0.7)
    assert v.params["PSO_W"] == pytest.approx(0.7)
    g.mav.param_set_send(7, 1, b"SYSID_THISMAV", 99, mav.MAV_PARAM_TYPE_REAL32)  # read-only
    assert g.recv("PARAM_VALUE", 2, 7, lambda m: m.param_id == "SYSID_THISMAV").param_value == 7


def test_offboard_position_target_flown(sim):
    g, host = sim
    v = host.vehicles[0]
    _airborne(g, 7)
    # ignored outside OFFBOARD
    start = v.position_m
    north, east = start[1] + 30.0, start[0] - 20.0
    assert g.command(7, mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0).result == 0
    hb = g.recv("HEARTBEAT", 2, 7, lambda m: (m.custom_mode >> 16) & 0xFF == 6)
    assert hb is not None
    g.mav.set_position_target_local_ned_send(0, 7, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111111000, north, east, -8.0,
                                             0, 0, 0, 0, 0, 0, 0, 0)
    ok = g.recv("LOCAL_POSITION_NED", 6, 7, lambda m: abs(m.x - north) < 0.2 and abs(m.y - east) < 0.2
                and abs(m.z + 8.0) < 0.2)
    assert ok is not None
    # speed limit: v_max_m_per_iter per iteration_s of sim time
    assert np.hypot(ok.vx, ok.vy) <= v.speed_m_s + 1e-3


def test_unknown_command_unsupported(sim):
    g, host = sim
    ack = g.command(7, 31999, 1, 2, 3)
    assert ack.result == mav.MAV_RESULT_UNSUPPORTED
    g.mav.command_int_send(7, 1, 0, 42424, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert g.recv("COMMAND_ACK", 2, 7, lambda m: m.command == 42424).result == mav.MAV_RESULT_UNSUPPORTED


def test_malformed_frames_and_flood_counted(sim):
    g, host = sim
    v = host.vehicles[0]
    link = v.links["mec"]
    good = g.mav.command_long_encode(7, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0).pack(g.mav)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(good)
    unknown[7:10] = (60123).to_bytes(3, "little")  # msgid nobody knows (CRC then irrelevant)
    dest = g.conn.port
    v1 = g.mav.heartbeat_encode(6, 8, 0, 0, 0).pack(g.mav, force_mavlink1=True)
    for payload in (b"\x00garbage\xff", bytes(bad_crc), bytes(good[:9]), bytes(unknown), v1):
        dest.sendto(payload, link.sock.getsockname())
    c = link.counters
    assert until(lambda: c["rx_malformed"] + c["rx_unknown_id"] >= 3 and c["rx_truncated"] >= 1
                 and c["rx_mavlink1"] >= 1, 5.0), dict(c)  # the five datagrams are parsed (an event)
    assert c["rx_malformed"] >= 2 and c["rx_truncated"] >= 1
    assert c["rx_malformed"] + c["rx_unknown_id"] >= 3
    assert c["rx_mavlink1"] == 1  # MAVLink 2 only
    # flood: the bucket drops the excess and the vehicle keeps answering
    hb = g.mav.heartbeat_encode(6, 8, 0, 0, 0).pack(g.mav)
    for _ in range(60):  # ~10000 datagrams/s for 0.6 s, limit 2000/s
        for _ in range(100):
            dest.sendto(hb, link.sock.getsockname())
        time.sleep(0.01)  # pacing the flood, not a wait
    assert until(lambda: c["rx_flood_dropped"] > 0, 5.0), dict(c)
    g.drain()
    assert g.command(7, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0


def test_rtl_and_land(sim):
    g, host = sim
    v = host.vehicles[1]
    home = v.position_m
    _airborne(g, 8)
    v.set_mode("OFFBOARD")
    v.set_position_target_m(home[0] + 15, home[1])
    assert g.recv("LOCAL_POSITION_NED", 4, 8, lambda m: abs(m.y - (home[0] + 15)) < 0.2)
    assert g.command(8, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == 0
    ext = g.recv("EXTENDED_SYS_STATE", 12, 8, lambda m: m.landed_state == mav.MAV_LANDED_STATE_ON_GROUND)
    assert ext is not None and np.allclose(v.position_m, home, atol=0.2) and not v.armed


def test_global_target_legacy_download_and_set_current(sim, mission):
    g, host = sim
    v = host.vehicles[1]
    _airborne(g, 8)
    o = mission.config.geodetic_origin
    goal = v.position_m + np.array([-12.0, 18.0])
    lat, lon, _ = local_to_geodetic(o, goal[0], goal[1], 0.0)
    g.mav.set_position_target_global_int_send(0, 8, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b110111111000,
                                              int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)), 6.0,
                                              0, 0, 0, 0, 0, 0, 0, 0)
    assert until(lambda: v.counters["position_target_ignored"] >= 1, 5.0)
    assert v.counters["position_target_ignored"] == 1  # not in OFFBOARD yet
    v.set_mode("GUIDED")
    assert v.mode == "OFFBOARD"
    g.mav.set_position_target_global_int_send(0, 8, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b110111111000,
                                              int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)), 6.0,
                                              0, 0, 0, 0, 0, 0, 0, 0)
    m = g.recv("GLOBAL_POSITION_INT", 6, 8, lambda m: abs(m.relative_alt - 6000) < 100
               and abs(m.lat / 1e7 - float(lat)) < 3e-7 and abs(m.lon / 1e7 - float(lon)) < 3e-7)
    assert m is not None
    # upload via the protocol, download with the legacy MISSION_REQUEST (float MISSION_ITEM)
    items = [waypoint(8, i, float(lat) + 1e-4 * i, float(lon), 6.0) for i in range(3)]
    assert upload(g, 8, items).type == mav.MAV_MISSION_ACCEPTED
    g.mav.mission_request_send(8, 1, 1, 0)
    legacy = g.recv("MISSION_ITEM", 2, 8)
    assert legacy.seq == 1 and legacy.x == pytest.approx(float(lat) + 1e-4, abs=1e-5)  # float32 degrees
    g.mav.mission_set_current_send(8, 1, 2)
    assert g.recv("MISSION_CURRENT", 2, 8, lambda m: m.seq == 2) is not None
    assert v.mission_seq == 2
