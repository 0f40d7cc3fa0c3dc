"""AgentCore, the onboard agent's sans-IO state machine, driven with plain pymavlink frames and a
fake clock: no sockets, threads or sleeps. Each decision is checked against the brain's own
functions with the batch engine's keyed draws (the rules live there, not in the core)."""

from __future__ import annotations

import numpy as np
import pytest

from missions import load_mission
from missions.draws import KeyedDraws
from mission_helpers import write_easy_mission
from uav_firmware_sim.agent_batch import AgentBatch
from uav_firmware_sim.agent_core import AdvanceTo, AgentConfig, AgentCore, AgentTiming, Flight, FlyTo, TakeOff
from uav_firmware_sim.brain import StepInputs, init_agents, observe, onboard_transition, params_from_mission
from uav_firmware_sim.brain.sensing import measure_distance_m
from uav_firmware_sim.dialect import LOCATED_NAME, MEC_SYSID, mavlink_module

mav = mavlink_module()
SOUTH_OF_WALL = (30, 19)  # the easy map's wall is y 22..24, x 15..44; the leak is north of it at (30, 32)


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    return load_mission(write_easy_mission(tmp_path_factory.mktemp("agent_core")))


def decoded(msg, src: int = MEC_SYSID, compid: int = 191):
    """``msg`` as the vehicle decodes it off the wire from system ``src``."""
    return mav.MAVLink(None).parse_buffer(msg.pack(mav.MAVLink(None, srcSystem=src, srcComponent=compid)))[0]


class Rig:
    """One AgentCore with a fake clock (sim = wall seconds) and recording sinks."""

    def __init__(self, mission, mode: str, n: int = 3, start=(10, 10), lockstep: bool = False, sysid: int = 1,
                 draw_key=(7, 2, 0), join: bool = True, timing: AgentTiming = AgentTiming()):
        self.mission = mission
        self.T = float(mission.config.motion.iteration_s)
        self.t = 0.0
        self.sent: list = []
        self.acts: list = []
        cfg = AgentConfig(mode, n, sysid, 1, draw_key, lockstep, timing)
        self.core = AgentCore(cfg, mission, start, AgentBatch(immediate=True), self.sent.append, self._act,
                              now=lambda: self.t, wall=lambda: self.t)
        if join:
            self.core.on_tick(self.t, Flight(armed=True, hovering=True))
            self.acts.clear()

    def _act(self, cmd) -> None:
        self.acts.append(cmd)
        if isinstance(cmd, AdvanceTo):
            self.t = cmd.time_s

    def frame(self, msg, src: int = MEC_SYSID) -> list:
        """Deliver one frame; return the frames the core sent in answer."""
        self.sent.clear()
        self.core.on_frame(decoded(msg, src))
        return list(self.sent)

    def round_tick(self, k: int) -> list:
        if not self.core.cfg.lockstep:
            self.t = k * self.T
        return self.frame(mav.MAVLink_system_time_message(0, int(k * self.T * 1000)))

    def tick(self, t: float) -> list:
        self.sent.clear()
        self.t = t
        self.core.on_tick(t, Flight(armed=True, hovering=False))
        return list(self.sent)

    def gbest(self, k: int, cell, d_m: float = 1.0) -> list:
        c = self.mission.grid.center_m(np.asarray(cell))
        return self.frame(mav.MAVLink_swarm_gbest_message(1, 1, k, float(c[0]), float(c[1]), d_m, 0, 0,
                                                          float(c[0]), float(c[1])))

    def control(self, name: str, k: int, count: int = 0) -> list:
        return self.frame(mav.MAVLink_named_value_int_message(count, name.encode(), k))

    def last_fly(self) -> FlyTo:
        return [a for a in self.acts if isinstance(a, FlyTo)][-1]

    def cell_of(self, x_m: float, y_m: float) -> list:
        return self.mission.grid.cell_of(np.array([x_m, y_m])).tolist()


def types(frames) -> list[str]:
    return [m.get_type() for m in frames]


class Reference:
    """The same agent straight from the brain: what the batch engine computes for it."""

    def __init__(self, mission, start, draw_key=(7, 2, 0), may=True, stat=False):
        self.mission = mission
        self.params = params_from_mission(mission)
        self.draws = KeyedDraws(draw_key[0], np.int64(draw_key[1]), np.int64(draw_key[2]))
        self.state = init_agents(np.asarray(start), self.params.detour_slots)
        self.may, self.stat = may, stat

    def observe(self, k: int) -> float:
        m = self.mission
        d = measure_distance_m(self.state.pos, m.leak_cell, m.grid.resolution_m, m.config.sensor.distance_noise_m,
                               self.draws.at(k))
        self.state = observe(self.state, d, self.params)
        return float(d)

    def step(self, k: int, gbest=None, gbest_d: float = 1.0):
        s = self.state
        got = gbest is not None
        inputs = StepInputs(got_gbest=np.bool_(got), gbest=np.asarray(gbest if got else s.gbest, np.int64),
                            gbest_d=np.float64(gbest_d if got else s.gbest_d), may_request_assist=self.may,
                            stationary_on_failure=self.stat)
        self.state, out = onboard_transition(s, inputs, self.draws.at(k), self.params)
        return out


def test_joining_takes_off_then_guided_and_ignores_ticks_until_then(mission):
    rig = Rig(mission, "dt1", join=False)
    assert rig.round_tick(0) == [] and rig.core.round == -1  # not in the swarm yet: the tick is ignored
    rig.core.on_tick(0.0, Flight(armed=False, hovering=False))
    assert rig.acts == [TakeOff()] and not rig.core.started
    rig.core.on_tick(0.1, Flight(armed=True, hovering=False))  # climbing
    assert rig.acts == [TakeOff()]
    rig.core.on_tick(0.2, Flight(armed=True, hovering=True))
    c = mission.grid.center_m(np.array([10, 10]))
    assert rig.acts[-1] == FlyTo(float(c[0]), float(c[1])) and rig.core.started
    assert types(rig.round_tick(0)) == ["SWARM_STATE"]


def test_one_upload_per_round_and_gbest_gives_the_brains_pso_move(mission):
    rig, ref = Rig(mission, "dt1"), Reference(mission, (10, 10))
    for k in range(4):
        up = rig.round_tick(k)
        d = ref.observe(k)
        assert types(up) == ["SWARM_STATE"] and up[0].round == k and up[0].target_system == MEC_SYSID
        assert up[0].distance == pytest.approx(d, abs=1e-4)  # the batch engine's keyed sensor draw
        assert rig.cell_of(up[0].x, up[0].y) == ref.state.pos.tolist()
        assert rig.gbest(k, mission.leak_cell, 0.5) == []  # decided: nothing to send outside lockstep
        out = ref.step(k, mission.leak_cell, 0.5)
        assert rig.cell_of(rig.last_fly().x_m, rig.last_fly().y_m) == ref.state.pos.tolist()
        assert not bool(out.random_walk) and not rig.last_fly().on_detour  # a PSO move toward the gbest
    assert rig.core.counters["uploads"] == 4 and rig.core.counters["gbest_rx"] == 4
    assert rig.core.counters["moves"] >= 3
    assert rig.gbest(2, (1, 1)) == [] and rig.core.counters["gbest_rx"] == 4  # a stale round's GBEST: ignored


def test_gbest_lost_dt1_decides_alone_at_the_next_round(mission):
    rig, ref = Rig(mission, "dt1"), Reference(mission, (10, 10))
    rig.round_tick(0)
    ref.observe(0)
    rig.tick(0.9 * rig.T)
    assert rig.acts == [] and not rig.core.decided  # a downlink is lost only once the round is over
    up = rig.round_tick(1)  # round 1 starts: round 0 is decided without a downlink first
    out = ref.step(0)
    assert bool(out.random_walk) and bool(out.moved)  # no gbest yet: the random walk
    assert rig.cell_of(rig.acts[0].x_m, rig.acts[0].y_m) == ref.state.pos.tolist()
    assert types(up) == ["SWARM_STATE"] and up[0].round == 1
    assert rig.core.counters["decide_no_gbest"] == 1


def test_gbest_lost_dt2_retries_then_hovers(mission):
    rig = Rig(mission, "dt2", n=5)
    ref = Reference(mission, (10, 10), stat=True)
    assert rig.core.max_retries == 3  # n - 2
    rig.round_tick(0)
    ref.observe(0)
    assert rig.tick(0.5 * rig.T) == []
    retries = [m for t in (0.56, 0.6, 0.7, 0.8, 0.9) for m in rig.tick(t * rig.T)]
    assert types(retries) == ["SWARM_STATE"] * 3 and all(m.flags & mav.SWARM_STATE_FLAG_RETRY for m in retries)
    rig.round_tick(1)
    out = ref.step(0)
    assert not bool(out.moved)  # dt2: the exchange failed, hover this round
    assert rig.cell_of(rig.acts[0].x_m, rig.acts[0].y_m) == [10, 10]
    rig.tick(1.6 * rig.T)
    assert rig.gbest(1, mission.leak_cell) == [] and rig.core.decided  # the retry was answered
    assert rig.tick(1.7 * rig.T) == []  # nothing left to retry
    assert rig.core.counters["retries"] == 4


def test_mec_gone_dt1_goes_on_alone_dt2_holds_and_retries_then_the_next_tick_resyncs(mission):
    for mode in ("dt1", "dt2"):
        rig = Rig(mission, mode, n=4)
        rig.round_tick(0)
        rig.gbest(0, mission.leak_cell)
        for i in range(1, 150):  # 15 silent rounds of host ticks
            rig.tick(i * 0.1 * rig.T)
        c = rig.core.counters
        assert c["lost_ticks"] >= 13 and c["rounds"] >= 14 and rig.core.round >= 14
        if mode == "dt1":
            assert c["moves"] >= 8 and c["outage_holds"] == 0
        else:  # held once the outage is established (5 lost ticks), uploading with n-2 retries each round
            assert c["outage_holds"] >= 8 and c["retries"] >= 2 * 13 and c["moves"] <= 4
        assert c["uploads"] == c["rounds"]  # the agent keeps uploading to the silent MEC
        k = rig.core.round + 1
        assert types(rig.round_tick(k)) == ["SWARM_STATE"]  # the MEC is back: its tick starts round k
        rig.gbest(k, mission.leak_cell)
        assert rig.core.round == k and c["gbest_rx"] == 2 and rig.core.sched.lost_in_row == 0


def _trapped_rig(mission, mode="dt1"):
    """An agent south of the wall, told the gbest is the leak north of it, until it asks for help."""
    rig = Rig(mission, mode, start=SOUTH_OF_WALL)
    for k in range(30):
        up = rig.round_tick(k)
        if "SWARM_ASSIST_REQUEST" in types(up):
            return rig, k, up
        rig.gbest(k, mission.leak_cell)
    raise AssertionError("never trapped")


def test_trap_sends_an_assistance_request_and_waits_for_the_detour(mission):
    rig, k, up = _trapped_rig(mission)
    assert types(up) == ["SWARM_STATE", "SWARM_ASSIST_REQUEST"] and up[1].round == k
    assert up[0].flags & mav.SWARM_STATE_FLAG_TRAPPED
    assert rig.core.counters["assist"] == 1
    assert rig.gbest(k, mission.leak_cell) == [] and not rig.core.decided  # the detour mission comes too
    rig2 = Rig(mission, "rw1", start=SOUTH_OF_WALL)  # no obstacle twin: trapped agents walk instead
    for j in range(30):
        assert "SWARM_ASSIST_REQUEST" not in types(rig2.round_tick(j))
        rig2.gbest(j, mission.leak_cell)


def test_detour_mission_is_followed_waypoint_by_waypoint(mission):
    rig, k, _ = _trapped_rig(mission)
    rig.gbest(k, mission.leak_cell)
    pos = rig.core.state.pos
    cells = [pos + [-2, 0], pos + [-4, 0], pos + [-6, 0]]
    rig.acts.clear()
    rig.core.on_mission([mission.grid.center_m(c) for c in cells])  # the upload completed: decide now
    assert rig.core.decided and rig.core.counters["detours"] == 1
    flown = [rig.last_fly()]
    for j in (k + 1, k + 2):
        rig.round_tick(j)
        rig.gbest(j, mission.leak_cell)  # the detour goes first, gbest or not
        flown.append(rig.last_fly())
    assert [rig.cell_of(f.x_m, f.y_m) for f in flown] == [c.tolist() for c in cells]
    assert [f.on_detour for f in flown] == [True, True, False]  # AUTO may fly it; done after the last one
    up = rig.round_tick(k + 3)
    assert up[0].flags & mav.SWARM_STATE_FLAG_ON_DETOUR == 0


def test_a_detour_after_the_decision_is_followed_from_the_next_round(mission):
    rig = Rig(mission, "dt1")
    rig.round_tick(0)
    rig.gbest(0, mission.leak_cell)
    pos = rig.core.state.pos
    rig.core.on_mission([mission.grid.center_m(pos + [0, 2])])
    assert rig.core.counters["detours"] == 0
    rig.round_tick(1)
    rig.gbest(1, mission.leak_cell)
    assert rig.cell_of(rig.last_fly().x_m, rig.last_fly().y_m) == (pos + [0, 2]).tolist()
    assert rig.core.counters["detours"] == 1


def test_located_agent_beacons_and_holds(mission):
    rig = Rig(mission, "dt1", start=tuple(mission.leak_cell))
    up = rig.round_tick(0)
    assert types(up) == ["NAMED_VALUE_INT"] and up[0].name == LOCATED_NAME and up[0].value == 0
    assert rig.core.decided and rig.core.counters["uploads"] == 0 and rig.core.counters["moves"] == 0


def test_lockstep_advance_retry_end_and_done(mission):
    rig = Rig(mission, "dt2", n=4, lockstep=True)
    rig.tick(5.0)
    assert rig.sent == [] and rig.acts == []  # lockstep: no local schedule at all
    up = rig.round_tick(3)
    assert rig.acts == [AdvanceTo(3, 3 * rig.T)] and types(up) == ["SWARM_STATE"] and up[0].round == 3
    again = [m for _ in range(4) for m in rig.control("SW_RETRY", 3)]
    assert types(again) == ["SWARM_STATE"] * 2 and all(m.flags & mav.SWARM_STATE_FLAG_RETRY for m in again)
    assert rig.control("SW_END", 2) == []  # another round's control: ignored
    done = rig.control("SW_END", 3)
    assert types(done) == ["DEBUG_VECT"] and done[0].name == "SW_DONE" and done[0].time_usec == 3
    assert rig.cell_of(done[0].x, done[0].y) == rig.core.state.pos.tolist() and done[0].z == 0.0  # dt2 hovers
    assert rig.control("SW_END", 3) == [] and rig.control("SW_RETRY", 3) == []  # decided once
    rig.round_tick(4)
    assert types(rig.gbest(4, mission.leak_cell)) == ["DEBUG_VECT"]  # a GBEST decides at once
    dt1 = Rig(mission, "dt1", lockstep=True)
    dt1.round_tick(0)
    assert dt1.control("SW_RETRY", 0) == []  # dt1: no retries


def test_p2p_takes_the_best_peer_reading(mission):
    rig = Rig(mission, "p2p", n=3)
    out = rig.round_tick(0)
    assert sorted(m.target_system for m in out) == [2, 3] and rig.core.counters["p2p_tx"] == 2
    peer = lambda src, cell, d: rig.frame(mav.MAVLink_swarm_state_message(  # noqa: E731
        1, 1, 0, *mission.grid.center_m(np.array(cell)), d, 0.0, 0.0, d, 0), src=src)
    peer(3, (40, 40), 0.5)  # a round-0 copy from agent 2
    assert not rig.core.decided  # agent 1 not heard yet
    rig.frame(mav.MAVLink_swarm_state_message(1, 1, 1, *mission.grid.center_m(np.array([5, 5])), 0.2, 0, 0, 0.2, 0),
              src=2)  # agent 1's round-1 copy, early: kept for round 1
    assert not rig.core.decided
    peer(2, (20, 20), 3.0)
    assert rig.core.decided and rig.core.state.gbest.tolist() == [40, 40] and rig.core.state.gbest_d == 0.5
    rig.round_tick(1)
    assert not rig.core.decided
    rig.frame(mav.MAVLink_swarm_state_message(1, 1, 1, *mission.grid.center_m(np.array([6, 6])), 9.0, 0, 0, 9.0, 0),
              src=3)
    assert rig.core.decided and rig.core.state.gbest.tolist() == [5, 5]  # the early copy counted
    assert rig.core.counters["p2p_rx"] == 4


def test_p2p_lockstep_end_waits_for_the_delivered_copies(mission):
    rig = Rig(mission, "p2p", n=3, lockstep=True)
    rig.round_tick(0)
    assert rig.control("SW_END", 0, count=1) == []  # one copy is still on its way
    c = mission.grid.center_m(np.array([30, 30]))
    done = rig.frame(mav.MAVLink_swarm_state_message(1, 1, 0, *c, 1.0, *c, 1.0, 0), src=2)
    assert types(done) == ["DEBUG_VECT"]
    assert rig.core.state.gbest.tolist() == [30, 30]  # the peer's 1.0 m beats the agent's own reading


def test_frames_the_agent_does_not_own(mission):
    rig = Rig(mission, "dt1")
    assert rig.core.on_frame(decoded(mav.MAVLink_named_value_int_message(0, b"SW_END", 0))) is False  # not lockstep
    assert rig.core.on_frame(decoded(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))) is False
    rig.round_tick(0)
    assert rig.core.on_frame(decoded(mav.MAVLink_swarm_gbest_message(1, 1, 0, 1, 1, 1, 0, 0, 1, 1), src=9))
    assert not rig.core.decided  # a SWARM_GBEST not from the MEC is the agent's but ignored


def test_never_hearing_the_mec_the_agent_runs_rounds_on_its_own_clock(mission):
    rig = Rig(mission, "dt1")  # joined at wall 0 s
    assert rig.tick(3.9 * rig.T) == [] and rig.core.round == -1
    rig.tick(4.0 * rig.T)  # 4 s unsynced (AgentTiming.unsynced_start_wall_s): the local schedule starts
    up = rig.tick(4.5 * rig.T)  # half an iteration late: round 0 "lost", started locally
    assert types(up) == ["SWARM_STATE"] and up[0].round == 0
    up = rig.tick(5.5 * rig.T)
    assert types(up) == ["SWARM_STATE"] and up[0].round == 1 and rig.core.counters["decide_no_gbest"] == 1


@pytest.mark.parametrize("mode", ["dt1", "dt2", "p2p"])
def test_idle_ticks_skipped_change_nothing(mission, mode):
    """``idle_before_s``: the ticks a waiting agent skips are ticks that would have done nothing.
    Two agents get the same frames and 50 Hz ticks (gbests, lost round ticks, retries in dt2);
    one never skips (its cache cleared before every tick): the frames, the counters and the
    state come out the same, and the other did skip ticks."""
    rigs = [Rig(mission, mode), Rig(mission, mode)]
    skipped = 0
    for k in range(6):
        for r in rigs:
            if k not in (2, 3):  # rounds 2 and 3: the MEC's tick lost, the agents start them locally
                r.round_tick(k)
        sent = [[], []]
        for step in range(1, 50):
            t = (k + step / 50) * rigs[0].T
            if step == 10 and k != 4 and mode != "p2p":  # round 4: no downlink (dt2 retries)
                for i, r in enumerate(rigs):
                    sent[i] += r.gbest(k, (12, 12))
            rigs[1].core.idle_before_s = -np.inf
            skipped += t < rigs[0].core.idle_before_s
            for i, r in enumerate(rigs):
                sent[i] += [(m.get_type(), m.to_dict()) for m in r.tick(t)]
        assert [str(s) for s in sent[0]] == [str(s) for s in sent[1]], k
    a, b = rigs[0].core, rigs[1].core
    assert a.counters == b.counters and a.round == b.round and a.decided == b.decided
    assert all(np.array_equal(getattr(a.state, f), getattr(b.state, f)) for f in vars(a.state))
    assert skipped > 100 and a.counters["lost_ticks"] >= 2
