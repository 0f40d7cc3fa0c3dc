"""Line of sight from the base station to every grid cell, decided by the obstacle map.

Geometry in cell units: cell ``(x, y) = (col, row)`` is the closed square
``[x, x+1] x [y, y+1]``; a ray runs from the BS position to the free target cell's
centre. Convention: the ray is blocked (NLOS) when it meets an obstacle square,
touching an edge or a corner included, so a diagonal wall of corner-sharing cells is
opaque. Obstacle cells themselves are reported NLOS (they get PER 1 anyway).

Two implementations of the same rule, equal cell for cell:
- :func:`los_mask` (fast, used by the PER map): an angular shadow map. Directions from
  the BS are split into bins (``bins_per_cell`` per cell of arc at the farthest cell);
  each obstacle is registered in the bins its angular span overlaps. A cell nearer
  than every obstacle of its bin is LOS, one behind an obstacle covering its whole bin
  is NLOS, and only the few remaining cells near shadow edges are tested exactly
  against the obstacles of their bin.
- :func:`los_mask_exact` (reference, slow): every ray against every obstacle square.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_EPS = 1e-9


def _n_bins_for(shape: tuple[int, int], src_xy: np.ndarray, bins_per_cell: float) -> int:
    h, w = shape
    corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], dtype=float)
    r_max = float(np.max(np.hypot(*(corners - src_xy).T)))
    return max(64, int(np.ceil(2.0 * np.pi * r_max * bins_per_cell)))


def _ray_box_entry(ox, oy, ux, uy, x0, y0):
    """Entry distance t >= 0 of rays (ox, oy) + t (ux, uy) into boxes [x0, x0+1] x [y0, y0+1]; inf on miss."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_x = np.where(np.abs(ux) > _EPS, 1.0 / np.where(np.abs(ux) > _EPS, ux, 1.0), np.inf)
        inv_y = np.where(np.abs(uy) > _EPS, 1.0 / np.where(np.abs(uy) > _EPS, uy, 1.0), np.inf)
        tx1, tx2 = (x0 - ox) * inv_x, (x0 + 1.0 - ox) * inv_x
        ty1, ty2 = (y0 - oy) * inv_y, (y0 + 1.0 - oy) * inv_y
    # Rays parallel to an axis: inside the slab -> (-inf, inf), outside -> miss.
    par_x = np.abs(ux) <= _EPS
    par_y = np.abs(uy) <= _EPS
    in_x = (ox >= x0 - _EPS) & (ox <= x0 + 1.0 + _EPS)
    in_y = (oy >= y0 - _EPS) & (oy <= y0 + 1.0 + _EPS)
    txmin = np.where(par_x, np.where(in_x, -np.inf, np.inf), np.minimum(tx1, tx2))
    txmax = np.where(par_x, np.where(in_x, np.inf, -np.inf), np.maximum(tx1, tx2))
    tymin = np.where(par_y, np.where(in_y, -np.inf, np.inf), np.minimum(ty1, ty2))
    tymax = np.where(par_y, np.where(in_y, np.inf, -np.inf), np.maximum(ty1, ty2))
    t_in = np.maximum(txmin, tymin)
    t_out = np.minimum(txmax, tymax)
    hit = (t_in <= t_out + _EPS) & (t_out >= 0.0)
    return np.where(hit, np.maximum(t_in, 0.0), np.inf)


def _spans(x0, y0, sx, sy):
    """Closed angular span [lo, hi] (unwrapped, hi - lo < pi) of squares seen from (sx, sy)."""
    a_c = np.arctan2(y0 + 0.5 - sy, x0 + 0.5 - sx)
    dx = np.stack([x0, x0 + 1, x0, x0 + 1], axis=-1) - sx
    dy = np.stack([y0, y0, y0 + 1, y0 + 1], axis=-1) - sy
    rel = np.angle(np.exp(1j * (np.arctan2(dy, dx) - a_c[:, None])))
    return a_c + rel.min(axis=1), a_c + rel.max(axis=1)


@dataclass(frozen=True)
class ShadowMap:
    """Angular index of the obstacles seen from one source (see :func:`shadow_map`)."""

    n_bins: int
    near: np.ndarray  # (n_bins,) min distance to any obstacle overlapping the bin
    full: np.ndarray  # (n_bins,) min over obstacles covering the whole bin of their max entry distance
    start: np.ndarray  # (n_bins + 1,) CSR offsets into ``obst``
    obst: np.ndarray  # obstacle indices per bin, sorted by bin
    x0: np.ndarray
    y0: np.ndarray


def shadow_map(occupied: np.ndarray, src_xy, n_bins: int) -> ShadowMap:
    """Register every obstacle square in the direction bins its angular span overlaps."""
    occupied = np.asarray(occupied, dtype=bool)
    sx, sy = (float(v) for v in src_xy)
    rows, cols = np.nonzero(occupied)
    x0, y0 = cols.astype(float), rows.astype(float)
    d_bin = 2.0 * np.pi / n_bins
    lo, hi = _spans(x0, y0, sx, sy)
    inside = (sx >= x0) & (sx <= x0 + 1) & (sy >= y0) & (sy <= y0 + 1)
    k_lo = np.floor((lo + np.pi) / d_bin).astype(np.int64)
    k_hi = np.floor((hi + np.pi) / d_bin).astype(np.int64)
    k_lo = np.where(inside, 0, k_lo)
    k_hi = np.where(inside, n_bins - 1, k_hi)
    count = k_hi - k_lo + 1
    owner = np.repeat(np.arange(rows.size), count)
    first = np.repeat(np.cumsum(count) - count, count)
    k = np.repeat(k_lo, count) + (np.arange(owner.size) - first)
    near_o = np.hypot(np.maximum.reduce([x0 - sx, np.zeros_like(x0), sx - x0 - 1]),
                      np.maximum.reduce([y0 - sy, np.zeros_like(y0), sy - y0 - 1]))
    e_lo, e_hi = -np.pi + k * d_bin, -np.pi + (k + 1) * d_bin
    covers = (lo[owner] <= e_lo) & (hi[owner] >= e_hi) & ~inside[owner]
    t_lo = _ray_box_entry(sx, sy, np.cos(e_lo), np.sin(e_lo), x0[owner], y0[owner])
    t_hi = _ray_box_entry(sx, sy, np.cos(e_hi), np.sin(e_hi), x0[owner], y0[owner])
    t_full = np.where(covers, np.maximum(t_lo, t_hi), np.inf)
    kb = k % n_bins
    near = np.full(n_bins, np.inf)
    full = np.full(n_bins, np.inf)
    np.minimum.at(near, kb, near_o[owner])
    np.minimum.at(full, kb, t_full)
    order = np.argsort(kb, kind="stable")
    start = np.concatenate([[0], np.cumsum(np.bincount(kb, minlength=n_bins))])
    return ShadowMap(n_bins, near, full, start, owner[order], x0, y0)


def los_mask(occupied: np.ndarray, src_xy, bins_per_cell: float = 1.0) -> np.ndarray:
    """Bool (H, W): True where the BS at ``src_xy`` (cell units) sees the free cell's centre.

    Same answer as :func:`los_mask_exact`: cells nearer than every obstacle in their
    direction bin are LOS, cells behind an obstacle covering the whole bin are NLOS, and
    the rest are tested exactly against the obstacles registered in their bin.
    """
    occupied = np.asarray(occupied, dtype=bool)
    src = np.asarray(src_xy, dtype=float)
    h, w = occupied.shape
    los = ~occupied
    if not occupied.any():
        return los
    n_bins = _n_bins_for((h, w), src, bins_per_cell)
    sm = shadow_map(occupied, src, n_bins)
    fy, fx = np.nonzero(~occupied)
    ddx, ddy = fx + 0.5 - src[0], fy + 0.5 - src[1]
    r = np.hypot(ddx, ddy)
    k = np.floor((np.arctan2(ddy, ddx) + np.pi) / (2.0 * np.pi / n_bins)).astype(np.int64) % n_bins
    sure_blocked = r > sm.full[k] + 1e-7
    ambiguous = ~sure_blocked & (r >= sm.near[k] - 1e-7)
    los[fy[sure_blocked], fx[sure_blocked]] = False
    ai = np.nonzero(ambiguous)[0]
    if ai.size:
        ka = k[ai]
        cnt = sm.start[ka + 1] - sm.start[ka]
        cell = np.repeat(np.arange(ai.size), cnt)
        first = np.repeat(np.cumsum(cnt) - cnt, cnt)
        o = sm.obst[np.repeat(sm.start[ka], cnt) + (np.arange(cell.size) - first)]
        rr = np.maximum(r[ai], _EPS)
        ux, uy = ddx[ai] / rr, ddy[ai] / rr
        t = _ray_box_entry(src[0], src[1], ux[cell], uy[cell], sm.x0[o], sm.y0[o])
        hit = t <= rr[cell] + _EPS
        blocked = np.bincount(cell, weights=hit, minlength=ai.size) > 0
        b = ai[blocked]
        los[fy[b], fx[b]] = False
    return los


def los_mask_exact(occupied: np.ndarray, src_xy, chunk: int = 256) -> np.ndarray:
    """Reference LOS: every ray tested against every obstacle square (O(cells x obstacles); small maps)."""
    occupied = np.asarray(occupied, dtype=bool)
    src = np.asarray(src_xy, dtype=float)
    h, w = occupied.shape
    oy, ox = np.nonzero(occupied)
    yy, xx = np.mgrid[0:h, 0:w]
    tx, ty = xx.ravel(), yy.ravel()
    out = np.ones(tx.size, dtype=bool)
    if ox.size == 0:
        return out.reshape(h, w)
    for s in range(0, tx.size, chunk):
        cx, cy = tx[s : s + chunk, None], ty[s : s + chunk, None]
        dx, dy = cx + 0.5 - src[0], cy + 0.5 - src[1]
        r = np.maximum(np.hypot(dx, dy), _EPS)
        t = _ray_box_entry(src[0], src[1], dx / r, dy / r, ox[None, :].astype(float), oy[None, :].astype(float))
        out[s : s + chunk] = ~np.any(t <= r + _EPS, axis=1)
    return out.reshape(h, w) & ~occupied
