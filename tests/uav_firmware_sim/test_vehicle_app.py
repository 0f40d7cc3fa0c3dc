"""The onboard app interface, ground truth on Zenoh, and per-vehicle seeding."""

from __future__ import annotations

import json
import socket
import threading

import numpy as np
import pytest
from udp_helpers import until
from vehicle_ground_helpers import Ground, mav

from missions import builtin_mission, load_mission
from uav_firmware_sim.host import VehicleHost, zenoh_config

pytestmark = pytest.mark.timeout(30)


@pytest.fixture(scope="module")
def mission():
    return load_mission(builtin_mission("paper_plant"))


class RecordingApp:
    def __init__(self, vehicle):
        self.ticks = []
        self.messages = []
        self.finished = threading.Event()

    def on_message(self, vehicle, msg) -> bool:
        if msg.get_type() == "SWARM_GBEST":
            self.messages.append(msg)
            vehicle.send(mav.MAVLink_swarm_state_message(msg.get_srcSystem(), msg.get_srcComponent(), msg.round,
                                                         *vehicle.position_m, vehicle.measure_leak_m(),
                                                         0.0, 0.0, 0.0, 0))
            return True
        return False

    def on_tick(self, vehicle, now_s) -> None:
        self.ticks.append(now_s)

    def on_mission_finished(self, vehicle) -> None:
        self.finished.set()


def test_app_gets_swarm_messages_ticks_and_detour_end(mission):
    g = Ground()
    host = VehicleHost(mission, 1, sysid_base=20, connect=g.url, speedup=20.0, app_factory=RecordingApp)
    v = host.vehicles[0]
    app = v.app
    host.start_thread()
    try:
        assert g.recv("HEARTBEAT", 3, 20)
        g.mav.send(mav.MAVLink_swarm_gbest_message(20, 1, 5, 100.0, 200.0, 3.0, 0, 0, float("nan"), float("nan")))
        st = g.recv("SWARM_STATE", 3, 20)
        assert st is not None and st.round == 5 and st.x == pytest.approx(v.position_m[0])
        assert until(lambda: len(app.ticks) > 5, 10.0, 0.01)  # the host has ticked the app a few times
        assert len(app.messages) == 1
        assert np.all(np.diff(app.ticks) > 0)  # sim time, monotonic
        leak = g.recv("NAMED_VALUE_FLOAT", 3, 20, lambda m: m.name == "LEAK_D")
        true_d = np.hypot(*(v.cell - mission.leak_cell)) * mission.grid.resolution_m
        assert abs(leak.value - true_d) <= mission.config.sensor.distance_noise_m + 1e-3
        # a detour flown in AUTO ends with on_mission_finished
        v.arm()
        v.takeoff()
        start = v.position_m
        wps = [start + [10.0, 0.0], start + [10.0, 10.0]]
        v.upload_mission_local(wps)
        assert v.mode == "MISSION"
        assert app.finished.wait(8)
        assert np.allclose(v.position_m, wps[-1], atol=0.2)
        assert v.mode == "LOITER"
        # the uploaded detour is visible to the ground station
        g.mav.mission_request_list_send(20, 1, 0)
        assert g.recv("MISSION_COUNT", 2, 20).count == 2
    finally:
        host.close()
        g.close()


def test_truth_on_zenoh(mission):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    ep = f"tcp/127.0.0.1:{port}"
    g = Ground()
    host = VehicleHost(mission, 2, sysid_base=30, connect=g.url, connect_port_step=0, run_id="tz",
                       zenoh_listen=[ep], truth_hz=10.0)
    host.start_thread()
    import zenoh

    got: dict[str, list] = {}
    sess = zenoh.open(zenoh_config(connect=[ep]))
    sub = sess.declare_subscriber("swarm/tz/truth/*", lambda smp: got.setdefault(str(smp.key_expr), []).append(
        json.loads(smp.payload.to_bytes())))
    try:
        until(lambda: all(len(got.get(f"swarm/tz/truth/{i}", [])) >= 3 for i in (30, 31)), 5.0)
        for i, v in zip((30, 31), host.vehicles):
            recs = got[f"swarm/tz/truth/{i}"]
            assert set(recs[-1]) == {"sysid", "x_m", "y_m", "z_m", "t_s"} and recs[-1]["sysid"] == i
            assert recs[-1]["x_m"] == pytest.approx(v.position_m[0]) and recs[-1]["y_m"] == pytest.approx(v.position_m[1])
            assert recs[-1]["t_s"] > recs[0]["t_s"]
    finally:
        sub.undeclare()
        sess.close()
        host.close()
        g.close()


def test_seeded_spawn_and_generators_are_deterministic(mission):
    g = Ground()
    try:
        a = VehicleHost(mission, 3, connect=g.url, seed=11)
        b = VehicleHost(mission, 3, connect=g.url, seed=11)
        c = VehicleHost(mission, 3, connect=g.url, seed=12)
        pa = [v.position_m for v in a.vehicles]
        assert np.array_equal(pa, [v.position_m for v in b.vehicles])
        assert not np.array_equal(pa, [v.position_m for v in c.vehicles])
        assert all(mission.grid.is_free(v.cell) for v in a.vehicles)
        ref = np.random.SeedSequence(11).spawn(3)
        for v, ss in zip(a.vehicles, ref):  # vehicle.rng == Generator(PCG64(run_ss.spawn(n)[i]))
            assert v.rng.random() == np.random.Generator(np.random.PCG64(ss)).random()
        for h in (a, b, c):
            h.close()
    finally:
        g.close()


def test_signing_gate_decides_acceptance(mission):
    from uav_firmware_sim.signing import SigningConfig

    key = bytes(range(32))
    g = Ground()
    host = VehicleHost(mission, 1, sysid_base=50, connect=g.url, signing=SigningConfig(key=key, require=True))
    host.start_thread()
    try:
        hb = g.recv("HEARTBEAT", 3, 50)
        assert hb is not None and hb._msgbuf[2] & 0x01  # the vehicle signs its frames
        g.command(50, 31999, timeout=0.5)  # unsigned: rejected, no ACK
        link = host.vehicles[0].links["mec"]
        assert link.counters["rx_rejected_unsigned"] >= 1
        g.conn.setup_signing(key, sign_outgoing=True)
        assert g.command(50, 31999).result == mav.MAV_RESULT_UNSUPPORTED  # signed: accepted and answered
    finally:
        host.close()
        g.close()
