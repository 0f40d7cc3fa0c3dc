"""Move validation: the paper's Trap indicator, generalised to straight moves, and repair.

A move ``p_from -> p_to`` between cell centres is valid when ``p_to`` is a free cell on the
map and the straight segment touches no obstacle cell. "Touches" is the supercover of the
segment: every cell whose closed square contains a point of the segment, so a diagonal
move through a cell corner is blocked when either side cell is occupied (no corner
cutting). Vectorised over any leading batch shape.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from missions.grid import OccupancyGrid

_EPS = 1e-9


def free(grid: OccupancyGrid, cells: np.ndarray) -> np.ndarray:
    """True where ``cells`` (..., 2) are on the map and free."""
    return grid.is_free(np.asarray(cells, dtype=np.int64))


_PAD = 8


@lru_cache(maxsize=32)
def _padded(grid: OccupancyGrid) -> tuple[np.ndarray, int]:
    """Flattened occupancy with a ``_PAD``-cell occupied border, and its row stride."""
    pad = np.pad(grid.occupied, _PAD, constant_values=True)
    return pad.ravel(), pad.shape[1]


def _clamp(v: np.ndarray, lo: int, hi: int) -> np.ndarray:
    np.maximum(v, lo, out=v)
    np.minimum(v, hi, out=v)
    return v.astype(np.int64)


_PREFILTER_MIN = 8  # segments at least this long (cells, max axis) get the sampled pre-check


@lru_cache(maxsize=32)
def _clearance(grid: OccupancyGrid) -> np.ndarray:
    """Flattened (padded like ``_padded``) chessboard distance of every cell to the nearest
    occupied or off-map cell, capped at 2 (uint8: 0 occupied, 1 next to one, 2 clear)."""
    from scipy.ndimage import distance_transform_cdt

    pad = np.pad(grid.occupied, _PAD, constant_values=True)
    dist = distance_transform_cdt(~pad, metric="chessboard")
    return np.minimum(dist, 2).astype(np.uint8).ravel()


def _sampled(grid: OccupancyGrid, a: np.ndarray, d: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Exact shortcuts of the supercover test for segments (M, 2) of max-axis length <= m,
    from points q_k = a + t_k d at steps <= 1/2 cell per axis and their rounded cells c_k:

    - ``hit``: some c_k is occupied (or off the map). q_k lies in the closed square of c_k,
      so the segment touches an occupied square: blocked.
    - ``clear``: every c_k has chessboard clearance >= 2. Every point q of the segment is
      within 1/4 (per axis) of some q_k, so within 3/4 of c_k and >= 1.25 from the centre
      of every occupied cell: it touches no occupied square (margin 0.75 >> EPS): free.
    Segments with neither need the exact test."""
    clr = _clearance(grid)
    stride = grid.width_cells + 2 * _PAD
    t = np.arange(2 * m + 1, dtype=float) / max(2 * m, 1)
    lim_x, lim_y = grid.width_cells + _PAD - 1, grid.height_cells + _PAD - 1
    cx = _clamp(np.rint(a[:, None, 0] + t * d[:, None, 0]), -_PAD, lim_x) + _PAD
    cy = _clamp(np.rint(a[:, None, 1] + t * d[:, None, 1]), -_PAD, lim_y) + _PAD
    c = clr[cy * stride + cx]
    return (c == 0).any(axis=-1), (c >= 2).all(axis=-1)


def segment_blocked(grid: OccupancyGrid, p_from: np.ndarray, p_to: np.ndarray, _prefilter: bool = True) -> np.ndarray:
    """True where the straight segment p_from -> p_to touches an occupied or off-map cell."""
    a = np.asarray(p_from, dtype=float)
    b = np.asarray(p_to, dtype=float)
    if a.shape != b.shape:
        a, b = np.broadcast_arrays(a, b)
    shape = a.shape[:-1]
    if a.size == 0:
        return np.zeros(shape, dtype=bool)
    d = b - a
    ad = np.abs(d)
    n = int(ad.max()) + 1
    if n > 16 and a.ndim == 2 and len(a) > 1:  # mixed lengths: bucket so short ones are not padded
        lens = ad.max(axis=-1)
        bucket = np.ceil(np.log2(lens + 2.0)).astype(np.int64)
        if len(np.unique(bucket)) > 1:
            out = np.zeros(len(a), dtype=bool)
            for k in np.unique(bucket):
                sel = bucket == k
                out[sel] = segment_blocked(grid, a[sel], b[sel], _prefilter)
            return out
    if _prefilter and n > _PREFILTER_MIN:
        # long segments: one clearance lookup per sampled point proves most of them blocked
        # or free; the exact supercover test below runs only for the rest (same results)
        a2, d2 = a.reshape(-1, 2), d.reshape(-1, 2)
        out, clear = _sampled(grid, a2, d2, n - 1)
        rest = ~out & ~clear
        if rest.any():
            out[rest] = segment_blocked(grid, a2[rest], a2[rest] + d2[rest], _prefilter=False)
        return out.reshape(shape)
    flat, stride = _padded(grid)
    j = np.arange(n, dtype=float) + 0.5
    # crossing parameters of the x = k + 1/2 and y = k + 1/2 lines; unused slots -> t = 1 (end)
    t = np.concatenate(
        [np.where(j < ad[..., :1], j / np.maximum(ad[..., :1], 1.0), 1.0),
         np.where(j < ad[..., 1:], j / np.maximum(ad[..., 1:], 1.0), 1.0),
         np.zeros(shape + (1,))], axis=-1)  # (..., 2n+1), the 0 = start point
    px = a[..., :1] + t * d[..., :1]
    py = a[..., 1:] + t * d[..., 1:]
    lim_x, lim_y = grid.width_cells + _PAD - 1, grid.height_cells + _PAD - 1
    lox = _clamp(np.ceil(px - 0.5 - _EPS), -_PAD, lim_x) + _PAD
    hix = _clamp(np.floor(px + 0.5 + _EPS), -_PAD, lim_x) + _PAD
    loy = _clamp(np.ceil(py - 0.5 - _EPS), -_PAD, lim_y) + _PAD
    hiy = _clamp(np.floor(py + 0.5 + _EPS), -_PAD, lim_y) + _PAD
    loy *= stride
    hiy *= stride
    hit = flat[loy + lox] | flat[loy + hix] | flat[hiy + lox] | flat[hiy + hix]
    return hit.any(axis=-1)


def trap(grid: OccupancyGrid, p_from: np.ndarray, p_to: np.ndarray) -> np.ndarray:
    """The Trap indicator of a move: off map, inside an obstacle, or crossing one."""
    return segment_blocked(grid, p_from, p_to)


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
