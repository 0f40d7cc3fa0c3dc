"""The compiled onboard transition (brain/_jit_step.py) equals the numpy reference bit for bit."""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np
import pytest

from missions.draws import KeyedDraws, undrawn
from missions.grid import OccupancyGrid
from uav_firmware_sim.brain import BrainParams, StepInputs, init_agents, observe, onboard_transition
from uav_firmware_sim.brain import _jit, _jit_step

pytestmark = pytest.mark.skipif(not _jit.AVAILABLE, reason="numba not installed")


def _grid() -> OccupancyGrid:
    rng = np.random.default_rng(5)
    occ = rng.random((60, 80)) < 0.08
    occ[10:50, 40] = True
    occ[30, 5:40] = True
    return OccupancyGrid(occ, 1.0, (0.0, 0.0))


def _random_state(p: BrainParams, shape: tuple, rng: np.random.Generator):
    """Agents in every branch: located, following (valid and invalid waypoints), hovered,
    exploring, with and without gbest / heading, trapped before."""
    g = p.grid
    free = np.argwhere(~g.occupied)[:, ::-1]
    m = int(np.prod(shape))
    pos = free[rng.integers(len(free), size=m)]
    s = init_agents(pos.reshape(shape + (2,)), p.detour_slots)
    s = observe(s, rng.uniform(0.0, 60.0, shape), p)
    k = p.detour_slots
    step = rng.integers(-4, 5, size=(m, k, 2))
    detour = np.clip(pos[:, None, :] + np.cumsum(step, axis=1), -3, 85)  # some off-map / blocked / too long
    heading = rng.normal(size=(m, 2))
    heading /= np.linalg.norm(heading, axis=-1, keepdims=True)
    heading[rng.random(m) < 0.3] = 0.0
    dlen = rng.integers(0, k + 1, size=m) * (rng.random(m) < 0.3)
    return replace(
        s, vel=rng.normal(0, 3, (m, 2)).reshape(shape + (2,)),
        gbest=free[rng.integers(len(free), size=m)].reshape(shape + (2,)),
        gbest_d=rng.uniform(0, 40, m).reshape(shape), has_gbest=(rng.random(m) < 0.7).reshape(shape),
        detour=detour.reshape(shape + (k, 2)), detour_len=dlen.reshape(shape),
        detour_idx=np.minimum(rng.integers(0, 4, size=m), dlen).reshape(shape),
        located=(rng.random(m) < 0.1).reshape(shape), trap_count=rng.integers(0, 3, m).reshape(shape),
        explore_left=(rng.integers(0, 4, m) * (rng.random(m) < 0.3)).reshape(shape),
        heading=heading.reshape(shape + (2,)), hovered=(rng.random(m) < 0.3).reshape(shape),
    )


def _inputs(p, s, shape, rng, new_detours: bool):
    m = int(np.prod(shape))
    free = np.argwhere(~p.grid.occupied)[:, ::-1]
    gb = free[rng.integers(len(free), size=m)].reshape(shape + (2,))
    gb = np.where((rng.random(m) < 0.5).reshape(shape + (1,)), s.gbest, gb)  # some unchanged gbest
    kw = {}
    if new_detours:
        kw = {"detour": np.roll(s.detour, 1, axis=-2), "detour_len": rng.integers(0, 5, size=m).reshape(shape)}
    return StepInputs(got_gbest=(rng.random(m) < 0.6).reshape(shape), gbest=gb, gbest_d=rng.uniform(0, 40, shape),
                      may_request_assist=(rng.random(m) < 0.7).reshape(shape),
                      stationary_on_failure=(rng.random(m) < 0.4).reshape(shape), **kw)


def _assert_equal(a, b):
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert np.asarray(x).dtype == np.asarray(y).dtype, f.name
        np.testing.assert_array_equal(x, y, err_msg=f.name)


def _draws(kind: str, seed: int, it: int, shape: tuple):
    """A plain Generator, keyed draws the kernel draws itself, or keyed draws pre-drawn (prefetch)."""
    if kind == "generator":
        return np.random.default_rng(seed)
    rr = KeyedDraws(seed, np.arange(shape[0])[:, None] + 3, np.arange(shape[1])).at(it)
    return rr.prefetch({"pso": 6, "walk": 16}) if kind == "prefetched" else rr


@pytest.mark.parametrize("walk,hover,assist_after,draws", [("correlated", False, 2, "generator"),
                                                           ("independent", True, 1, "generator"),
                                                           ("correlated", False, 2, "keyed"),
                                                           ("independent", True, 1, "keyed"),
                                                           ("correlated", False, 2, "prefetched")])
def test_compiled_transition_equals_numpy(walk, hover, assist_after, draws):
    """Keyed draws: the kernel draws the "pso" / "walk" uniforms itself, only where used."""
    p = BrainParams(grid=_grid(), v_max_cells=4.0, located_d_m=2.0, gbest_region_cells=5.0, random_walk=walk,
                    hover_every_failure=hover, assist_after_traps=assist_after, r_low=0.0, explore_iterations=3)
    rng = np.random.default_rng(11)
    shape = (7, 40)
    s = _random_state(p, shape, rng)
    for it in range(12):  # chained steps: the compiled state feeds the next step of both paths
        inp = _inputs(p, s, shape, rng, new_detours=it % 3 == 1)
        seed = int(rng.integers(1 << 30))
        ref_s, ref_o = onboard_transition(s, inp, _draws(draws, seed, it, shape), p, _jit_ok=False)
        got_s, got_o = onboard_transition(s, inp, _draws(draws, seed, it, shape), p)
        _assert_equal(got_s, ref_s)
        _assert_equal(got_o, ref_o)
        s = observe(got_s, rng.uniform(0.0, 60.0, shape), p)
    assert ref_o.random_walk.any() and ref_o.trap.any() and (s.detour_len > 0).any()


def test_small_batches_and_vehicles_stay_on_numpy(monkeypatch):
    """B = () (a vehicle) and batches below MIN_AGENTS never reach the kernel (no numba import)."""
    def boom(*a, **k):
        raise AssertionError("compiled path taken")

    monkeypatch.setattr(_jit_step, "transition", boom)
    p = BrainParams(grid=_grid(), v_max_cells=4.0)
    rng = np.random.default_rng(3)
    for shape in ((), (_jit_step.MIN_AGENTS - 1,)):
        s = _random_state(p, shape or (1,), rng)
        if shape == ():
            s = s.__class__(**{f.name: getattr(s, f.name)[0] for f in fields(s)})
        inp = StepInputs(got_gbest=np.ones(shape, bool), gbest=s.gbest, gbest_d=np.zeros(shape))
        onboard_transition(s, inp, np.random.default_rng(0), p)


def test_keyed_draws_reach_the_kernel_undrawn(monkeypatch):
    """Keyed draws without "pso" / "walk" pre-drawn go to the kernel as keys (rng, no arrays)."""
    seen = []
    real = _jit_step.transition

    def spy(*args, rng=None, **kw):
        seen.append((args[7] is None, rng is not None))
        return real(*args, rng=rng, **kw)

    monkeypatch.setattr(_jit_step, "transition", spy)
    p = BrainParams(grid=_grid(), v_max_cells=4.0)
    shape = (3, 20)
    s = _random_state(p, shape, np.random.default_rng(2))
    inp = _inputs(p, s, shape, np.random.default_rng(4), new_detours=False)
    for kind in ("keyed", "prefetched"):
        onboard_transition(s, inp, _draws(kind, 9, 1, shape), p)
    assert undrawn(_draws("keyed", 9, 1, shape), ("pso",), shape) and seen == [(True, True), (False, False)]


def test_commit_memo_keeps_the_memo_and_the_results():
    """``commit_memo`` (a vehicle host's start-up) maps the Trap memo's pages without changing an
    entry: the kernel's answers after it are the reference's."""
    p = BrainParams(grid=_grid(), v_max_cells=4.0)
    rng = np.random.default_rng(8)
    shape = (3, 10)
    s = _random_state(p, shape, rng)
    inp = _inputs(p, s, shape, rng, new_detours=False)
    onboard_transition(s, inp, _draws("keyed", 5, 0, shape), p)  # fills some entries
    memo = _jit_step._grid_args(p)[2]
    before = memo.copy()
    assert before.any() and _jit_step.commit_memo(p) == memo.nbytes
    np.testing.assert_array_equal(memo, before)
    ref_s, ref_o = onboard_transition(s, inp, _draws("keyed", 6, 1, shape), p, _jit_ok=False)
    got_s, got_o = onboard_transition(s, inp, _draws("keyed", 6, 1, shape), p)
    _assert_equal(got_s, ref_s)
    _assert_equal(got_o, ref_o)
