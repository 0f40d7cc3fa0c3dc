"""The message sequence the MEC sends to an ArduPilot Copter (MAV_AUTOPILOT_ARDUPILOTMEGA).

No ArduPilot SITL in CI: the vehicle's side is played with pymavlink-built frames of
the ArduCopter conventions (GUIDED 4, AUTO 3, LOITER 5; mission item 0 = home), so the
custom-mode numbers, the GUIDED-before-arming order and the home placeholder are checked.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from gcs_mec.external import ExternalAgent, GuidanceConfig
from gcs_mec.external import guidance as g
from missions import builtin_mission, geodesy, load_mission
from uav_firmware_sim.brain.state import params_from_mission
from uav_firmware_sim.dialect import MEC_COMPID, MEC_SYSID

mav = g.mav
AP, QUAD = 3, 2
GUIDED, AUTO, LOITER, STABILIZE = 4, 3, 5, 0


class Copter:
    """Frames an ArduCopter would send (sysid 7), built with pymavlink."""

    def __init__(self, mission, cell):
        self.mission, self.packer = mission, mav.MAVLink(None, srcSystem=7, srcComponent=1)
        self.pos = mission.grid.center_m(np.asarray(cell)).astype(float)
        self.alt_m, self.mode, self.armed = 0.0, STABILIZE, False

    def _frame(self, msg):
        buf = msg.pack(self.packer)
        return mav.MAVLink(None).parse_buffer(buf)[0]

    def heartbeat(self):
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        return self._frame(mav.MAVLink_heartbeat_message(QUAD, AP, base, self.mode, 4, 3))

    def position(self):
        o = self.mission.config.geodetic_origin
        lat, lon, _ = geodesy.local_to_geodetic(o, self.pos[0], self.pos[1], 0.0)
        return self._frame(mav.MAVLink_global_position_int_message(
            0, int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)), 0, int(self.alt_m * 1000), 0, 0, 0, 0))

    def leak(self, d):
        return self._frame(mav.MAVLink_named_value_float_message(0, b"LEAK_D", d))

    def frame(self, msg):
        return self._frame(msg)


def test_ardupilot_copter_sequence():
    mission = load_mission(builtin_mission("paper_plant"))
    clock = {"t": 0.0}
    sent = []
    start = np.asarray(mission.leak_cell) + np.array([-20, 25])
    copter = Copter(mission, start)

    class Straight:  # the route does not matter here, only its wire form
        def plan(self, a, b):
            return np.array([a + (b - a) // 2, b], dtype=np.int64)

    agent = ExternalAgent(7, mission, params_from_mission(mission), np.random.default_rng(0), sent.append,
                          lambda: clock["t"], GuidanceConfig(obstacle_twin=True), planner=Straight())

    def step(*frames, dt=1.1):
        clock["t"] += dt
        n = len(sent)
        for f in frames:
            agent.on_message(f)
        agent.poll()
        return sent[n:]

    def cmds(out, command):
        return [m for m in out if m.get_type() == "COMMAND_LONG" and m.command == command]

    out = step(copter.heartbeat(), copter.position())
    assert cmds(out, mav.MAV_CMD_SET_MESSAGE_INTERVAL)
    out = step(copter.heartbeat(), copter.position())
    set_mode = cmds(out, mav.MAV_CMD_DO_SET_MODE)
    assert set_mode and (set_mode[0].param1, set_mode[0].param2) == (1, GUIDED)  # GUIDED before arming
    copter.mode = GUIDED
    out = step(copter.heartbeat())
    assert cmds(out, mav.MAV_CMD_COMPONENT_ARM_DISARM)[0].param1 == 1
    copter.armed = True
    out = step(copter.heartbeat())
    assert cmds(out, mav.MAV_CMD_NAV_TAKEOFF)[0].param7 == 10.0
    copter.alt_m = 10.0
    out = step(copter.heartbeat(), copter.position())
    out += step(copter.heartbeat(), copter.position())
    sp = [m for m in out if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"]
    assert sp and sp[0].coordinate_frame == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT and sp[0].alt == 10.0
    assert sp[0].type_mask == g.TYPE_MASK_POSITION and agent.phase == "guiding"
    step(copter.position(), dt=0.3)  # arrived at the hold setpoint
    out = step(copter.leak(30.0), dt=0.3)  # a reading taken after arrival
    assert agent.round == 1 and any(m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT" for m in out)

    # the brain flagged a trap (assist_pending): the next iteration uploads a detour mission
    agent.state = replace(agent.state, assist_pending=np.asarray(True))
    copter.pos = mission.grid.center_m(agent.target_cell)  # the copter flew to the setpoint
    step(copter.position(), dt=0.3)
    step(copter.leak(29.0), dt=0.3)
    assert agent.round == 2 and agent.phase == "detour"
    count = [m for m in sent if m.get_type() == "MISSION_COUNT"][-1]
    assert count.count == 3  # home placeholder + 2 waypoints (ArduPilot never flies item 0)
    items = []
    for seq in range(count.count):
        out = step(copter.frame(mav.MAVLink_mission_request_int_message(MEC_SYSID, MEC_COMPID, seq, 0)), dt=0.01)
        items += [m for m in out if m.get_type() == "MISSION_ITEM_INT"]
    assert [i.seq for i in items] == [0, 1, 2] and {i.frame for i in items} == {mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
    out = step(copter.frame(mav.MAVLink_mission_ack_message(MEC_SYSID, MEC_COMPID, 0, 0)), dt=0.01)
    assert cmds(out, mav.MAV_CMD_MISSION_START) and cmds(out, mav.MAV_CMD_DO_SET_MODE)[0].param2 == AUTO
    copter.mode = AUTO
    step(copter.heartbeat(), copter.frame(mav.MAVLink_mission_item_reached_message(2)))
    out = step(copter.heartbeat())
    assert agent.phase == "engage" and cmds(out, mav.MAV_CMD_DO_SET_MODE)[0].param2 == GUIDED
    copter.mode = GUIDED
    step(copter.heartbeat(), copter.position())
    assert agent.phase == "guiding"

    copter.mode = LOITER  # the pilot takes over
    step(copter.heartbeat(), dt=5.0)
    assert agent.phase == "paused"
    assert step(copter.heartbeat(), copter.position(), copter.leak(5.0)) == []  # nothing sent while paused
