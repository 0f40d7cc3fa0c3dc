"""Move validation: the paper's Trap indicator, generalised to straight moves, and repair.

A move ``p_from -> p_to`` between cell centres is valid when ``p_to`` is a free cell on the
map and the straight segment touches no obstacle cell. "Touches" is the supercover of the
segment: every cell whose closed square contains a point of the segment, so a diagonal
move through a cell corner is blocked when either side cell is occupied (no corner
cutting). Vectorised over any leading batch shape.
"""

from __future__ import annotations

import numpy as np

from missions.grid import OccupancyGrid

_EPS = 1e-9


def free(grid: OccupancyGrid, cells: np.ndarray) -> np.ndarray:
    """True where ``cells`` (..., 2) are on the map and free."""
    return grid.is_free(np.asarray(cells, dtype=np.int64))


def _crossing_cells(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    """Cells (..., M, 2) touched where the segments a->b cross cell boundaries (plus ends)."""
    d = b - a
    ad = np.abs(d)
    j = np.arange(n, dtype=float) + 0.5  # (n,)
    pts = []
    for axis in (0, 1):
        den = np.where(ad[..., axis] > 0, ad[..., axis], 1.0)[..., None]  # (..., 1)
        t = j / den  # (..., n) crossing parameters of the lines x = a + s(j + 0.5)
        ok = j < ad[..., axis][..., None]
        t = np.where(ok, t, 0.0)  # invalid crossings collapse onto the start point
        pts.append(a[..., None, :] + t[..., None] * d[..., None, :])
    p = np.concatenate(pts, axis=-2)  # (..., 2n, 2)
    lo = np.ceil(p - 0.5 - _EPS)
    hi = np.floor(p + 0.5 + _EPS)
    combos = [
        np.stack([lo[..., 0], lo[..., 1]], -1),
        np.stack([lo[..., 0], hi[..., 1]], -1),
        np.stack([hi[..., 0], lo[..., 1]], -1),
        np.stack([hi[..., 0], hi[..., 1]], -1),
        b[..., None, :] + 0.0 * p[..., :1, :],
    ]
    return np.concatenate(combos, axis=-2).astype(np.int64)


def segment_blocked(grid: OccupancyGrid, p_from: np.ndarray, p_to: np.ndarray) -> np.ndarray:
    """True where the straight segment p_from -> p_to touches an occupied or off-map cell."""
    a = np.asarray(p_from, dtype=float)
    b = np.asarray(p_to, dtype=float)
    a, b = np.broadcast_arrays(a, b)
    if a.size == 0:
        return np.zeros(a.shape[:-1], dtype=bool)
    n = int(np.max(np.abs(b - a))) + 1
    cells = _crossing_cells(a, b, n)
    return ~np.all(grid.is_free(cells), axis=-1)


def trap(grid: OccupancyGrid, p_from: np.ndarray, p_to: np.ndarray) -> np.ndarray:
    """The Trap indicator of a move: off map, inside an obstacle, or crossing one."""
    p_to = np.asarray(p_to)
    return ~grid.is_free(p_to) | segment_blocked(grid, p_from, p_to)


def repair(grid: OccupancyGrid, p_from: np.ndarray, p_to: np.ndarray, steps: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Shrink invalid moves along their line to the farthest valid cell.

    Returns ``(cells, ok)``; where no shrunk move is valid (or the move was already
    valid) the result is ``p_to`` if valid else ``p_from`` (restore last valid) and
    ``ok`` says whether the returned cell differs from ``p_from``.
    """
    a = np.asarray(p_from, dtype=np.int64)
    b = np.asarray(p_to, dtype=np.int64)
    a, b = np.broadcast_arrays(a, b)
    frac = np.arange(steps, 0, -1, dtype=float) / steps  # 1, ..., 1/steps
    cand = np.rint(a[..., None, :] + frac[:, None] * (b - a)[..., None, :]).astype(np.int64)  # (..., S, 2)
    bad = trap(grid, a[..., None, :], cand) | np.all(cand == a[..., None, :], axis=-1)
    good = ~bad
    first = np.argmax(good, axis=-1)
    any_ok = np.any(good, axis=-1)
    pick = np.take_along_axis(cand, first[..., None, None], axis=-2)[..., 0, :]
    out = np.where(any_ok[..., None], pick, a)
    return out, any_ok
