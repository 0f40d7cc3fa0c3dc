"""Coordinator round clock and external-vehicle twin slots, in-process with a fake clock and endpoint."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_mec.mec import messages as m
from gcs_mec.mec.coordinator import Coordinator, CoordinatorConfig, MecClock
from gcs_mec.mec.endpoint import EndpointStats
from gcs_mec.mec.lockstep import LockstepStall
from missions import load_mission
from sitl_helpers import write_easy_mission


class _Time:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


class _Endpoint:
    """No vehicles: poll only lets the fake time pass."""

    def __init__(self, clock: _Time):
        self.clock = clock
        self.stats = EndpointStats()

    def poll(self, timeout_s):
        self.clock.t += max(timeout_s, 1e-4)
        return []

    def send(self, sysid, msg):
        return True


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    return load_mission(write_easy_mission(tmp_path_factory.mktemp("coord")))


def _coord(mission, external_slots=0, lockstep=False):
    t = _Time()
    cfg = CoordinatorConfig(mode="dt1", sysids=(1, 2, 3), iteration_s=1.0, max_iterations=50, threshold=0.9,
                            radius_m=10.0, altitude_m=10.0, external_slots=external_slots, lockstep=lockstep)
    return Coordinator(mission, cfg, _Endpoint(t), MecClock(10.0, mono=t)), t


def test_a_stalled_mec_skips_to_the_current_round(mission):
    c, t = _coord(mission)
    c.run_round(0)
    c.run_round(1)
    assert c.round == 1 and c.totals.rounds_skipped == 0 and abs(c.lag_s) < 0.05
    t.t += 0.32  # the MEC was starved for 3.2 rounds (speedup 10): rounds 2..4 ran on the vehicles' clocks
    c.run_round(2)
    assert c.round == 5 and c.totals.rounds_skipped == 3
    assert 0.0 <= c.lag_s < 1.0
    t.t += 0.03  # a short overrun (0.3 round) only delays the round
    c.run_round(6)
    assert c.round == 6 and c.totals.rounds_skipped == 3


def test_external_reports_take_twin_slots_and_share_the_gbest(mission):
    c, _ = _coord(mission, external_slots=2)
    g = mission.grid

    def rep(sysid, xy, d):
        return m.StateReport(sysid, 0, xy[0], xy[1], d, xy[0], xy[1], d, 0)

    cell, d, has = c.external_gbest(rep(40, (10.5, 50.5), 12.0))
    assert has and d == 12.0 and np.array_equal(cell, g.cell_of(np.array([10.5, 50.5])))
    cell, d, has = c.external_gbest(rep(41, (28.5, 30.5), 2.5))
    assert has and d == 2.5 and np.array_equal(cell, g.cell_of(np.array([28.5, 30.5])))
    assert c.slots == {40: 3, 41: 4}
    cell, d, has = c.external_gbest(rep(42, (50.5, 50.5), 0.1))  # no slot left: flies the gbest, not folded in
    assert c.slots[42] == -1 and d == 2.5 and c.totals.external_reports == 2


def test_a_lockstep_round_that_makes_no_progress_stalls_with_what_it_waits_for(mission):
    c, _ = _coord(mission, lockstep=True)
    c.stall_wall_s = 0.05
    c.registry.seen(2, ("127.0.0.1", 9002), c.clock.wall_s(), m.mav.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3))
    with pytest.raises(LockstepStall, match=r"lockstep round 4: .* waiting for \{2: 'ul'\}"):
        c.run_round(4)
