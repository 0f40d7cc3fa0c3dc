"""Each onboard profile switch changes what it claims to change (docs/study.md, "Profiles")."""

from dataclasses import replace

import numpy as np

from missions.grid import OccupancyGrid
from uav_firmware_sim.brain import BrainParams, StepInputs, init_agents, observe, onboard_transition
from uav_firmware_sim.brain.pso import pso_velocity


def _params(occ=None, **kw):
    occ = np.zeros((60, 60), dtype=bool) if occ is None else occ
    return BrainParams(grid=OccupancyGrid(occ, 1.0, (0.0, 0.0)), v_max_cells=5.0, located_d_m=0.5,
                       gbest_region_cells=0.5, **kw)


def _no_gbest(n):
    return StepInputs(got_gbest=np.zeros(n, bool), gbest=np.zeros((n, 2), np.int64), gbest_d=np.full(n, np.inf))


def _mean_turn_cos(walk: str) -> float:
    """Mean cosine between successive steps of wandering agents (no gbest) on an open map."""
    p = _params(np.zeros((200, 200), dtype=bool), random_walk=walk)
    rng = np.random.default_rng(3)
    s = init_agents(np.tile([[100, 100]], (200, 1)))
    steps = []
    for _ in range(8):
        s = observe(s, np.full(200, 50.0), p)
        s2, _ = onboard_transition(s, _no_gbest(200), rng, p)
        steps.append((s2.pos - s.pos).astype(float))
        s = s2
    a, b = np.array(steps[:-1]), np.array(steps[1:])
    return float(((a * b).sum(-1) / np.maximum(np.hypot(a[..., 0], a[..., 1]) * np.hypot(b[..., 0], b[..., 1]), 1e-9)).mean())


def test_random_walk_switch_removes_heading_memory():
    assert _mean_turn_cos("correlated") > 0.9  # keeps its heading while the step stays valid
    assert abs(_mean_turn_cos("independent")) < 0.2  # the paper's walk: no memory of the last step


def test_assist_after_one_trap_vs_two():
    occ = np.zeros((60, 60), dtype=bool)
    occ[:, 33:36] = True  # a wall east of the agent; gbest beyond it
    n = 1
    for after, expect in ((1, True), (2, False)):
        p = _params(occ, assist_after_traps=after, perturbation_cells=0.0, w=0.0, r_low=1.0 - 1e-9)
        s = observe(init_agents(np.array([[31, 30]])), np.array([20.0]), p)
        inp = StepInputs(got_gbest=np.ones(n, bool), gbest=np.array([[50, 30]]), gbest_d=np.zeros(n),
                         may_request_assist=True)
        _, out = onboard_transition(s, inp, np.random.default_rng(0), p)
        assert bool(out.trap[0]) and bool(out.assist_request[0]) is expect


def test_hover_every_failure_vs_not_twice():
    for every, expect_hold in ((True, True), (False, False)):
        p = _params(hover_every_failure=every)
        s = observe(init_agents(np.tile([[30, 30]], (50, 1))), np.full(50, 40.0), p)
        s = replace(s, hovered=np.ones(50, bool))  # it already hovered last round
        inp = replace(_no_gbest(50), stationary_on_failure=True)
        s2, out = onboard_transition(s, inp, np.random.default_rng(1), p)
        assert (not out.moved.any()) is expect_hold
        assert bool(s2.hovered.all()) is expect_hold


def test_r_range_switch_allows_repulsion():
    """r ~ U[-1, 1] (the paper) can push an agent away from gbest; U[0, 1] never does."""
    pos = np.tile([[10, 10]], (2000, 1))
    gbest = np.tile([[20, 10]], (2000, 1))
    for r_low, any_back in ((-1.0, True), (0.0, False)):
        p = _params(w=0.0, perturbation_cells=0.0, r_low=r_low)
        v = pso_velocity(pos, np.zeros((2000, 2)), pos, gbest, p, np.random.default_rng(2))
        assert bool((v[:, 0] < 0).any()) is any_back
