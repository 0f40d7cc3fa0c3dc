"""Custom modes of ArduPilot and PX4 through pymavlink's tables (roles, encodings, round trips)."""

from __future__ import annotations

import pytest

from pymavlink import mavutil

from gcs_mec.external import autopilot_modes as am
from uav_firmware_sim.vehicle.modes import px4_custom_mode

AP, PX4 = mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavutil.mavlink.MAV_AUTOPILOT_PX4
QUAD, FIXED_WING, ROVER = 2, 1, 10


def test_ardupilot_copter_numbers():
    assert am.ardupilot_modes(QUAD) is mavutil.mode_mapping_acm  # pymavlink's table, not a copy
    assert am.ardupilot_modes(FIXED_WING) is mavutil.mode_mapping_apm
    assert am.ardupilot_modes(ROVER) is mavutil.mode_mapping_rover
    assert {k: am.mode_request(AP, k, QUAD).custom_mode for k in ("STABILIZE", "AUTO", "GUIDED", "LOITER", "RTL",
                                                                   "LAND")} == {
        "STABILIZE": 0, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9}
    req = am.role_request(AP, "guided", QUAD)
    assert (req.name, req.custom_mode, req.param2, req.param3, req.base_mode) == ("GUIDED", 4, 4.0, 0.0, 1)
    assert am.role_request(AP, "mission", QUAD).custom_mode == 3
    assert am.role_request(AP, "guided", FIXED_WING).custom_mode == 15  # Plane GUIDED
    assert am.role_request(AP, "hold", ROVER).name == "HOLD"


def test_px4_encoding():
    assert px4_custom_mode(6) == 6 << 16 == 393216
    mission = am.role_request(PX4, "mission")
    assert mission.custom_mode == (4 << 16) | (4 << 24)
    assert (mission.param2, mission.param3) == (4.0, 4.0)  # DO_SET_MODE: main, sub
    assert mission.name == "MISSION" and mavutil.px4_map["MISSION"][1:] == (4, 4)
    assert am.mode_name(PX4, px4_custom_mode(4, 5)) == "RTL" == mavutil.interpret_px4_mode(0, px4_custom_mode(4, 5))
    assert am.mode_name(PX4, px4_custom_mode(6)) == "OFFBOARD"
    assert am.mode_name(PX4, px4_custom_mode(4, 1)) == "READY" and am.mode_name(PX4, px4_custom_mode(9)) is None
    assert am.role_request(PX4, "land").custom_mode == px4_custom_mode(4, 6)
    assert am.mode_request(PX4, "AUTO.MISSION") == mission  # QGC's name for it


@pytest.mark.parametrize("autopilot", [AP, PX4])
@pytest.mark.parametrize("role", am.ROLES)
def test_role_round_trip(autopilot, role):
    req = am.role_request(autopilot, role, QUAD)
    assert am.in_role(autopilot, req.custom_mode, role, QUAD)
    assert am.mode_name(autopilot, req.custom_mode, QUAD) == req.name


def test_errors_carry_data():
    with pytest.raises(am.ModeError) as exc:
        am.mode_request(PX4, "AUTO.NOPE")
    assert exc.value.autopilot == PX4 and exc.value.name == "AUTO.NOPE"
    with pytest.raises(am.ModeError):
        am.role_request(8, "guided")  # MAV_AUTOPILOT_INVALID: no table
    assert not am.in_role(8, 4, "guided")
    # MAVSDK autopilot servers report MAV_AUTOPILOT_GENERIC with PX4-encoded modes
    assert am.role_request(0, "guided").custom_mode == 6 << 16 and am.supports(0)
    assert am.mode_name(AP, 99, QUAD) is None
