"""The compiled planner kernels (gcs_mec._planner_jit) give the numpy reference's answers bit for bit.

Each test asks the same requests of a planner on the kernels (``compiled=True``) and of the
same roadmap on the reference methods (``compiled=False``), from empty caches, and compares
every waypoint array (values, dtype, shape) and every None.
"""

from __future__ import annotations

import numpy as np
import pytest

from gcs_mec import _planner_jit
from gcs_mec.planner import DetourPlanner
from gcs_mec.planner_paths import grid_args
from missions.grid import OccupancyGrid
from missions.schema import Planner

pytestmark = pytest.mark.skipif(not _planner_jit.AVAILABLE, reason="numba not installed")


def _grid() -> OccupancyGrid:
    """Walls with gaps, a diagonal band (corner cuts, greedy densify) and a closed room
    (a roadmap component the rest cannot reach: the 'closest reachable milestone' branch)."""
    occ = np.zeros((60, 60), dtype=bool)
    occ[0:40, 20] = True
    occ[30, 5:20] = True
    occ[45:60, 38] = True
    for k in range(25):
        occ[10 + k, 30 + k // 2] = True
    occ[48:58, 45:58] = True
    occ[50:56, 47:56] = False  # the room's inside: free, walled off
    return OccupancyGrid(occ, 1.0, (0.0, 0.0))


@pytest.fixture(scope="module")
def grid():
    return _grid()


@pytest.fixture(scope="module")
def roadmap(grid):
    """One roadmap for all tests (it depends on the map, seed and size only)."""
    return DetourPlanner(grid, Planner(roadmap_vertices=300), v_max_cells=4.0)


def _configured(p: DetourPlanner, v_max: float, **cfg) -> DetourPlanner:
    p.cfg = Planner(roadmap_vertices=300, **cfg)
    p.v_max_cells = float(v_max)
    return p


def _fresh(p: DetourPlanner, compiled: bool) -> DetourPlanner:
    p.compiled = compiled
    p._cache.clear()
    p._link_table.clear()
    p._hops_vv.clear()
    p._vis_vv[:] = 0
    return p


def _assert_same(ref: list, new: list) -> int:
    assert len(ref) == len(new)
    for r, n in zip(ref, new):
        assert (r is None) == (n is None)
        if r is not None:
            assert r.dtype == n.dtype and r.shape == n.shape and np.array_equal(r, n)
    return sum(r is not None for r in ref)


def _requests(grid: OccupancyGrid, seed: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Random starts (some blocked) and goals (some inside obstacles), a few goals shared."""
    rng = np.random.default_rng(seed)
    starts = rng.integers(0, [grid.width_cells, grid.height_cells], size=(m, 2))
    goals = rng.integers(0, [grid.width_cells, grid.height_cells], size=(m, 2))
    goals[::3] = goals[0]  # requests of one round share the gbest
    goals[1::7] = [51, 52]  # inside the closed room
    return starts.astype(np.int64), goals.astype(np.int64)


@pytest.mark.parametrize("simplify,v_max", [(True, 4.0), (False, 5.0), (True, 2.5)])
def test_plan_many_equals_reference(grid, roadmap, simplify, v_max):
    p = _configured(roadmap, v_max, simplify=simplify, max_detour_waypoints=12)
    starts, goals = _requests(grid, 7, 600)
    batches = np.array_split(np.arange(len(starts)), 12)
    _fresh(p, False)
    ref = [r for b in batches for r in p.plan_many(starts[b], goals[b])]
    _fresh(p, True)
    new = [r for b in batches for r in p.plan_many(starts[b], goals[b])]
    assert _planner_jit.loaded()
    found = _assert_same(ref, new)
    assert 100 < found < len(starts)  # both answers and Nones (blocked starts) were compared
    assert (p._vis_vv != 0).any() == simplify  # the kernels filled the shared vertex-pair table


def test_unreachable_goal_and_single_queries(roadmap):
    p = _configured(roadmap, 4.0)
    starts = np.array([[52, 53], [5, 5], [10, 50], [3, 40], [35, 5], [57, 2], [20, 45], [8, 12]], dtype=np.int64)
    goals = np.array([[5, 5], [52, 53], [51, 52], [51, 52], [40, 50], [2, 57], [45, 20], [55, 55]], dtype=np.int64)
    ref = _fresh(p, False).plan_many(starts, goals)
    new = _fresh(p, True).plan_many(starts, goals)
    _assert_same(ref, new)
    assert ref[0] is not None and tuple(ref[0][-1]) != (5, 5)  # from inside the room: toward the goal
    single = [_fresh(p, True).plan(s, g) for s, g in zip(starts, goals)]  # kernels loaded: any batch size
    _assert_same(ref, single)


def test_finish_many_equals_reference(grid, roadmap):
    """The incremental planner's entry: arbitrary point lists (labels -1), long segments
    (greedy densification) and segments through walls (no valid hops: None)."""
    p = _configured(roadmap, 3.0, max_detour_waypoints=40)
    rng = np.random.default_rng(3)
    free = np.argwhere(~grid.occupied)[:, ::-1]
    paths = []
    for k in range(300):
        pts = free[rng.integers(len(free), size=int(rng.integers(2, 7)))]
        if k % 5 == 0:
            pts = np.concatenate([pts[:1], pts[:1], pts])  # repeated points
        paths.append(([np.asarray(c, dtype=np.int64) for c in pts], [-1] * len(pts)))
    ref = _fresh(p, False)._finish_many(paths)
    new = _fresh(p, True)._finish_many(paths)
    found = _assert_same(ref, new)
    assert 10 < found < len(paths)


def test_start_links_equal_reference_on_every_cell(grid, roadmap):
    """Every cell of the map (free and blocked): same milestones and costs as the numpy
    path, with cells where np.argpartition breaks a distance tie (status 1) and sparse
    cells (status 2, none of the nearest visible) among them."""
    p = _configured(roadmap, 4.0)
    cells = np.argwhere(np.ones_like(grid.occupied))[:, ::-1].astype(np.int64)
    k = int(p.cfg.connect_k)
    idx, cost = np.zeros((len(cells), k), dtype=np.int64), np.zeros((len(cells), k))
    n, status = np.zeros(len(cells), dtype=np.int64), np.zeros(len(cells), dtype=np.int64)
    _planner_jit.start_links(cells, p.vertices, min(2 * k, len(p.vertices) - 1), k, *grid_args(grid), idx, cost, n, status)
    assert set(np.unique(status)) == {0, 1, 2}
    for (i_new, c_new), (i_ref, c_ref) in zip(p._links_compiled(cells), p._links_numpy(cells)):
        assert i_new.dtype == i_ref.dtype and np.array_equal(i_new, i_ref) and np.array_equal(c_new, c_ref)


def test_small_batches_stay_on_numpy_until_loaded(grid, roadmap, monkeypatch):
    """A networked MEC answering one request at a time never loads the kernels."""
    p = _fresh(_configured(roadmap, 4.0), True)

    def boom(*args):
        raise AssertionError("kernel called for a small batch")

    monkeypatch.setattr(_planner_jit, "loaded", lambda: False)
    monkeypatch.setattr(_planner_jit, "plan_all", boom)
    monkeypatch.setattr(_planner_jit, "finish_all", boom)
    starts, goals = _requests(grid, 11, _planner_jit.MIN_REQUESTS - 1)
    assert any(r is not None for r in p.plan_many(starts, goals))
    assert p.plan((5, 5), (40, 50)) is not None
    with pytest.raises(AssertionError, match="small batch"):
        _fresh(p, True).plan_many(*_requests(grid, 12, _planner_jit.MIN_REQUESTS))
