"""Colour PNG preview of an occupancy grid with marked points (for eyeballing maps)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from missions.grid import OccupancyGrid

_COLOURS = {"leak": (220, 30, 30), "base": (30, 90, 220)}


def render_png(grid: OccupancyGrid, path: str | Path, marks_m: dict[str, tuple[float, float]], scale: int = 1) -> Path:
    """Write free cells white, obstacles dark grey, marks as crosses; north up."""
    rgb = np.where(grid.occupied[..., None], np.uint8(60), np.uint8(250)).repeat(3, axis=2).astype(np.uint8)
    arm = max(3, grid.width_cells // 100)
    for label, pos in marks_m.items():
        c, r = (int(v) for v in grid.cell_of(np.asarray(pos)))
        colour = _COLOURS.get(label, (20, 160, 20))
        for d in range(-arm, arm + 1):
            for rr, cc in ((r + d, c + d), (r + d, c - d), (r, c + d), (r + d, c)):
                if 0 <= rr < grid.height_cells and 0 <= cc < grid.width_cells:
                    rgb[rr, cc] = colour
    img = Image.fromarray(rgb[::-1], mode="RGB")
    if scale != 1:
        img = img.resize((img.width * scale, img.height * scale), Image.NEAREST)
    path = Path(path)
    img.save(path)
    return path
