"""The vehicle's mission-upload give-up: after a few wall-clock re-requests in real time, never
in lockstep (control frames are reliable there, so a stalled process must not change a run's
detours; the MEC side is tests/gcs_mec/test_mission_client.py). Sans-IO: plain frames, a fake
clock, no sockets."""

from __future__ import annotations

from missions import builtin_mission, load_mission
from uav_firmware_sim.dialect import MEC_COMPID, MEC_SYSID, mavlink_module
from uav_firmware_sim.vehicle.clock import LockstepClock, SimClock
from uav_firmware_sim.vehicle.mission_server import MissionServer

mav = mavlink_module()


def _stalled_upload(retries):
    """A vehicle that got MISSION_COUNT and never hears an item: its requests until it gives up."""
    sent = []
    origin = load_mission(builtin_mission("paper_plant")).config.geodetic_origin
    server = MissionServer(3, origin, lambda items: None, timeout_s=0.4, retries=retries)
    count = mav.MAVLink_mission_count_message(3, 1, 2, mav.MAV_MISSION_TYPE_MISSION)
    count._header = mav.MAVLink_header(0, 0, 0, MEC_SYSID, MEC_COMPID)
    server.handle(count, sent.append, 0.0)
    for k in range(1, 40):
        server.tick(0.5 * k)
    return server, sent


def test_vehicle_cancels_a_stalled_upload_in_real_time_but_never_in_lockstep():
    server, sent = _stalled_upload(5)
    assert server.counters["upload_failed"] == 1 and sent[-1].get_type() == "MISSION_ACK"
    assert sent[-1].type == mav.MAV_MISSION_OPERATION_CANCELLED
    server, sent = _stalled_upload(None)
    assert server.counters["upload_failed"] == 0 and server.counters["rerequests"] == 39
    assert all(s.get_type() == "MISSION_REQUEST_INT" for s in sent)


def test_the_vehicle_takes_the_lockstep_rule_from_its_clock():
    assert LockstepClock(10.0).lockstep and not SimClock(10.0).lockstep
