import time

import numpy as np
import pytest

from gcs_mec.incremental_planner import IncrementalPlanner
from gcs_mec.planner import DetourPlanner, make_planner
from missions.grid import OccupancyGrid
from missions.schema import Planner
from uav_firmware_sim.brain.validation import trap


@pytest.fixture(scope="module")
def wall():
    occ = np.zeros((40, 40), dtype=bool)
    occ[0:30, 20] = True
    occ[25, 5:20] = True
    return OccupancyGrid(occ, 1.0, (0.0, 0.0))


@pytest.fixture(scope="module")
def planner(wall):
    return DetourPlanner(wall, Planner(roadmap_vertices=250), v_max_cells=4.0)


@pytest.mark.parametrize("start,goal", [((5, 5), (35, 5)), ((15, 20), (30, 10)), ((35, 35), (3, 3)), ((5, 5), (20, 10))])
def test_path_is_valid_straight_hops(planner, wall, start, goal):
    path = planner.plan(start, goal)
    assert path is not None and path.shape[1] == 2
    prev = np.array(start)
    for wp in path:
        assert not trap(wall, prev, wp)
        assert np.hypot(*(wp - prev)) <= 4.0 + 1e-9
        prev = wp
    target = goal if wall.is_free(np.array(goal)) else None
    if target is not None:
        assert tuple(path[-1]) == tuple(goal)
    else:  # goal inside the wall: ends at a free cell next to it
        assert np.abs(path[-1] - np.array(goal)).sum() <= 2


def test_roadmap_reused_and_cached(planner):
    n0 = planner.roadmap_vertex_count
    t0 = time.perf_counter()
    a = planner.plan((6, 6), (36, 6))
    t1 = time.perf_counter()
    b = planner.plan((6, 6), (36, 6))
    t2 = time.perf_counter()
    assert np.array_equal(a, b)
    assert planner.roadmap_vertex_count == n0
    assert planner.hits >= 1 and (t2 - t1) < (t1 - t0)


def test_roadmap_deterministic(wall, planner):
    other = DetourPlanner(wall, Planner(roadmap_vertices=250), v_max_cells=4.0)
    assert np.array_equal(other.vertices, planner.vertices) and other.n_edges == planner.n_edges
    assert np.array_equal(other.plan((5, 5), (35, 5)), planner.plan((5, 5), (35, 5)))


def test_incremental_roadmap_is_per_query_and_history_free(wall):
    cfg = Planner(roadmap="incremental", roadmap_vertices=250)
    inc = make_planner(wall, cfg, v_max_cells=4.0)
    assert isinstance(inc, IncrementalPlanner) and inc.roadmap_vertex_count == 0  # no global roadmap
    glob = make_planner(wall, Planner(roadmap_vertices=250), v_max_cells=4.0)
    assert isinstance(glob, DetourPlanner) and glob.roadmap_vertex_count >= 250
    queries = [((5, 5), (35, 5)), ((15, 20), (30, 10)), ((35, 35), (3, 3))]
    first = [inc.plan(s, g) for s, g in queries]
    fresh = make_planner(wall, cfg, v_max_cells=4.0)
    again = [fresh.plan(s, g) for s, g in reversed(queries)][::-1]  # other order, other instance
    for (s, g), p, q in zip(queries, first, again):
        assert p is not None and np.array_equal(p, q)
        prev = np.array(s)
        for wp in p:  # every hop a valid straight move <= v_max
            assert not trap(wall, prev, wp) and np.hypot(*(wp - prev)) <= 4.0 + 1e-9
            prev = wp
        assert tuple(p[-1]) == g
    assert any(not np.array_equal(p, glob.plan(s, g)) for (s, g), p in zip(queries, first))
