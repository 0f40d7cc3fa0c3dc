"""Socket-free checks: kinematics limits, modes encoding, obstacle ray, link URLs (injected clock)."""

from __future__ import annotations

import numpy as np
import pytest

from missions import builtin_mission, load_mission
from uav_firmware_sim.vehicle.convert import mav
from uav_firmware_sim.vehicle import LinkUrl, LinkUrlError, ManualClock, SimVehicle, kinematics, modes

pytestmark = pytest.mark.timeout(10)


@pytest.fixture(scope="module")
def mission():
    return load_mission(builtin_mission("paper_plant"))


def _vehicle(mission, start, speedup=4.0):
    clock = ManualClock(speedup)
    return SimVehicle(1, mission, clock, np.random.default_rng(0), {}, start_m=start), clock


def test_step_toward_is_batched_and_limited():
    pos = np.zeros((4, 2))
    tgt = np.array([[10.0, 0.0], [0.0, 1.0], [3.0, 4.0], [0.0, 0.0]])
    out = kinematics.step_toward(pos, tgt, 2.0)
    assert np.allclose(np.linalg.norm(out, axis=-1), [2.0, 1.0, 2.0, 0.0])
    assert np.allclose(out[2], [1.2, 1.6])


def test_speed_is_v_max_per_iteration_of_sim_time(mission):
    free = np.argwhere(~mission.grid.occupied)[0]
    start = mission.grid.center_m(free[::-1])
    v, clock = _vehicle(mission, start)
    v.arm()
    v.takeoff()
    for _ in range(40):  # 40 * 0.25 s wall * 4 = 40 s sim: enough to climb
        clock.advance(0.25)
        v.tick()
    assert v.altitude_m == pytest.approx(mission.config.motion.altitude_m) and v.mode == "LOITER"
    v.set_mode("GUIDED")
    v.set_position_target_m(start[0] + 1000.0, start[1])
    p0 = v.position_m
    clock.advance(0.5)  # 2 s of sim time = 2 iterations
    v.tick()
    moved = np.linalg.norm(v.position_m - p0)
    m = mission.config.motion
    assert moved == pytest.approx(2.0 * m.v_max_m_per_iter / m.iteration_s)
    assert v.altitude_m == pytest.approx(m.altitude_m)  # altitude hold


def test_px4_mode_encoding_round_trip():
    from pymavlink import mavutil

    for name in modes.FLOWN:
        assert modes.from_custom_mode(modes.custom_mode(name)) == name
        assert mavutil.interpret_px4_mode(0, modes.custom_mode(name)) == name  # pymavlink decodes ours
    assert modes.custom_mode("OFFBOARD") == 6 << 16 and modes.custom_mode("MISSION") == (4 << 16) | (4 << 24)
    assert modes.from_main_sub(4, 1) == "LOITER" and modes.from_main_sub(1, 0) == "POSCTL"  # AUTO.READY, MANUAL
    assert modes.from_main_sub(5, 0) is None and modes.from_main_sub(4, 0) is None  # ACRO, AUTO without sub
    assert modes.canonical("guided") == "OFFBOARD" and modes.canonical("AUTO") == "MISSION"
    with pytest.raises(KeyError):
        modes.canonical("WARP")


def test_obstacle_distance_sensor(mission):
    g = mission.grid
    occ = np.argwhere(g.occupied)  # (row, col)
    # find a free cell whose east neighbour (2 cells away) is occupied
    for row, col in occ:
        if col >= 2 and g.is_free(np.array([col - 2, row])) and g.is_free(np.array([col - 1, row])):
            break
    start = g.center_m(np.array([col - 2, row]))
    v, _ = _vehicle(mission, start)
    v.yaw_rad = np.pi / 2  # heading east
    d = v.obstacle_distance_m()
    assert d < mission.config.sensor.obstacle_range_m and d <= 2.0 * g.resolution_m
    v.yaw_rad = -np.pi / 2
    assert v.obstacle_distance_m() >= d


def test_link_url_parsing():
    assert LinkUrl.parse("udpout:127.0.0.1:14600") == LinkUrl("udpout", "127.0.0.1", 14600)
    assert LinkUrl.parse("udp:0.0.0.0:14550").kind == "udpin"
    assert LinkUrl.parse("udpin://127.0.0.1:5").port == 5
    for bad in ("tcp:1.2.3.4:5", "udpout:host", "udpout:h:70000", "udpout:h:x"):
        with pytest.raises(LinkUrlError):
            LinkUrl.parse(bad)


def test_fly_many_equals_each_vehicles_own_flight_step(mission):
    """The host's tick (tick_many: the straight moves in one fly_many) gives bit-identical
    positions, velocities and yaws to each vehicle's own tick, through take-off, cruising,
    holding and a climb."""
    from uav_firmware_sim.vehicle.vehicle import tick_many

    free = np.argwhere(~mission.grid.occupied)[:6]
    starts = [mission.grid.center_m(c[::-1]) for c in free]

    def fleet():
        clock = ManualClock(4.0)
        vs = [SimVehicle(i + 1, mission, clock, np.random.default_rng(i), {}, start_m=s) for i, s in enumerate(starts)]
        for v in vs:
            v.arm()
            v.takeoff()
        return clock, vs

    (ca, own), (cb, batched) = fleet(), fleet()
    cruised = 0
    for t in range(60):
        if t == 30:  # targets: far, near, here (holding), a climb, and one more far
            for vs in (own, batched):
                for i, v in enumerate(vs):
                    v.set_mode("GUIDED")
                    if i == 5:  # AUTO: three waypoints, flown straight one after the other
                        p = v.position3_m
                        v.upload_mission_local([(p[0] + 3, p[1], 12.0), (p[0] + 3, p[1] + 4, 12.0), (p[0], p[1] + 4, 10.0)])
                        continue
                    dx, dy, alt = [(80.0, 30.0, None), (0.7, -0.2, None), (0.0, 0.0, None), (5.0, 0.0, 25.0),
                                   (-40.0, 60.0, None)][i]
                    v.set_position_target_m(v.position3_m[0] + dx, v.position3_m[1] + dy, alt)
        ca.advance(0.1)
        cb.advance(0.1)
        for v in own:
            v.tick()
        cruised += sum(v.cruising(cb.now_s() - v._last_now_s) for v in batched)
        tick_many(batched, cb.wall_s(), cb.now_s(), on_error=lambda v: pytest.fail(f"tick of {v.sysid} raised"))
        for a, b in zip(own, batched):
            assert np.array_equal(a.position3_m, b.position3_m) and np.array_equal(a.velocity3_m_s, b.velocity3_m_s)
            assert a.yaw_rad == b.yaw_rad and a.landed_state == b.landed_state and a.mode == b.mode, t
    assert cruised > 20 and not np.array_equal(own[0].position3_m[:2], starts[0])
    assert own[5].mission_seq == batched[5].mission_seq == 2 and own[5].mission_state == 5  # mission flown


def test_prefilled_position_messages_equal_each_vehicles_own(mission):
    """tick_many converts the due GLOBAL_POSITION_INTs of a tick in one call (prefill_global):
    every field equals the message the vehicle builds alone, and a vehicle whose message is
    not due keeps its cache."""
    from uav_firmware_sim.vehicle.telemetry import global_position_int, prefill_global

    rng = np.random.default_rng(3)
    def fleet():
        clock = ManualClock(1.0)
        vs = [SimVehicle(i + 1, mission, clock, np.random.default_rng(i), {}, start_m=(0.0, 0.0)) for i in range(12)]
        for v in vs:
            v.position3_m = np.array([rng.uniform(-20, 400), rng.uniform(-20, 400), rng.uniform(0, 30)])
        return clock, vs
    (_, own), (_, filled) = fleet(), fleet()
    for a, b in zip(own, filled):
        b.position3_m = a.position3_m.copy()
    for mid in (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mav.MAVLINK_MSG_ID_GPS_RAW_INT):
        filled[3].streams.set_interval(mid, -1)  # no position stream: not converted
    prefill_global(filled, 5.0)
    assert filled[3].geodetic_cache is None and all(v.geodetic_cache is not None for i, v in enumerate(filled) if i != 3)
    for a, b in zip(own, filled):
        ma, mb = global_position_int(a), global_position_int(b)
        assert (ma.lat, ma.lon, ma.alt, ma.relative_alt) == (mb.lat, mb.lon, mb.alt, mb.relative_alt)
        assert a.geodetic_cache == b.geodetic_cache


class _Sink:
    """A link that keeps what the vehicle sends."""

    def __init__(self):
        self.sent = []

    def send(self, msg) -> None:
        self.sent.append(msg)


def test_a_mode_change_sends_a_heartbeat_at_once(mission):
    """PX4 / ArduPilot behaviour: the HEARTBEAT reporting the new mode goes out on the next tick,
    not at the next 1 Hz slot (the MEC's ready wait for GUIDED reads it)."""
    free = np.argwhere(~mission.grid.occupied)[0]
    clock = ManualClock(4.0)
    sink = _Sink()
    v = SimVehicle(1, mission, clock, np.random.default_rng(0), {"gcs": sink}, start_m=mission.grid.center_m(free[::-1]))
    v.arm()
    v.takeoff()
    for _ in range(40):  # 0.05 s wall apart: the 1 Hz heartbeat slots are 20 ticks apart
        clock.advance(0.05)
        v.tick()
    beats = [m for m in sink.sent if m.get_type() == "HEARTBEAT"]
    assert v.mode == "LOITER" and beats and modes.from_custom_mode(beats[-1].custom_mode) == "LOITER"
    sink.sent.clear()
    clock.advance(0.05)
    v.tick()  # no change: nothing before the next slot
    assert not [m for m in sink.sent if m.get_type() == "HEARTBEAT"]
    assert v.set_mode("GUIDED")
    clock.advance(0.05)
    v.tick()
    beats = [m for m in sink.sent if m.get_type() == "HEARTBEAT"]
    assert len(beats) == 1 and modes.from_custom_mode(beats[0].custom_mode) == "OFFBOARD"
    for _ in range(5):  # then back on the 1 Hz schedule, one interval on
        clock.advance(0.05)
        v.tick()
    assert len([m for m in sink.sent if m.get_type() == "HEARTBEAT"]) == 1
