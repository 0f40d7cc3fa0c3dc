import numpy as np
import pytest

from missions.grid import OccupancyGrid
from uav_firmware_sim.brain import BrainParams, StepInputs, init_agents, observe, onboard_transition
from uav_firmware_sim.brain.validation import trap


def _grid():
    occ = np.zeros((20, 20), dtype=bool)
    occ[0:16, 10] = True
    return OccupancyGrid(occ, 1.0, (0.0, 0.0))


def _params(**kw):
    return BrainParams(grid=_grid(), v_max_cells=4.0, located_d_m=0.5, gbest_region_cells=0.5, **kw)


def test_pbest_keeps_minimum_reading():
    p = _params()
    s = init_agents(np.array([[1, 1], [2, 2]]))
    s = observe(s, np.array([5.0, 7.0]), p)
    s = s.__class__(**{**s.__dict__, "pos": np.array([[3, 3], [4, 4]])})
    s = observe(s, np.array([6.0, 2.0]), p)
    assert s.pbest.tolist() == [[1, 1], [4, 4]]
    assert s.pbest_d.tolist() == [5.0, 2.0]


@pytest.mark.parametrize("assist,stationary", [(True, False), (False, False), (False, True)])
def test_moves_are_always_valid(assist, stationary):
    p = _params()
    rng = np.random.default_rng(0)
    free = np.argwhere(~p.grid.occupied)[:, ::-1]
    s = init_agents(free[rng.integers(len(free), size=64)])
    goal = np.array([18, 2])
    for t in range(40):
        s = observe(s, np.hypot(*(s.pos - goal).T.astype(float)), p)
        got = rng.random(64) < 0.7
        inp = StepInputs(got_gbest=got, gbest=np.broadcast_to(goal, (64, 2)), gbest_d=np.zeros(64),
                         may_request_assist=assist, stationary_on_failure=stationary)
        old, prev_hovered, prev_following = s.pos, s.hovered, s.detour_len > 0
        s, out = onboard_transition(s, inp, rng, p)
        assert not np.any(trap(p.grid, old, s.pos) & out.moved)
        step = s.pos - old
        assert np.all(np.hypot(step[:, 0], step[:, 1]) <= p.v_max_cells + 1e-9)
        if stationary:  # hover on a failed exchange, but never two rounds running
            must_hover = ~got & ~prev_hovered & ~prev_following & ~s.located
            assert not np.any(out.moved & must_hover)
            assert np.array_equal(s.hovered, must_hover)
            assert not np.any(s.hovered & prev_hovered)
        assert np.all(out.assist_request <= (out.trap & got)) if assist else not out.assist_request.any()


def test_trap_requests_assistance_and_follows_detour():
    p = _params(c1=0.0, r_low=1.0, r_high=1.000001, perturbation_cells=0.0, w=0.0, assist_after_traps=1)
    s = observe(init_agents(np.array([[8, 5]])), np.array([50.0]), p)
    inp = StepInputs(got_gbest=np.array([True]), gbest=np.array([[12, 5]]), gbest_d=np.array([0.0]), may_request_assist=True)
    s, out = onboard_transition(s, inp, np.random.default_rng(0), p)
    assert out.trap.tolist() == [True] and out.assist_request.tolist() == [True]
    assert s.pos.tolist() == [[9, 5]]  # repaired: shrunk along the line, in front of the wall
    detour = np.zeros((1, 32, 2), dtype=np.int64)
    wps = [[9, 9], [9, 13], [9, 16], [11, 16], [12, 13]]
    detour[0, : len(wps)] = wps
    inp2 = StepInputs(got_gbest=np.array([False]), gbest=np.array([[12, 5]]), gbest_d=np.array([0.0]),
                      detour=detour, detour_len=np.array([len(wps)]), may_request_assist=True)
    seen = []
    for _ in range(len(wps)):
        s, out = onboard_transition(s, inp2, np.random.default_rng(1), p)
        inp2 = StepInputs(got_gbest=np.array([False]), gbest=np.array([[12, 5]]), gbest_d=np.array([0.0]), may_request_assist=True)
        seen.append(s.pos[0].tolist())
    assert seen == wps
    assert s.detour_len.tolist() == [0]


def test_located_agents_hold():
    p = _params()
    s = observe(init_agents(np.array([[3, 3]])), np.array([0.1]), p)
    inp = StepInputs(got_gbest=np.array([True]), gbest=np.array([[15, 15]]), gbest_d=np.array([0.0]))
    s2, out = onboard_transition(s, inp, np.random.default_rng(0), p)
    assert s2.pos.tolist() == [[3, 3]] and not out.moved.any()


class _Rows:
    """Generator stand-in that hands out row i of pre-drawn batch uniforms (same draws)."""

    def __init__(self, draws, i=None):
        self.draws, self.i, self.k = draws, i, 0

    def random(self, size=None):
        d = self.draws[self.k]
        self.k += 1
        return d if self.i is None else d[self.i]


@pytest.mark.parametrize("got", [True, False])
def test_single_agent_equals_batch_row(got):
    p = _params(assist_after_traps=1)
    rng = np.random.default_rng(9)
    free = np.argwhere(~p.grid.occupied)[:, ::-1]
    n = 16
    s = observe(init_agents(free[rng.integers(len(free), size=n)]), rng.uniform(5, 30, n), p)
    gb = np.array([18, 3])
    inp = StepInputs(got_gbest=np.full(n, got), gbest=np.broadcast_to(gb, (n, 2)), gbest_d=np.zeros(n), may_request_assist=True)
    draws = [rng.random((n, 6)), rng.random((n, p.rw_candidates, 2))]
    sb, ob = onboard_transition(s, inp, _Rows(draws), p)
    for i in range(n):
        si = s.__class__(**{k: v[i] for k, v in s.__dict__.items()})
        ii = StepInputs(got_gbest=np.bool_(got), gbest=gb, gbest_d=np.float64(0.0), may_request_assist=True)
        s1, o1 = onboard_transition(si, ii, _Rows(draws, i), p)
        assert s1.pos.shape == (2,) and s1.pos.tolist() == sb.pos[i].tolist()
        assert bool(o1.trap) == bool(ob.trap[i]) and bool(o1.assist_request) == bool(ob.assist_request[i])
        assert np.allclose(s1.vel, sb.vel[i])
