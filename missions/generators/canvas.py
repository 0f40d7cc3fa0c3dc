"""Drawing primitives for map generators, in metres on a boolean occupancy raster.

Why: the generators describe plants and warehouses in metres (walls, tanks, pipe
racks, U-shaped bays); this module turns those shapes into cells once, for any
resolution, and owns the shared finishing steps (fill closed pockets, hit an exact
obstacle occupancy with small machinery blocks, refuse a disconnected result).
A cell belongs to a shape when its centre lies inside it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from missions.connectivity import fill_pockets, label_free
from missions.grid import OccupancyGrid


@dataclass
class Canvas:
    """Mutable raster used while generating one map. ``occ[row, col]``, row 0 south."""

    width_m: float
    height_m: float
    resolution_m: float
    occ: np.ndarray = field(init=False)
    keep_clear: np.ndarray = field(init=False)  # cells never filled by finishing steps
    fillable: np.ndarray = field(init=False)  # where finishing blocks may go

    def __post_init__(self) -> None:
        w = int(round(self.width_m / self.resolution_m))
        h = int(round(self.height_m / self.resolution_m))
        self.occ = np.zeros((h, w), dtype=bool)
        self.keep_clear = np.zeros((h, w), dtype=bool)
        self.fillable = np.zeros((h, w), dtype=bool)
        centres = (np.arange(max(w, h)) + 0.5) * self.resolution_m
        self._xc = centres[:w]
        self._yc = centres[:h]

    # ---- cell masks of shapes (metres) -------------------------------------------
    def _box(self, x0: float, y0: float, x1: float, y1: float) -> tuple[slice, slice]:
        xa, xb = sorted((x0, x1))
        ya, yb = sorted((y0, y1))
        c0, c1 = np.searchsorted(self._xc, [xa, xb])
        r0, r1 = np.searchsorted(self._yc, [ya, yb])
        return slice(int(r0), int(r1)), slice(int(c0), int(c1))

    def _disk_mask(self, cx: float, cy: float, radius_m: float) -> np.ndarray:
        return (self._xc[None, :] - cx) ** 2 + (self._yc[:, None] - cy) ** 2 <= radius_m**2

    # ---- drawing -----------------------------------------------------------------
    def rect(self, x0: float, y0: float, x1: float, y1: float, value: bool = True) -> None:
        """Solid axis-aligned rectangle between two corners (a building, a wall)."""
        self.occ[self._box(x0, y0, x1, y1)] = value

    def disk(self, cx: float, cy: float, radius_m: float, value: bool = True) -> None:
        """Solid circle (a storage tank, a reactor, a tree)."""
        self.occ[self._disk_mask(cx, cy, radius_m)] = value

    def outline(
        self, x0: float, y0: float, x1: float, y1: float, thick_m: float,
        gaps: tuple[tuple[str, float, float], ...] = (),
    ) -> None:
        """Rectangle outline inside the box (a bund wall, a fence) with gates.

        ``gaps`` are ``(side, centre_m, width_m)`` with side in ``"nsew"``; ``centre_m``
        is measured along the side from its west / south end.
        """
        t = thick_m
        self.rect(x0, y0, x1, y0 + t)
        self.rect(x0, y1 - t, x1, y1)
        self.rect(x0, y0, x0 + t, y1)
        self.rect(x1 - t, y0, x1, y1)
        for side, centre, width in gaps:
            a, b = centre - width / 2, centre + width / 2
            if side == "s":
                self.rect(x0 + a, y0, x0 + b, y0 + t, False)
            elif side == "n":
                self.rect(x0 + a, y1 - t, x0 + b, y1, False)
            elif side == "w":
                self.rect(x0, y0 + a, x0 + t, y0 + b, False)
            elif side == "e":
                self.rect(x1 - t, y0 + a, x1, y0 + b, False)
            else:
                raise ValueError(f"gap side must be one of n, s, e, w, got {side!r}")

    def u_bay(self, x0: float, y0: float, x1: float, y1: float, thick_m: float, open_side: str) -> None:
        """Three-walled bay open on ``open_side``: a dead end that traps a greedy swarm."""
        gap_len = {"n": x1 - x0, "s": x1 - x0, "e": y1 - y0, "w": y1 - y0}[open_side]
        self.outline(x0, y0, x1, y1, thick_m, gaps=((open_side, gap_len / 2, gap_len - 2 * thick_m),))

    def pipe_rack(
        self, x0: float, y0: float, x1: float, y1: float, width_m: float,
        segment_m: float, gap_m: float, rng: np.random.Generator,
    ) -> None:
        """Long thin obstacle along a horizontal or vertical line, broken by gaps."""
        horizontal = abs(x1 - x0) >= abs(y1 - y0)
        start, stop = (min(x0, x1), max(x0, x1)) if horizontal else (min(y0, y1), max(y0, y1))
        pos = start + float(rng.uniform(0.0, segment_m / 2))
        while pos < stop:
            end = min(pos + segment_m * float(rng.uniform(0.7, 1.3)), stop)
            if horizontal:
                self.rect(pos, y0 - width_m / 2, end, y0 + width_m / 2)
            else:
                self.rect(x0 - width_m / 2, pos, x0 + width_m / 2, end)
            pos = end + gap_m

    def machinery_row(
        self, x: float, y: float, count: int, size_m: float, pitch_m: float, vertical: bool = False
    ) -> None:
        """A row of square machinery blocks (pumps, compressors) starting at ``(x, y)``."""
        for i in range(count):
            bx, by = (x, y + i * pitch_m) if vertical else (x + i * pitch_m, y)
            self.rect(bx, by, bx + size_m, by + size_m)

    def clear_disk(self, cx: float, cy: float, radius_m: float) -> None:
        """Free a disk and protect it from finishing blocks (around the leak, the base)."""
        mask = self._disk_mask(cx, cy, radius_m)
        self.occ[mask] = False
        self.keep_clear |= mask

    def mark_fillable(self, x0: float, y0: float, x1: float, y1: float) -> None:
        """Allow finishing blocks in this box (plot interiors, never roads)."""
        self.fillable[self._box(x0, y0, x1, y1)] = True

    # ---- finishing ---------------------------------------------------------------
    def finish(self, target_occupancy: float | None, rng: np.random.Generator, block_m: float) -> OccupancyGrid:
        """Fill closed pockets, top up to ``target_occupancy`` and return the grid.

        Top-up blocks are ``block_m`` squares (plus one last partial strip) placed on a
        lattice of pitch ``2 block_m`` (rows of machinery, not blobs) on fillable cells
        whose one-cell ring is free, so free space stays connected.
        """
        self.occ = fill_pockets(self.occ & ~self.keep_clear)
        if target_occupancy is not None:
            self._top_up(target_occupancy, rng, block_m)
        labels, n = label_free(~self.occ)
        if n != 1:
            raise RuntimeError(f"generated map has {n} free components, expected 1")
        return OccupancyGrid(occupied=self.occ.copy(), resolution_m=self.resolution_m, origin_m=(0.0, 0.0))

    def _top_up(self, target: float, rng: np.random.Generator, block_m: float) -> None:
        h, w = self.occ.shape
        need = int(round(target * self.occ.size)) - int(self.occ.sum())
        if need < 0:
            raise RuntimeError(
                f"layout already has occupancy {self.occ.mean():.4f} above the target {target:.4f}"
            )
        k = max(1, int(round(block_m / self.resolution_m)))
        pitch = 2 * k + 1
        tries = 0
        while need > 0:
            tries += 1
            if tries > 200_000:
                raise RuntimeError(f"could not place top-up blocks, {need} cells short of the target")
            bw = min(k, need) if need < k * k else k
            bh = 1 if need < k * k else k
            r = 1 + pitch * int(rng.integers(0, (h - bh - 2) // pitch))  # on a lattice: blocks line up
            c = 1 + pitch * int(rng.integers(0, (w - bw - 2) // pitch))  # in rows like machinery
            ring = self.occ[r - 1 : r + bh + 1, c - 1 : c + bw + 1]
            if ring.any() or not self.fillable[r : r + bh, c : c + bw].all():
                continue
            if self.keep_clear[r - 1 : r + bh + 1, c - 1 : c + bw + 1].any():
                continue
            self.occ[r : r + bh, c : c + bw] = True
            need -= bw * bh
