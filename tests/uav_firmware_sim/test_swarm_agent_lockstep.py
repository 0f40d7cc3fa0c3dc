"""SwarmAgent in lockstep without sockets, threads or sleeps: a real SimVehicle with no links,
a hand-driven LockstepClock, frames in through ``on_message`` and out through ``send``.

Checks the shell around the agent's core in lockstep: a round tick advances the host's clock
(held between ticks), the upload and the SW_DONE decision are the brain's own
``observe``/``onboard_transition`` with the batch engine's keyed draws. The rest of the lockstep
protocol (SW_RETRY, SW_END, p2p END) is checked on the core (test_agent_core.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from missions import load_mission
from missions.draws import KeyedDraws
from mission_helpers import write_easy_mission
from uav_firmware_sim.brain import StepInputs, init_agents, observe, onboard_transition, params_from_mission
from uav_firmware_sim.brain.sensing import measure_distance_m
from uav_firmware_sim.dialect import mavlink_module
from uav_firmware_sim.swarm_agent import MEC_SYSID, SwarmAgent
from uav_firmware_sim.vehicle import LockstepClock, SimVehicle

mav = mavlink_module()


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    return load_mission(write_easy_mission(tmp_path_factory.mktemp("ls_agent")))


def _from_mec(msg):
    """``msg`` as the vehicle would decode it from the MEC."""
    packer = mav.MAVLink(None, srcSystem=MEC_SYSID, srcComponent=191)
    return mav.MAVLink(None).parse_buffer(msg.pack(packer))[0]


class _Rig:
    def __init__(self, mission, mode: str, n: int, draw_key=(7, 2, 0)):
        self.t = [0.0]
        self.clock = LockstepClock(10.0, wall=lambda: self.t[0])
        start = mission.grid.center_m(mission.spawn_cells[0])
        self.v = SimVehicle(1, mission, self.clock, np.random.default_rng(0), {}, start_m=start)
        self.v.draw_key = draw_key
        self.sent = []
        self.v.send = self.sent.append
        self.agent = SwarmAgent(self.v, mode, n, lockstep=True)
        self.v.app = self.agent
        while not self.agent.started:  # arm, take off, GUIDED on the free-running clock
            self.t[0] += 0.05
            self.v.tick()
        self.clock_before_rounds = self.clock.now_s()

    def deliver(self, msg):
        self.sent.clear()
        self.agent.on_message(self.v, _from_mec(msg))
        return [m for m in self.sent if m.get_type() not in ("HEARTBEAT", "GLOBAL_POSITION_INT")]


def _tick(k, iteration_s=1.0):
    return mav.MAVLink_system_time_message(0, int(k * iteration_s * 1000))


def _control(name: str, k: int, count: int = 0):
    return mav.MAVLink_named_value_int_message(count, name.encode(), k)


def test_round_is_driven_by_frames_and_matches_the_brain(mission):
    rig = _Rig(mission, "dt1", 3)
    T = float(mission.config.motion.iteration_s)
    out = rig.deliver(_tick(0, T))
    assert [m.get_type() for m in out] == ["SWARM_STATE"] and out[0].round == 0
    # the same numbers straight from the brain (what the batch engine computes for agent 0 of run 2, seed 7)
    params = params_from_mission(mission)
    draws = KeyedDraws(7, np.int64(2), np.int64(0))
    st = init_agents(mission.spawn_cells[0], params.detour_slots)
    d = measure_distance_m(st.pos, mission.leak_cell, mission.grid.resolution_m,
                           mission.config.sensor.distance_noise_m, draws.at(0))
    assert out[0].distance == pytest.approx(float(d), abs=1e-4)
    assert rig.deliver(_control("SW_RETRY", 0)) == []  # dt1: no retries
    done = rig.deliver(_control("SW_END", 0))  # the upload was lost: decide without a downlink
    assert [m.get_type() for m in done] == ["DEBUG_VECT"] and done[0].name == "SW_DONE" and done[0].time_usec == 0
    st = observe(st, d, params)
    inputs = StepInputs(got_gbest=np.bool_(False), gbest=st.gbest, gbest_d=st.gbest_d, detour=None, detour_len=None,
                        may_request_assist=True, stationary_on_failure=False)
    st2, o = onboard_transition(st, inputs, draws.at(0), params)
    assert mission.grid.cell_of(np.array([done[0].x, done[0].y])).tolist() == st2.pos.tolist()
    assert bool(done[0].z) == bool(o.moved)
    assert rig.deliver(_control("SW_END", 0)) == []  # decided once
    # sim time: held between ticks, one iteration per tick (the move is flown in that step)
    t_held = rig.clock.now_s()
    rig.t[0] += 5.0
    rig.v.tick()
    assert rig.clock.now_s() == t_held
    rig.deliver(_tick(1, T))
    assert rig.clock.now_s() == pytest.approx(t_held + T)
