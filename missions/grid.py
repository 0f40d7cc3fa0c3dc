"""The occupancy grid every package shares, and the metre <-> cell conversions."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """Obstacle map. ``occupied[row, col]`` with row 0 at the map's south edge (y = origin_y).

    Cells are addressed as integer ``(col, row)`` = ``(x, y)`` pairs; a cell's centre is
    ``origin_m + (cell + 0.5) * resolution_m``. Unknown map_server cells count as occupied.
    """

    occupied: np.ndarray  # bool, shape (H, W)
    resolution_m: float
    origin_m: tuple[float, float]

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupied.shape  # (H, W)

    @property
    def width_cells(self) -> int:
        return int(self.occupied.shape[1])

    @property
    def height_cells(self) -> int:
        return int(self.occupied.shape[0])

    @property
    def extent_m(self) -> tuple[float, float]:
        return (self.width_cells * self.resolution_m, self.height_cells * self.resolution_m)

    @property
    def occupancy(self) -> float:
        return float(self.occupied.mean())

    def cell_of(self, pos_m: np.ndarray) -> np.ndarray:
        """Cell index ``(..., 2)`` int of local positions in metres (not clipped)."""
        pos = np.asarray(pos_m, dtype=float)
        return np.floor((pos - np.asarray(self.origin_m)) / self.resolution_m).astype(np.int64)

    def center_m(self, cells: np.ndarray) -> np.ndarray:
        """Local metres of cell centres."""
        c = np.asarray(cells, dtype=float)
        return np.asarray(self.origin_m) + (c + 0.5) * self.resolution_m

    def inside(self, cells: np.ndarray) -> np.ndarray:
        c = np.asarray(cells)
        return (c[..., 0] >= 0) & (c[..., 0] < self.width_cells) & (c[..., 1] >= 0) & (c[..., 1] < self.height_cells)

    def is_free(self, cells: np.ndarray) -> np.ndarray:
        """True where the cell is on the map and free."""
        c = np.asarray(cells)
        ok = self.inside(c)
        x = np.clip(c[..., 0], 0, self.width_cells - 1)
        y = np.clip(c[..., 1], 0, self.height_cells - 1)
        return ok & ~self.occupied[y, x]
