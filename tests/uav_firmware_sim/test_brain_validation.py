import numpy as np
import pytest

from missions.grid import OccupancyGrid
from uav_firmware_sim.brain.validation import repair, trap


def _grid(blocked):
    occ = np.zeros((10, 10), dtype=bool)
    for x, y in blocked:
        occ[y, x] = True
    return OccupancyGrid(occ, 1.0, (0.0, 0.0))


WALL = [(5, y) for y in range(0, 8)]


@pytest.mark.parametrize(
    "blocked,a,b,expected",
    [
        (WALL, (2, 2), (7, 2), True),  # straight through the wall
        (WALL, (2, 2), (4, 2), False),  # stops short
        (WALL, (4, 4), (6, 6), True),  # diagonal through a wall cell
        (WALL, (4, 9), (6, 9), False),  # above the wall's end
        (WALL, (2, 2), (5, 3), True),  # ends inside the obstacle
        ([], (0, 0), (-1, 0), True),  # off the map
        ([(1, 0)], (0, 0), (1, 1), True),  # diagonal corner: one side cell occupied
        ([(0, 1)], (0, 0), (1, 1), True),  # the other side cell
        ([(2, 2)], (0, 0), (1, 1), False),  # corner free
        ([(1, 1)], (0, 0), (2, 1), True),  # shallow line through (1, 0)/(1, 1) boundary point
        ([(2, 0)], (0, 0), (4, 1), True),  # line through (2, 0.5): touches (2, 0)
        ([(3, 0)], (0, 0), (4, 1), False),  # x=3 at y=0.75 -> only (3, 1)
    ],
)
def test_trap_cases(blocked, a, b, expected):
    g = _grid(blocked)
    assert bool(trap(g, np.array(a), np.array(b))) is expected


def test_trap_is_vectorised_and_matches_single():
    g = _grid(WALL)
    rng = np.random.default_rng(1)
    a = rng.integers(0, 10, size=(3, 7, 2))
    b = np.clip(a + rng.integers(-4, 5, size=a.shape), -1, 10)
    batch = trap(g, a, b)
    single = np.array([[bool(trap(g, a[i, j], b[i, j])) for j in range(7)] for i in range(3)])
    assert batch.shape == (3, 7)
    assert np.array_equal(batch, single)


@pytest.mark.parametrize("a,b,expected,ok", [((2, 2), (8, 2), (4, 2), True), ((4, 2), (8, 2), (4, 2), False), ((1, 1), (3, 3), (3, 3), True)])
def test_repair_shrinks_to_farthest_valid(a, b, expected, ok):
    g = _grid(WALL)
    cell, good = repair(g, np.array(a), np.array(b), steps=12)
    assert tuple(cell) == expected
    assert bool(good) is ok
    assert not bool(trap(g, np.array(a), cell)) or tuple(cell) == a
