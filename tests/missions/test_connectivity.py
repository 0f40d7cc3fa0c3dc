"""Free-space labelling against a plain breadth-first search."""

from collections import deque

import numpy as np
import pytest

from missions.connectivity import fill_pockets, label_free


def _bfs_components(free: np.ndarray) -> int:
    h, w = free.shape
    seen = np.zeros_like(free)
    n = 0
    for r0, c0 in zip(*np.nonzero(free)):
        if seen[r0, c0]:
            continue
        n += 1
        seen[r0, c0] = True
        queue = deque([(r0, c0)])
        while queue:
            r, c = queue.popleft()
            for rr, cc in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
                if 0 <= rr < h and 0 <= cc < w and free[rr, cc] and not seen[rr, cc]:
                    seen[rr, cc] = True
                    queue.append((rr, cc))
    return n


@pytest.mark.parametrize("seed,p_free,shape", [(0, 0.55, (40, 30)), (1, 0.6, (25, 61)), (2, 0.8, (50, 50)), (3, 0.3, (10, 90))])
def test_label_free_matches_bfs(seed, p_free, shape):
    free = np.random.default_rng(seed).random(shape) < p_free
    labels, n = label_free(free)
    assert n == _bfs_components(free)
    assert np.all((labels >= 0) == free)
    sizes = np.bincount(labels[free])
    assert np.all(np.diff(sizes) <= 0), "component 0 must be the largest"
    # 4-neighbours that are both free carry the same label
    both = free[:, :-1] & free[:, 1:]
    assert np.all(labels[:, :-1][both] == labels[:, 1:][both])


@pytest.mark.parametrize("free", [np.zeros((3, 4), bool), np.ones((3, 4), bool)])
def test_label_free_trivial(free):
    _, n = label_free(free)
    assert n == int(free.any())


def test_fill_pockets_closes_enclosed_free_cells():
    occ = np.zeros((9, 9), bool)
    occ[2:7, 2:7] = True
    occ[4, 4] = False  # a pocket inside the block
    filled = fill_pockets(occ)
    assert filled[4, 4] and not filled[0, 0]
    assert label_free(~filled)[1] == 1
