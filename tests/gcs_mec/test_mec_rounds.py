"""The MEC's sans-IO round core (gcs_mec.mec.rounds.MecRounds) driven by hand: decoded MAVLink
frames (packed and parsed by pymavlink, no sockets), emulator records as dicts, a fake clock."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_mec.mec import messages as m
from gcs_mec.mec.endpoint import EndpointStats
from gcs_mec.mec.rounds import MecRounds, RoundOutput
from gcs_mec.mec.runtime import Heartbeat
from gcs_mec.mec.support import CoordinatorConfig
from missions import load_mission
from mission_helpers import write_easy_mission
from uav_firmware_sim.vehicle.modes import base_mode, custom_mode

mav = m.mav
ADDR = ("127.0.0.1", 9000)


class Clock:
    """Fake MEC clock: sim and wall time advance only when the test says so."""

    speedup = 10.0

    def __init__(self):
        self.sim = 0.0
        self.wall = 1000.0

    def sim_s(self):
        return self.sim

    def wall_s(self):
        return self.wall


class Out(RoundOutput):
    def __init__(self):
        self.events, self.detours = [], []

    def event(self, round_, t_sim_s, text, level):
        self.events.append((round_, text, level))

    def detour(self, sysid, round_, t_sim_s, track_m, items):
        self.detours.append((sysid, round_, len(items)))


class Planner:
    """Stands in for DetourPlanner: a straight line of cells to the goal (the planner has its own tests)."""

    def __init__(self):
        self.calls = 0

    def plan(self, start, goal):
        self.calls += 1
        return np.linspace(start, goal, 4).round().astype(np.int64)


_packers: dict[int, object] = {}
_parser = mav.MAVLink(None)


def frame(sysid, msg):
    """``msg`` as the MEC receives it from ``sysid``: packed, then decoded by pymavlink."""
    packer = _packers.setdefault(sysid, mav.MAVLink(None, srcSystem=sysid, srcComponent=1))
    return _parser.parse_buffer(msg.pack(packer))[0]


def heartbeat(mode="OFFBOARD"):
    return mav.MAVLink_heartbeat_message(2, 12, base_mode(mode), custom_mode(mode), 4, 3)


def upload(k, xy, d, flags=0):
    return mav.MAVLink_swarm_state_message(m.MEC_SYSID, 0, k, xy[0], xy[1], d, xy[0], xy[1], d, flags)


def sent(log, name):
    return [s for s, msg in log if msg.get_type() == name]


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    return load_mission(write_easy_mission(tmp_path_factory.mktemp("rounds")))


def make(mission, mode="dt1", lockstep=False, planner=None):
    log, clock, out = [], Clock(), Out()
    cfg = CoordinatorConfig(mode=mode, sysids=(1, 2, 3), iteration_s=1.0, max_iterations=50, threshold=0.9,
                            radius_m=6.0, altitude_m=10.0, lockstep=lockstep)
    stats = EndpointStats()

    def send(sysid, msg):  # what the endpoint counts for the UL/DL totals
        log.append((sysid, msg))
        stats.tx_by_type[msg.get_type()] += 1
        return True

    core = MecRounds(mission, cfg, send, clock, stats, planner=planner, out=out)
    for s in (1, 2, 3):
        core.on_frame(frame(s, heartbeat()), ADDR)
    return core, log, clock, out


def test_vehicles_join_by_heartbeat_and_report_ready(mission):
    core, _, _, out = make(mission)
    assert core.ready_sysids() == {1, 2, 3}
    assert [e[1] for e in out.events] == ["vehicle 1 joined", "vehicle 2 joined", "vehicle 3 joined"]
    core.on_frame(frame(9, upload(0, (1.0, 1.0), 5.0)), ADDR)  # no HEARTBEAT first: dropped, counted
    assert core.registry.dropped["no_heartbeat"] == 1 and 9 not in core.registry


def test_a_round_closes_once_everyone_reported_and_answers_each_upload(mission):
    core, log, clock, _ = make(mission)
    assert core.schedule(0) == 0
    core.start_round()
    assert sorted(sent(log, "SYSTEM_TIME")) == [1, 2, 3]
    cells = {1: (10.5, 10.5, 20.0), 2: (20.5, 12.5, 8.0), 3: (40.5, 10.5, 15.0)}
    for s, (x, y, d) in cells.items():
        core.on_frame(frame(s, upload(0, (x, y), d)), ADDR)
    assert core.advance() == pytest.approx(1.0)  # closed at once: the next tick is the round's end
    gbest = [msg for s, msg in log if msg.get_type() == "SWARM_GBEST"]
    assert sorted(msg.target_system for msg in gbest) == [1, 2, 3]
    assert all((g.x, g.y, g.distance) == (20.5, 12.5, 8.0) for g in gbest)  # the best upload's cell centre
    clock.sim = 1.0
    assert core.advance() is None
    sc, status = core.finish_round({})
    assert status["round"] == 0 and status["reports"] == 3 and status["dl_tx"] == 3 and status["close_s"] == 0.0
    assert sc.scored_round == -1  # round 0's uploads carry the spawn positions


def test_collection_closes_at_its_deadline_and_a_late_upload_is_answered_at_once(mission):
    core, log, clock, _ = make(mission)
    core.schedule(0)
    core.start_round()
    core.on_frame(frame(1, upload(0, (10.5, 10.5), 20.0)), ADDR)
    assert core.advance() == pytest.approx(0.5) and not sent(log, "SWARM_GBEST")
    clock.sim = 0.5
    core.advance()
    assert sent(log, "SWARM_GBEST") == [1]
    clock.sim = 0.7
    core.on_frame(frame(3, upload(0, (40.5, 10.5), 2.0)), ADDR)  # after the close: folded in and answered
    core.on_frame(frame(2, upload(0, (20.5, 12.5), 8.0)), ADDR)  # ... with the others of the same batch of frames
    assert not sent(log, "SWARM_GBEST")[1:]
    core.advance()  # the shell's tick after each batch of frames: one fold for the batch
    assert sent(log, "SWARM_GBEST") == [1, 2, 3]
    assert log[-1][1].distance == 2.0 and log[-2][1].distance == 2.0 and core.fusion.gbest_d == 2.0


def test_early_and_late_uploads(mission):
    core, log, clock, _ = make(mission)
    core.schedule(0)
    core.start_round()
    core.on_frame(frame(2, upload(1, (20.5, 12.5), 8.0)), ADDR)  # round 1's upload during round 0: kept
    assert core.totals.msgs_by_type["early_SWARM_STATE"] == 1
    clock.sim = 1.0
    core.finish_round({})
    assert core.schedule(1) == 1
    core.start_round()
    assert core.rnd.reports.keys() == {2}  # replayed at the round's start
    clock.sim = 1.5
    core.advance()
    core.on_frame(frame(3, upload(0, (40.5, 10.5), 15.0)), ADDR)  # one round late: the best-so-far, no sync
    assert core.totals.msgs_by_type["late_SWARM_STATE"] == 1 and log[-1][0] == 3 and log[-1][1].round == 0
    assert 3 not in core.rnd.reports


def test_a_stalled_mec_skips_to_the_current_round(mission):
    core, _, clock, _ = make(mission)
    core.schedule(0)
    clock.sim = 3.6  # round 1 is due at 1.0: the vehicles ran rounds 1 and 2 on their own
    assert core.schedule(1) == 3 and core.totals.rounds_skipped == 2
    assert core.rnd.lag_s == pytest.approx(0.6) and core.rnd.t0_s == 3.0


def test_assistance_request_plans_a_detour_and_uploads_it_with_the_mission_protocol(mission):
    planner = Planner()
    core, log, clock, out = make(mission, planner=planner)
    core.schedule(0)
    core.start_round()
    core.on_frame(frame(1, upload(0, (30.5, 20.5), 3.0, m.FLAG_TRAPPED)), ADDR)
    core.on_frame(frame(2, upload(0, (10.5, 40.5), 9.0)), ADDR)
    core.on_frame(frame(3, upload(0, (50.5, 40.5), 9.5)), ADDR)
    core.advance()
    core.on_frame(frame(1, mav.MAVLink_swarm_assist_request_message(m.MEC_SYSID, 0, 0, 30.5, 20.5, 30.5, 30.5, 1)), ADDR)
    assert planner.calls == 1 and out.detours == [(1, 0, 4)] and sent(log, "MISSION_COUNT") == [1]
    for seq in range(4):
        core.on_frame(frame(1, mav.MAVLink_mission_request_int_message(m.MEC_SYSID, 0, seq)), ADDR)
    assert [msg.seq for s, msg in log if msg.get_type() == "MISSION_ITEM_INT"] == [0, 1, 2, 3]
    core.on_frame(frame(1, mav.MAVLink_swarm_assist_request_message(m.MEC_SYSID, 0, 0, 30.5, 20.5, 30.5, 30.5, 1)), ADDR)
    assert core.totals.detours_busy == 1 and planner.calls == 1  # its upload is still running
    core.on_frame(frame(1, mav.MAVLink_mission_ack_message(m.MEC_SYSID, 0, m.MISSION_ACCEPTED)), ADDR)
    assert sent(log, "COMMAND_LONG") == [1] and core.totals.detours == 1
    assert "vehicle 1: detour of 4 waypoints accepted (round 0)" in [e[1] for e in out.events]


class BuildingPlanner(Planner):
    """A planner whose roadmap is still being built in the background (``ready()`` False)."""

    def __init__(self):
        super().__init__()
        self.built = False

    def ready(self):
        return self.built


def _assist(sysid, k, xy=(30.5, 20.5)):
    return frame(sysid, mav.MAVLink_swarm_assist_request_message(m.MEC_SYSID, 0, k, *xy, 30.5, 30.5, 1))


def test_real_time_rounds_never_wait_for_a_planner_still_building_its_roadmap(mission):
    """A detour request while the roadmap is still being built is not planned (counted, logged
    once) instead of blocking the round loop until the build ends (seconds under load, while the
    vehicles ran those rounds alone); once the planner is ready the next request is planned."""
    planner = BuildingPlanner()
    core, log, clock, out = make(mission, planner=planner)
    for k in (0, 1):
        clock.sim = float(k)
        core.schedule(k)
        core.start_round()
        for s in (1, 2, 3):
            core.on_frame(frame(s, upload(k, (10.5 + 10 * s, 20.5), 9.0 - s, m.FLAG_TRAPPED if s == 1 else 0)), ADDR)
        core.advance()
        core.on_frame(_assist(1, k), ADDR)
        if k == 0:
            assert planner.calls == 0 and sent(log, "MISSION_COUNT") == [] and core.totals.detours_unready == 1
            assert [e for e in out.events if "still building" in e[1]][0][2] == "WARN"
            planner.built = True
        clock.sim = k + 1.0
        core.finish_round({})
    assert planner.calls == 1 and sent(log, "MISSION_COUNT") == [1] and core.totals.detours_unready == 1


def test_lockstep_rounds_wait_for_the_planner_their_detours_are_the_batch_engines(mission):
    planner = BuildingPlanner()
    core, log, clock, _ = make(mission, lockstep=True, planner=planner)
    core.schedule(0)
    core.start_round()
    for s in (1, 2, 3):
        core.on_frame(frame(s, upload(0, (10.5 + 10 * s, 20.5), 9.0 - s)), ADDR)
    core.on_frame(_assist(1, 0), ADDR)
    core.on_record({"dir": "down", "sysid": 1, "msg": "SWARM_GBEST", "delivered": True})
    assert planner.calls == 1 and sent(log, "MISSION_COUNT") == [1] and core.totals.detours_unready == 0


def test_the_background_planner_is_ready_once_built_with_the_first_querys_kernel_loaded(mission, monkeypatch):
    """gcs_mec.mec.runtime.Planner: ``ready()`` is False while the build thread runs; the build
    also loads the compiled segment test the first query needs (numba import + kernel load,
    0.3-1.3 s of CPU the round loop would otherwise pay at the first detour)."""
    import threading

    import gcs_mec.planner
    from gcs_mec.mec.runtime import Planner as BackgroundPlanner
    from uav_firmware_sim.brain import _jit

    release = threading.Event()

    def slow_build(grid, cfg, v_max_cells):
        release.wait(10)
        return Planner()

    monkeypatch.setattr(gcs_mec.planner, "make_planner", slow_build)
    bp = BackgroundPlanner(mission, background=True)
    assert not bp.ready()
    release.set()
    bp.join(10)
    assert bp.ready() and bp.plan(np.array([1, 1]), np.array([5, 5])).shape == (4, 2)
    if _jit.AVAILABLE:
        assert _jit._kernel is not None and _jit._kernel.signatures  # compiled (or loaded from cache)


def test_an_unanswered_upload_times_out_on_the_wall_clock(mission):
    core, log, clock, out = make(mission, planner=Planner())
    core.schedule(0)
    core.start_round()
    for s in (1, 2, 3):
        core.on_frame(frame(s, upload(0, (10.5 + 10 * s, 20.5), 9.0 - s)), ADDR)
    core.advance()
    core.on_frame(frame(2, mav.MAVLink_swarm_assist_request_message(m.MEC_SYSID, 0, 0, 30.5, 20.5, 30.5, 30.5, 1)), ADDR)
    for _ in range(6):
        clock.wall += 0.3
        core.poll_timers()
    assert len(sent(log, "MISSION_COUNT")) == 6  # the first and 5 resends
    assert core.totals.detour_failures == 1 and out.events[-1][1] == "vehicle 2: detour upload failed (timeout)"


def test_a_silent_vehicle_times_out_and_is_not_expected(mission):
    core, log, clock, out = make(mission)
    clock.wall += 4.0
    for s in (1, 2):
        core.on_frame(frame(s, heartbeat()), ADDR)
    clock.wall += 2.0  # vehicle 3 silent for 6 s (time-out 5 s)
    core.poll_timers()
    assert core.lost_sysids() == {3} and core.roster.events[-1]["event"] == "timed_out"
    core.schedule(0)
    core.start_round()
    assert sorted(sent(log, "SYSTEM_TIME")) == [1, 2]
    for s in (1, 2):
        core.on_frame(frame(s, upload(0, (10.5 * s, 20.5), 9.0)), ADDR)
    core.advance()
    assert core.rnd.closed  # everyone still alive reported
    assert core.finish_round({})[1]["lost"] == 1


def test_lockstep_round_settles_on_records_and_done_frames(mission):
    core, log, clock, _ = make(mission, mode="dt2", lockstep=True)
    core.schedule(4)
    core.start_round()
    assert core.rnd.t0_s == 4.0 and sorted(sent(log, "SYSTEM_TIME")) == [1, 2, 3]
    core.on_record({"dir": "up", "sysid": 3, "msg": "SWARM_STATE", "delivered": False})
    assert [(s, msg.get_type(), msg.name) for s, msg in log[-1:]] == [(3, "NAMED_VALUE_INT", m.RETRY_NAME)]
    for s in (1, 2, 3):
        core.on_frame(frame(s, upload(4, (10.5 * s, 20.5), 9.0 + s)), ADDR)
    assert sent(log, "SWARM_GBEST") == [1, 2, 3]  # the ledger closed the collection
    for s in (1, 2, 3):
        core.on_record({"dir": "down", "sysid": s, "msg": "SWARM_GBEST", "delivered": True})
    assert core.advance() == float("inf")  # waits for events only
    for s in (1, 2, 3):
        core.on_frame(frame(s, mav.MAVLink_debug_vect_message(m.DONE_NAME.encode(), 4, 10.5 * s, 21.5, 1.0)), ADDR)
    assert core.advance() is None
    sc, status = core.finish_round({})
    assert sc.scored_round == 4 and sc.moves == 3 and status["close_s"] == 0.0 and core.rnd.ledger is None
    assert core.totals.drops == 1 and core.totals.datagrams == 4


def test_heartbeat_is_due_once_per_period():
    hb, sent_to = Heartbeat(1.0), []
    assert hb.beat(10.0, lambda s, msg: sent_to.append((s, msg.get_type())), [1, 2])
    assert not hb.beat(10.9, lambda s, msg: sent_to.append(s), [1, 2])
    assert hb.due(11.0) and not hb.due(11.5)
    assert sent_to == [(1, "HEARTBEAT"), (2, "HEARTBEAT")]


def test_record_batches_are_counted_in_columns_as_record_by_record():
    """``RunTotals.count_records`` on an emulator batch (columns) gives the counts of its records:
    datagrams, messages by type, drops by (direction, message), p2p copies and their sender legs."""
    from link_emulator.emulator.packets import FIELDS, rows_of

    from gcs_mec.mec.support import RunTotals, record_columns

    rows = [(1.0, "up", 1, None, "SWARM_STATE", True, 0.01, 60, 0.1, None),
            (1.1, "up", 2, None, "SWARM_STATE", False, None, 60, 0.1, None),
            (1.2, "down", 2, None, "SWARM_GBEST", False, None, 50, 0.1, None),
            (1.3, "peer", 3, 4, "SWARM_STATE", False, None, 60, 0.1, True),  # sender leg through, receiver's lost
            (1.4, "peer", 4, 3, "SWARM_STATE", True, 0.02, 60, 0.1, None),
            (1.5, "peer", 4, 5, "HEARTBEAT", None, None, 20, 0.1, None)]  # delivered None: not delivered
    cols = {**{name: list(col) for name, col in zip(FIELDS, zip(*rows))}, "n": len(rows)}
    batch, one_by_one = RunTotals(), RunTotals()
    batch.count_records(cols)
    for rec in rows_of(cols):
        one_by_one.count_records(record_columns(rec))
    assert batch == one_by_one
    assert (batch.datagrams, batch.drops, batch.peer_tx, batch.peer_ok, batch.peer_ul_ok) == (6, 4, 2, 1, 2)
    assert batch.msgs_by_type == {"SWARM_STATE": 4, "SWARM_GBEST": 1, "HEARTBEAT": 1}
    assert batch.drops_by == {("up", "SWARM_STATE"): 1, ("down", "SWARM_GBEST"): 1, ("peer", "SWARM_STATE"): 1,
                              ("peer", "HEARTBEAT"): 1}
    assert record_columns({"dir": "up", "sysid": 1})["delivered"] == [True]  # a record without the field: delivered
