"""``serve --gcs-out``: the sans-IO forwarder's routing and refusals, then a real ground station.

The first tests drive :class:`GcsForwarder` with packed frames (no sockets). The last one runs
``python -m gcs_mec serve --gcs-out`` as a process guiding two simulated PX4-style vehicles
(a VehicleHost, external: no dialect) while MAVSDK, as the ground station, watches one of them:
it sees its position and its OFFBOARD mode, its GOTO is refused while the MEC guides, and its
HOLD reaches that vehicle (and only it), which hands the vehicle back to the operator.
"""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gcs_mec.external.gcs_forward import GcsForwarder, parse_gcs_url
from mavsdk_helpers import first as _first
from sitl_helpers import stop_tree
from uav_firmware_sim.dialect import MEC_SYSID, mavlink_module

mav = mavlink_module()
GCS = mav.MAVLink(None, srcSystem=255, srcComponent=190)  # QGC / MAVProxy identity


class Harness:
    """A forwarder with vehicles 3 (guided by the MEC) and 4 (not guided), two outputs."""

    def __init__(self, policy: str = "guard") -> None:
        self.to_gcs: list[tuple[int, bytes]] = []
        self.to_vehicle: list[tuple[int, bytes]] = []
        self.guided = {3}
        self.fwd = GcsForwarder(2, lambda i, raw: self.to_gcs.append((i, raw)),
                                lambda s, raw: self.to_vehicle.append((s, raw)) or True,
                                lambda: (3, 4), lambda s: s in self.guided, policy)

    def send(self, *msgs, sender=GCS, index: int = 0) -> None:
        self.fwd.from_gcs(index, b"".join(m.pack(sender) for m in msgs))

    def replies(self):
        rx = mav.MAVLink(None)
        return [(i, rx.parse_buffer(raw)[0]) for i, raw in self.to_gcs]


def test_vehicle_frames_reach_every_output_unchanged():
    h = Harness()
    vehicle = mav.MAVLink(None, srcSystem=3, srcComponent=1)
    raw = mav.MAVLink_heartbeat_message(2, 12, 1, 6 << 16, 4, 3).pack(vehicle)
    (msg,) = mav.MAVLink(None).parse_buffer(raw)
    h.fwd.from_vehicle(msg)
    assert h.to_gcs == [(0, raw), (1, raw)]


def test_commands_go_to_their_target_and_broadcasts_to_all():
    h = Harness()
    rtl = mav.MAVLink_command_long_message(4, 1, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0, 0).pack(GCS)
    hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3).pack(GCS)
    h.fwd.from_gcs(0, rtl + hb)
    assert h.to_vehicle == [(4, rtl), (3, hb), (4, hb)]  # RTL to 4 only, unchanged; the GCS heartbeat to both
    assert not h.to_gcs and h.fwd.summary()["to_vehicles"] == 3


def test_steering_a_guided_vehicle_is_refused_and_answered_in_its_name():
    h = Harness()
    goto = mav.MAVLink_command_int_message(3, 1, mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_DO_REPOSITION, 0, 0,
                                           -1, 0, 0, math.nan, 494269710, 77571420, 20.0)
    setpoint = mav.MAVLink_set_position_target_global_int_message(0, 3, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                                  0, 1, 2, 3.0, 0, 0, 0, 0, 0, 0, 0, 0)
    upload = mav.MAVLink_mission_count_message(3, 1, 2, mav.MAV_MISSION_TYPE_MISSION)
    fence = mav.MAVLink_mission_count_message(3, 1, 2, mav.MAV_MISSION_TYPE_FENCE)
    mode = mav.MAVLink_command_long_message(3, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 4, 3, 0, 0, 0, 0)
    h.send(goto, setpoint, upload, fence, mode, index=1)
    assert [mav.MAVLink(None).parse_buffer(raw)[0].get_type() for _, raw in h.to_vehicle] == [
        "MISSION_COUNT", "COMMAND_LONG"]  # the fence upload and the mode change (operator takes over) pass
    (i1, ack), (i2, mack) = h.replies()
    assert (i1, i2) == (1, 1)  # answered on the output that asked
    assert ack.get_type() == "COMMAND_ACK" and ack.command == mav.MAV_CMD_DO_REPOSITION
    assert ack.result == mav.MAV_RESULT_DENIED and (ack.get_srcSystem(), ack.target_system) == (3, 255)
    assert mack.get_type() == "MISSION_ACK" and mack.type == mav.MAV_MISSION_DENIED and mack.target_component == 190
    assert h.fwd.summary()["refused"] == {"COMMAND_INT:MAV_CMD_DO_REPOSITION": 1, "MISSION_COUNT": 1,
                                          "SET_POSITION_TARGET_GLOBAL_INT": 1}
    h.guided.clear()  # paused by the operator: nothing is refused any more
    h.send(goto)
    assert len(h.to_vehicle) == 3 and h.fwd.summary()["to_vehicles"] == 3


def test_spoofed_unroutable_junk_and_policies_are_dropped_and_counted():
    h = Harness()
    h.send(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), sender=mav.MAVLink(None, srcSystem=3, srcComponent=1))
    h.send(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), sender=mav.MAVLink(None, srcSystem=MEC_SYSID))
    h.send(mav.MAVLink_command_long_message(9, 1, mav.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0))
    h.send(mav.MAVLink_command_long_message(MEC_SYSID, 1, mav.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0))
    h.fwd.from_gcs(0, b"\xfd\x09junk")
    assert not h.to_vehicle
    assert h.fwd.summary()["dropped"] == {"malformed": 1, "spoofed_sysid": 2, "to_mec": 1, "unroutable": 1}
    watch = Harness("drop")
    watch.send(mav.MAVLink_command_long_message(4, 1, mav.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0))
    router = Harness("pass")
    router.send(mav.MAVLink_set_position_target_local_ned_message(0, 3, 1, 1, 0, 1, 2, 3, 0, 0, 0, 0, 0, 0, 0, 0))
    assert not watch.to_vehicle and watch.fwd.summary()["dropped"] == {"watch_only": 1}
    assert [s for s, _ in router.to_vehicle] == [3]


def test_gcs_url_and_policy_errors_are_one_line():
    assert parse_gcs_url("udp:127.0.0.1:14551").listen is False
    assert parse_gcs_url("udpin:0.0.0.0:14551").listen is True
    for bad in ("tcp:127.0.0.1:5760", "udp:127.0.0.1", "udp:127.0.0.1:99999", "127.0.0.1:14550"):
        with pytest.raises(ValueError, match="--gcs-out"):
            parse_gcs_url(bad)
    with pytest.raises(ValueError, match="--gcs-commands"):
        GcsForwarder(1, None, None, tuple, bool, "maybe")


# ----------------------------------------------------------------------------- a real ground station
async def _ground_station(port: int, watched: int, truth, origin) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from missions.geodesy import local_to_geodetic

    seen: dict = {}
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        deadline = time.monotonic() + 20
        system = None
        ids: dict = {}
        while len(ids) < 2 and time.monotonic() < deadline:  # both vehicles come through one output
            ids = {await s.get_system_id(): s for s in await sdk.get_systems()}
            await asyncio.sleep(0.1)
        seen["systems"] = sorted(ids)
        system = ids.get(watched)
        assert system is not None, seen
        tel, act = TelemetryAsync(system), ActionAsync(system)
        mode = await _first(tel.subscribe_flight_mode(), 25, lambda m: m.name == "OFFBOARD")  # the MEC guides it
        seen["mode"] = mode.name
        pos = await _first(tel.subscribe_position(), 5, lambda p: not math.isnan(p.latitude_deg))
        east, north = truth()
        lat, lon, _ = local_to_geodetic(origin, east, north, 0.0)
        seen["position_error_m"] = float(math.hypot((pos.latitude_deg - float(lat)) * 111_320.0,
                                                    (pos.longitude_deg - float(lon)) * 111_320.0
                                                    * math.cos(math.radians(float(lat)))))
        seen["relative_alt_m"] = pos.relative_altitude_m
        try:
            await act.goto_location(float(lat), float(lon), 300.0, 0.0)
            seen["goto"] = "accepted"
        except ActionError as exc:
            seen["goto"] = exc.result.name
        await act.hold()  # the operator takes over: passes, and the MEC pauses
        seen["after_hold"] = (await _first(tel.subscribe_flight_mode(), 10, lambda m: m.name == "HOLD")).name
    return seen


@pytest.mark.slow
@pytest.mark.timeout(90)
def test_mavsdk_ground_station_watches_a_vehicle_serve_guides(tmp_path):
    pytest.importorskip("mavsdk.asyncio")
    from missions import builtin_mission, load_mission
    from uav_firmware_sim.host import VehicleHost

    from udp_helpers import free_udp_port, serve_cmd, until, wait_bound

    mission = load_mission(builtin_mission("paper_plant"))
    port, gcs_port = free_udp_port(), free_udp_port()
    proc = subprocess.Popen(serve_cmd("--listen", f"udpin:127.0.0.1:{port}", "--mission", str(mission.path),
                                      "--mode", "rw1", "--log-dir", str(tmp_path), "--run-id", "watched",
                                      "--virtual-leak-sensor", "--gcs-out", f"udp:127.0.0.1:{gcs_port}"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    host = None
    try:
        assert wait_bound(port, proc), proc.stderr.read() if proc.poll() is not None else "not listening"
        host = VehicleHost(mission, 2, sysid_base=41, connect=f"udpout:127.0.0.1:{port}", connect_port_step=0,
                           speedup=10.0, seed=5, start_positions_m=np.array([[300.5, 330.5], [310.5, 330.5]]))
        host.start_thread()
        watched, other = host.vehicles
        station = _ground_station(gcs_port, watched.sysid, lambda: watched.position_m.tolist(),
                                  mission.config.geodetic_origin)
        seen = asyncio.run(asyncio.wait_for(station, 60))
        mec_log = Path(tmp_path) / "watched" / "mec.log"  # the MEC logs the pause when it sees the operator's mode
        assert until(lambda: mec_log.is_file() and "vehicle 41: mode changed" in mec_log.read_text(), 20.0), \
            "the MEC never saw the operator's HOLD"
        watched_mode, other_mode = watched.mode, other.mode
        _, err = stop_tree(proc)  # SIGTERM: the MEC writes its summary
    finally:
        if host is not None:
            host.close()
        if proc.poll() is None:
            stop_tree(proc)
    assert proc.returncode == 0, err[-2000:]
    assert seen["systems"] == [41, 42] and seen["mode"] == "OFFBOARD", seen
    assert seen["position_error_m"] < 15.0 and seen["relative_alt_m"] > 5.0, seen  # the guided vehicle, airborne
    assert seen["goto"] == "COMMAND_DENIED" and seen["after_hold"] == "HOLD", seen
    assert watched_mode == "LOITER" and other_mode == "OFFBOARD"  # the HOLD reached vehicle 41 only; no fight
    summary = json.loads((Path(tmp_path) / "watched" / "summary.json").read_text())
    gcs = summary["gcs_out"]
    refused_goto = sum(n for k, n in gcs["refused"].items() if k.endswith(":MAV_CMD_DO_REPOSITION"))
    assert gcs["to_gcs"] > 50 and gcs["to_vehicles"] >= 1 and refused_goto >= 1, gcs
    assert summary["external_vehicles"]["41"]["phase"] == "paused"  # the MEC never fights the operator
    assert summary["external_vehicles"]["42"]["phase"] == "guiding"
    assert "Traceback" not in err


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
