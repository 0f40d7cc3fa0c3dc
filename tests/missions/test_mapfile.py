"""map_server YAML + PGM: save -> load gives the same grid."""

import numpy as np
import pytest

from missions.grid import OccupancyGrid
from missions.mapfile import load_map_yaml, save_map_yaml


@pytest.mark.parametrize("res,origin,shape", [(1.0, (0.0, 0.0), (30, 40)), (0.5, (-10.0, 5.0), (17, 9)), (2.0, (3.0, -4.0), (5, 60))])
def test_save_load_round_trip(tmp_path, res, origin, shape):
    occ = np.random.default_rng(7).random(shape) < 0.3
    occ[0, 1] = True  # south row: checks the north-up image flip
    grid = OccupancyGrid(occupied=occ, resolution_m=res, origin_m=origin)
    back = load_map_yaml(save_map_yaml(grid, tmp_path / "m.yaml"))
    assert np.array_equal(back.occupied, occ)
    assert back.resolution_m == res and back.origin_m == origin
    assert back.extent_m == (shape[1] * res, shape[0] * res)


def test_cell_centre_conventions():
    grid = OccupancyGrid(occupied=np.zeros((4, 6), bool), resolution_m=0.5, origin_m=(10.0, 20.0))
    cells = np.array([[0, 0], [5, 3]])
    centres = grid.center_m(cells)
    assert np.allclose(centres, [[10.25, 20.25], [12.75, 21.75]])
    assert np.array_equal(grid.cell_of(centres), cells)
    assert list(grid.inside(np.array([[6, 0], [0, 4], [5, 3]]))) == [False, False, True]
