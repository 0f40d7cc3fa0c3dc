"""The speed paths give the same numbers as the plain ones (determinism contract)."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_mec.batch.rng import RunRngs, run_generator
from link_emulator.delivery import transmit, transmit_u
from missions.grid import OccupancyGrid
from uav_firmware_sim.brain.validation import segment_blocked


def test_run_rngs_prefetch_equals_direct_draws():
    gens = lambda: [run_generator(3, 0, 10, 0, r) for r in range(5)]  # noqa: E731
    rr, direct = RunRngs(gens()), gens()
    shapes = [(10,), (10, 6), (10, 8, 2), (2, 10, 10)] * 40
    keep = np.ones(5, dtype=bool)
    for i, sh in enumerate(shapes):
        if i == 60:  # drop runs 1 and 3 mid-stream
            keep = np.array([True, False, True, False, True])
            rr = rr.subset(keep)
            direct = [g for g, k in zip(direct, keep) if k]
        got = rr.random((len(direct),) + sh)
        want = np.stack([g.random(sh) for g in direct])
        np.testing.assert_array_equal(got, want)


def _geometric(per, u, attempts):
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.floor(np.log(u) / np.log(per)) + 1.0
    k = np.where(per <= 0.0, 1.0, np.where(per >= 1.0, np.inf, k))
    k = np.where(np.isnan(k), 1.0, k)
    ok = k <= attempts
    return ok, np.where(ok, k, attempts).astype(np.int64)


@pytest.mark.parametrize("attempts", [0, 1, 3])
def test_single_attempt_path_equals_geometric_draw(attempts):
    rng = np.random.default_rng(5)
    per = np.concatenate([[0.0, 1.0, 0.5], rng.random(20000)])
    u = np.concatenate([[0.0, 0.0, 0.5], rng.random(20000)])
    a = np.full(per.shape, attempts)
    ok, tries = transmit_u(per, u, a)
    ok2, tries2 = _geometric(per, u, a)
    np.testing.assert_array_equal(ok, ok2)
    np.testing.assert_array_equal(tries, tries2)
    ok3, tries3 = transmit(per, np.random.default_rng(9), attempts)
    assert ok3.shape == per.shape and tries3.dtype == np.int64


def test_segment_shortcuts_equal_exact_supercover():
    rng = np.random.default_rng(2)
    occ = rng.random((120, 150)) < 0.12
    occ[40:80, 70] = True
    g = OccupancyGrid(occ, 1.0, (0.0, 0.0))
    for length in (1, 5, 12, 40, 160):
        a = rng.integers(-10, 160, size=(3000, 2))
        b = a + (rng.integers(-length, length + 1, size=a.shape) * rng.random((3000, 1))).astype(np.int64)
        exact = segment_blocked(g, a, b, _prefilter=False)
        np.testing.assert_array_equal(segment_blocked(g, a, b), exact)
        for m in (1, 7, 300):  # call sizes on both sides of the thresholds
            got = np.concatenate([segment_blocked(g, a[i : i + m], b[i : i + m]) for i in range(0, 900, m)])
            np.testing.assert_array_equal(got, exact[: len(got)])


def test_planner_caches_do_not_change_results():
    from gcs_mec.planner import DetourPlanner
    from missions.schema import Planner

    occ = np.zeros((60, 60), dtype=bool)
    occ[0:45, 30] = True
    occ[35, 5:30] = True
    occ[10:20, 10:14] = True
    g = OccupancyGrid(occ, 1.0, (0.0, 0.0))
    rng = np.random.default_rng(4)
    free = np.argwhere(~occ)[:, ::-1]
    starts = free[rng.integers(len(free), size=60)]
    goals = np.repeat(free[rng.integers(len(free), size=4)], 15, axis=0)
    warm = DetourPlanner(g, Planner(roadmap_vertices=300), v_max_cells=4.0)
    first = warm.plan_many(starts, goals)
    warm._cache.clear()  # keep the vertex-pair and goal caches, recompute the results
    again = warm.plan_many(starts[::-1], goals[::-1])[::-1]
    cold = DetourPlanner(g, Planner(roadmap_vertices=300), v_max_cells=4.0)
    single = [cold.plan(s, t) for s, t in zip(starts, goals)]
    for x, y, z in zip(first, again, single):
        assert (x is None) == (y is None) == (z is None)
        if x is not None:
            np.testing.assert_array_equal(x, y)
            np.testing.assert_array_equal(x, z)
