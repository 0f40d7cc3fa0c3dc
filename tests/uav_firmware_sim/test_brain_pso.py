import numpy as np
import pytest

from missions.grid import OccupancyGrid
from uav_firmware_sim.brain.pso import candidate, pso_velocity
from uav_firmware_sim.brain.random_walk import random_walk
from uav_firmware_sim.brain.sensing import measure_distance_m, true_distance_m
from uav_firmware_sim.brain.state import BrainParams
from uav_firmware_sim.brain.validation import trap


def _grid():
    occ = np.zeros((30, 30), dtype=bool)
    occ[:, 15] = True
    occ[10, :] = True
    occ[10, 3] = False
    return OccupancyGrid(occ, 1.0, (0.0, 0.0))


@pytest.mark.parametrize("vmax", [1.0, 2.5, 5.0])
def test_velocity_and_candidate_respect_vmax(vmax):
    g = _grid()
    p = BrainParams(grid=g, v_max_cells=vmax, perturbation_cells=3.0)
    rng = np.random.default_rng(0)
    pos = rng.integers(0, 30, size=(500, 2))
    v = pso_velocity(pos, rng.normal(0, 10, (500, 2)), pos[::-1], np.array([29, 29]), p, rng)
    assert np.all(np.hypot(v[:, 0], v[:, 1]) <= vmax + 1e-9)
    c = candidate(pos, v, vmax)
    step = c - pos
    assert np.all(np.hypot(step[:, 0], step[:, 1]) <= vmax + 1e-9)
    assert c.dtype == np.int64


def test_velocity_single_equals_batch_with_same_draws():
    g = _grid()
    p = BrainParams(grid=g, v_max_cells=5.0)
    pos, vel, pb, gb = np.array([[3, 3], [7, 1]]), np.array([[1.0, 0.0], [0.0, -1.0]]), np.array([[4, 4], [7, 2]]), np.array([9, 9])
    batch = pso_velocity(pos, vel, pb, gb, p, np.random.default_rng(5))
    r = np.random.default_rng(5)
    u = r.random((2, 6))  # the batch draw, row by row
    for i in range(2):
        class Fixed:
            def random(self, size=None, _u=u[i]):
                return _u
        single = pso_velocity(pos[i], vel[i], pb[i], gb, p, Fixed())
        assert np.allclose(single, batch[i])


@pytest.mark.parametrize("shape", [(), (50,), (4, 25)])
def test_random_walk_never_enters_obstacles(shape):
    g = _grid()
    rng = np.random.default_rng(2)
    free = np.argwhere(~g.occupied)[:, ::-1]
    pos = free[rng.integers(len(free), size=shape)]
    for _ in range(20):
        new = random_walk(g, pos, 3.0, rng)
        assert new.shape == pos.shape
        assert not np.any(trap(g, pos, new) & np.any(new != pos, axis=-1))
        step = new - pos
        assert np.all(np.hypot(step[..., 0], step[..., 1]) <= 3.0 + 1e-9)
        pos = new
    assert np.all(g.is_free(pos))


def test_distance_noise_is_bounded_and_centred():
    rng = np.random.default_rng(3)
    cells = np.zeros((20000, 2), dtype=np.int64)
    d = measure_distance_m(cells, np.array([3, 4]), 2.0, 1.5, rng)
    assert np.all(np.abs(d - 10.0) <= 1.5)
    assert abs(d.mean() - 10.0) < 0.05
    assert true_distance_m(np.array([0, 0]), np.array([3, 4]), 2.0) == pytest.approx(10.0)


@pytest.mark.parametrize("shape", [(), (40,)])
def test_correlated_walk_keeps_heading_and_stays_valid(shape):
    from uav_firmware_sim.brain.random_walk import correlated_walk

    g = _grid()
    rng = np.random.default_rng(4)
    pos = np.broadcast_to(np.array([2, 2]), shape + (2,)).copy()
    heading = np.broadcast_to(np.array([0.0, 1.0]), shape + (2,)).copy()
    new, h = correlated_walk(g, pos, heading, 3.0, rng.random(shape + (8, 2)))
    assert np.all(new == pos + np.array([0, 3]))  # free straight ahead: keeps the heading
    for _ in range(30):
        old = new
        new, h = correlated_walk(g, new, h, 3.0, rng.random(shape + (8, 2)))
        assert not np.any(trap(g, old, new) & np.any(new != old, axis=-1))
        assert np.allclose(np.hypot(h[..., 0], h[..., 1])[np.any(new != old, axis=-1)], 1.0)
