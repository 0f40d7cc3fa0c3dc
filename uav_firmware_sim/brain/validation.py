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

from . import _jit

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


_BUCKET_WORK = 1 << 14  # below this many (segments x max length) one padded pass beats bucketing
_QUICK_MIN = 256  # segments per call from which the O(1) certificates pay for their overhead
_PREFILTER_MIN = 8  # segments at least this long (cells, max axis) get the sampled pre-check


@lru_cache(maxsize=32)
def _clearance(grid: OccupancyGrid) -> np.ndarray:
    """Flattened (padded like ``_padded``) chessboard distance of every cell centre to the
    nearest occupied or off-map cell centre, capped at 255 (uint8; 0 = occupied)."""
    from scipy.ndimage import distance_transform_cdt

    pad = np.pad(grid.occupied, _PAD, constant_values=True)
    dist = distance_transform_cdt(~pad, metric="chessboard")
    return np.minimum(dist, 255).astype(np.uint8).ravel()


def _quick(grid: OccupancyGrid, a: np.ndarray, b: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """O(1) exact shortcuts for segments (M, 2) a -> b = a + d:

    - ``hit``: the cell of a or of b is occupied (a and b lie in the closed squares of their
      rounded cells): blocked.
    - ``clear``: D(c) - |a - c|_inf - |d|_inf >= 1 with c = round(a) and D the chessboard
      clearance: every point q of the segment is within |a - c| + |d| of c, hence at least
      1 (> 1/2 + EPS) from every occupied cell centre, so it touches no occupied square: free.
    """
    clr = _clearance(grid)
    stride = grid.width_cells + 2 * _PAD
    lim_x, lim_y = grid.width_cells + _PAD - 1, grid.height_cells + _PAD - 1
    ca = np.rint(a)
    ia = (_clamp(ca[:, 1].copy(), -_PAD, lim_y) + _PAD) * stride + _clamp(ca[:, 0].copy(), -_PAD, lim_x) + _PAD
    cb = np.rint(b)
    ib = (_clamp(cb[:, 1], -_PAD, lim_y) + _PAD) * stride + _clamp(cb[:, 0], -_PAD, lim_x) + _PAD
    da = clr[ia]
    hit = (da == 0) | (clr[ib] == 0)
    e = np.abs(a - ca).max(axis=1)
    clear = da - e - np.abs(d).max(axis=1) >= 1.0
    return hit, clear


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


def segment_blocked(grid: OccupancyGrid, p_from: np.ndarray, p_to: np.ndarray, _prefilter: bool = True,
                    _jit_ok: bool = True) -> np.ndarray:
    """True where the straight segment p_from -> p_to touches an occupied or off-map cell.

    With numba installed, calls of at least ``_jit.MIN_SEGMENTS`` segments run the exact test
    as one compiled loop per segment (:func:`uav_firmware_sim.brain._jit.blocked`); the numpy
    path below (``_jit_ok=False``) is the reference and gives the same results."""
    a = np.asarray(p_from, dtype=float)
    b = np.asarray(p_to, dtype=float)
    if a.shape != b.shape:
        a, b = np.broadcast_arrays(a, b)
    shape = a.shape[:-1]
    if a.size == 0:
        return np.zeros(shape, dtype=bool)
    if _jit_ok and _prefilter and _jit.enabled() and a.size >= 2 * _jit.MIN_SEGMENTS:
        return _blocked_compiled(grid, a, b).reshape(shape)
    if _prefilter and a.size >= 2 * _QUICK_MIN:
        # O(1) certificates first (endpoint in an obstacle; wide clearance around the start);
        # the remaining segments take the sampled / exact path (same results, less work)
        a2, b2 = a.reshape(-1, 2), b.reshape(-1, 2)
        out, clear = _quick(grid, a2, b2, b2 - a2)
        rest = ~out & ~clear
        if rest.any():
            out[rest] = _staged(grid, a2[rest], b2[rest])
        return out.reshape(shape)
    return _staged(grid, a, b, exact_only=not _prefilter)


def _blocked_compiled(grid: OccupancyGrid, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    flat, stride = _padded(grid)
    a2 = np.ascontiguousarray(a.reshape(-1, 2))
    b2 = np.ascontiguousarray(b.reshape(-1, 2))
    out = np.empty(len(a2), dtype=bool)
    return _jit.blocked(a2, b2, flat, stride, _PAD, grid.width_cells + _PAD - 1, grid.height_cells + _PAD - 1, out)


def _staged(grid: OccupancyGrid, a: np.ndarray, b: np.ndarray, exact_only: bool = False) -> np.ndarray:
    """Segments (..., 2): length buckets, the sampled shortcuts for long ones, then the
    exact supercover test (``exact_only``: the exact test alone)."""
    shape = a.shape[:-1]
    d = b - a
    ad = np.abs(d)
    n = int(ad.max()) + 1
    if n > 16 and a.ndim == 2 and len(a) > 1 and len(a) * n > _BUCKET_WORK:
        # mixed lengths: bucket so short ones are not padded (small calls: padding is cheaper)
        lens = ad.max(axis=-1)
        bucket = np.ceil(np.log2(lens + 2.0)).astype(np.int64)
        if len(np.unique(bucket)) > 1:
            out = np.zeros(len(a), dtype=bool)
            for k in np.unique(bucket):
                sel = bucket == k
                out[sel] = _staged(grid, a[sel], b[sel], exact_only)
            return out
    if not exact_only and n > _PREFILTER_MIN:
        # long segments: one clearance lookup per sampled point proves most of them blocked
        # or free; the exact supercover test below runs only for the rest (same results)
        a2, d2 = a.reshape(-1, 2), d.reshape(-1, 2)
        out, clear = _sampled(grid, a2, d2, n - 1)
        rest = ~out & ~clear
        if rest.any():
            out[rest] = _staged(grid, a2[rest], a2[rest] + d2[rest], exact_only=True)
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
