"""The numba supercover kernel equals the numpy reference (exact test and prefiltered path)."""

from __future__ import annotations

import numpy as np
import pytest

from missions.grid import OccupancyGrid
from uav_firmware_sim.brain import _jit
from uav_firmware_sim.brain.validation import segment_blocked, trap

pytestmark = pytest.mark.skipif(not _jit.AVAILABLE, reason="numba not installed")


def _grid(seed: int) -> OccupancyGrid:
    rng = np.random.default_rng(seed)
    occ = rng.random((90, 130)) < 0.1
    occ[30:60, 64] = True
    occ[45, 10:64] = True
    return OccupancyGrid(occ, 1.0, (0.0, 0.0))


@pytest.mark.parametrize("length", [0, 1, 2, 5, 13, 40, 200])
def test_kernel_equals_numpy(length):
    g = _grid(length)
    rng = np.random.default_rng(100 + length)
    a = rng.integers(-12, 145, size=(4000, 2))  # off-map starts and ends too
    b = a + (rng.integers(-length, length + 1, size=a.shape) * rng.random((4000, 1))).astype(np.int64)
    exact = segment_blocked(g, a, b, _prefilter=False)
    assert 0 < exact.sum() < len(exact) or length == 0
    np.testing.assert_array_equal(segment_blocked(g, a, b), exact)
    np.testing.assert_array_equal(segment_blocked(g, a, b, _jit_ok=False), exact)
    for m in (1, 3, 257):  # small calls and broadcast shapes
        got = np.concatenate([trap(g, a[i : i + m], b[i : i + m]) for i in range(0, 800, m)])
        np.testing.assert_array_equal(got, exact[: len(got)])
    np.testing.assert_array_equal(segment_blocked(g, a[:5], b[:50].reshape(10, 5, 2)),
                                  segment_blocked(g, np.broadcast_to(a[:5], (10, 5, 2)), b[:50].reshape(10, 5, 2),
                                                  _jit_ok=False))


def test_kernel_blocks_corner_cut():
    occ = np.zeros((5, 5), dtype=bool)
    occ[1, 2] = True  # cell x = 2, y = 1
    g = OccupancyGrid(occ, 1.0, (0.0, 0.0))
    got = segment_blocked(g, np.array([[1, 1], [0, 0], [4, 4]]), np.array([[3, 1], [0, 4], [5, 4]]))
    np.testing.assert_array_equal(got, [True, False, True])


def test_small_calls_do_not_load_numba():
    """A vehicle's few segments per step stay on numpy: its process never loads numba (~0.4 s)."""
    import subprocess
    import sys

    code = ("import sys, numpy as np; from missions.grid import OccupancyGrid; "
            "from uav_firmware_sim.brain.validation import trap, repair; "
            "g = OccupancyGrid(np.zeros((20, 20), bool), 1.0, (0.0, 0.0)); "
            "trap(g, np.zeros((8, 2), int), np.ones((8, 2), int)); repair(g, np.zeros(2, int), np.full(2, 25)); "
            "assert 'numba' not in sys.modules; trap(g, np.zeros((40, 2), int), np.ones((40, 2), int)); "
            "assert 'numba' in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
