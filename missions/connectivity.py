"""Connected components of free space (4-connectivity), without scipy.

Why: every generator must ship ONE free region (agents spawned in a closed pocket
could never reach the leak) and ``check-mission`` reports it. The labelling works on
row runs: free cells are grouped into horizontal runs with numpy, vertically touching
runs are merged with a small union-find over run ids (a few thousand on a 600 x 600
plant), so a full map takes milliseconds.
"""

from __future__ import annotations

import numpy as np


def _find(parent: np.ndarray, i: int) -> int:
    root = i
    while parent[root] != root:
        root = parent[root]
    while parent[i] != root:  # path compression
        parent[i], i = root, parent[i]
    return root


def label_free(free: np.ndarray) -> tuple[np.ndarray, int]:
    """Label the 4-connected components of ``free`` (bool ``(H, W)``).

    Returns ``(labels, n)``: ``labels[row, col]`` is -1 on blocked cells and
    ``0 .. n-1`` on free ones, numbered by size (0 = the largest component).
    """
    free = np.asarray(free, dtype=bool)
    if free.ndim != 2:
        raise ValueError(f"free must be a 2-D array, got shape {free.shape}")
    h, w = free.shape
    if not free.any():
        return np.full((h, w), -1, dtype=np.int64), 0
    padded = np.zeros((h, w + 1), dtype=bool)
    padded[:, :w] = free
    starts = padded & ~np.roll(padded, 1, axis=1)
    starts[:, 0] = padded[:, 0]
    run_id = np.cumsum(starts.ravel()).reshape(h, w + 1)[:, :w] - 1
    run_id = np.where(free, run_id, -1)
    n_runs = int(starts.sum())

    # vertical contacts between runs of neighbouring rows: one pair per touching column
    both = free[:-1, :] & free[1:, :]
    a = run_id[:-1, :][both]
    b = run_id[1:, :][both]
    keys = np.unique(a * n_runs + b)  # runs are consecutive, so keys arrive nearly sorted
    pairs = np.stack([keys // n_runs, keys % n_runs], axis=1)

    parent = np.arange(n_runs, dtype=np.int64)
    for ra, rb in pairs.tolist():
        ra, rb = _find(parent, ra), _find(parent, rb)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    roots = parent
    while True:  # pointer jumping: every run points at its root
        nxt = roots[roots]
        if np.array_equal(nxt, roots):
            break
        roots = nxt

    uniq, comp_of_run = np.unique(roots, return_inverse=True)
    labels = np.where(free, comp_of_run[np.maximum(run_id, 0)], -1)
    sizes = np.bincount(labels[free], minlength=uniq.size)
    order = np.argsort(-sizes, kind="stable")  # largest first
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    labels = np.where(free, rank[np.maximum(labels, 0)], -1)
    return labels, int(uniq.size)


def fill_pockets(occupied: np.ndarray) -> np.ndarray:
    """Occupancy with every free cell outside the largest free component marked occupied."""
    labels, n = label_free(~np.asarray(occupied, dtype=bool))
    if n <= 1:
        return np.asarray(occupied, dtype=bool).copy()
    return labels != 0
