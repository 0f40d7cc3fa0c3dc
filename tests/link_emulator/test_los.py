"""LOS ray casting on hand-made maps: a wall blocks, a gap lets through, corners touch."""

from __future__ import annotations

import time

import numpy as np
import pytest

from link_emulator.los import los_mask, los_mask_exact

METHODS = [pytest.param(los_mask, id="fast"), pytest.param(los_mask_exact, id="exact")]


def _empty(h=21, w=21):
    return np.zeros((h, w), dtype=bool)


@pytest.mark.parametrize("method", METHODS)
def test_open_map_is_all_los(method):
    assert method(_empty(), (10.5, 10.5)).all()


@pytest.mark.parametrize("method", METHODS)
def test_wall_blocks_cells_behind_it_only(method):
    occ = _empty()
    occ[5:16, 14] = True  # vertical wall at x = 14, rows 5..15; BS at cell (10, 10)
    los = method(occ, (10.5, 10.5))
    assert not los[10, 15:].any()  # straight behind the wall (row 10, x >= 15)
    assert not los[12, 18] and not los[8, 18]
    assert los[10, :14].all()  # in front of the wall
    assert not los[10, 14]  # obstacle cells are reported NLOS
    assert los[1, 15] and los[19, 15]  # rays pass beyond the wall's ends


@pytest.mark.parametrize("method", METHODS)
def test_gap_in_wall_lets_the_ray_through(method):
    occ = _empty()
    occ[:, 14] = True
    occ[10, 14] = False  # one-cell gap on the BS row
    los = method(occ, (10.5, 10.5))
    assert los[10, 15:].all()  # through the gap along the row
    assert not los[13, 20] and not los[5, 20]


@pytest.mark.parametrize("method", METHODS)
def test_diagonal_wall_of_corner_touching_cells_is_opaque(method):
    occ = _empty()
    for i in range(-6, 7):
        occ[10 + i, 14 - i] = True  # anti-diagonal wall through (14, 10)
    occ[10, 14] = True
    los = method(occ, (10.5, 10.5))
    # Rays through a corner shared by two wall cells are blocked (touching counts).
    behind = [(11, 14), (12, 13), (13, 12), (16, 10), (15, 11)]  # (x, y) beyond the wall
    assert not any(los[y, x] for x, y in behind)
    assert los[10, 12] and los[11, 11]


@pytest.mark.parametrize("method", METHODS)
def test_ray_touching_only_a_corner_is_blocked(method):
    occ = _empty()
    occ[11, 11] = True  # the square [11, 12] x [11, 12]
    los = method(occ, (10.5, 10.5))
    # (10.5, 10.5) -> (11.5, 13.5): y = 10.5 + 3 (x - 10.5) meets the square only at its corner (11, 12)
    assert not los[13, 11]
    # (10.5, 10.5) -> (13.5, 12.5): crosses the square's interior
    assert not los[12, 13]
    # straight up x = 10.5 and right along y = 10.5 pass beside it
    assert los[13, 10] and los[10, 13]


@pytest.mark.parametrize(
    "seed, density, shape, src",
    [(7, 0.02, (70, 90), (41.5, 33.5)), (1, 0.08, (80, 80), (40.5, 40.5)), (2, 0.01, (50, 120), (10.3, 20.7)), (3, 0.2, (60, 60), (30.5, 30.5))],
)
def test_fast_equals_exact_on_random_maps(seed, density, shape, src):
    rng = np.random.default_rng(seed)
    occ = rng.random(shape) < density
    occ[int(src[1]), int(src[0])] = False
    exact = los_mask_exact(occ, src)
    assert 0.0 < exact.mean() < 1.0
    np.testing.assert_array_equal(los_mask(occ, src), exact)


def test_fast_600x600_under_a_second():
    rng = np.random.default_rng(3)
    occ = rng.random((600, 600)) < 0.02
    occ[300, 300] = False
    los_mask(occ[:50, :50], (25.5, 25.5))  # warm-up
    t0 = time.perf_counter()
    los = los_mask(occ, (300.5, 300.5))
    assert time.perf_counter() - t0 < 1.0
    assert los.shape == (600, 600) and 0.0 < los.mean() < 1.0
