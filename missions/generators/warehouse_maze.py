"""A warehouse maze: 200 m x 150 m at 0.5 m cells, rack walls with many dead ends.

``python -m missions.generators.warehouse_maze [--seed S] [--out DIR] [--png FILE]``.

Why: stresses what the plant does not. Resolution is not 1 m (v_max = 10 cells per
iteration), free space is a braided maze (a random depth-first perfect maze over
10 m bays, with 10 % of its walls removed so a few loops exist) whose corridors end in
many dead ends, and the leak sits in a corner bay far from the central base station,
so nearly every straight PSO move is blocked and detours are long.
"""

from __future__ import annotations

import numpy as np

from missions.grid import OccupancyGrid

from .canvas import Canvas
from .common import generator_main

NAME = "warehouse_maze"
DEFAULT_SEED = 7
WIDTH_M, HEIGHT_M = 200.0, 150.0
RESOLUTION_M = 0.5
BAY_M = 10.0  # maze cell pitch: one rack-lined bay
RACK_M = 1.5  # rack depth (wall thickness)
BRAID = 0.10  # share of interior walls removed to create loops
LEAK_M = (182.25, 17.25)  # a south-east corner bay; must match the TOML
BASE_M = (100.25, 75.25)  # the central bay; must match the TOML


def maze_walls(nx: int, ny: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Perfect maze by randomised depth-first search. ``east[j, i]`` / ``north[j, i]``
    are True where the wall east of / north of bay ``(i, j)`` stands."""
    east = np.ones((ny, nx), dtype=bool)
    north = np.ones((ny, nx), dtype=bool)
    seen = np.zeros((ny, nx), dtype=bool)
    stack = [(int(rng.integers(nx)), int(rng.integers(ny)))]
    seen[stack[0][1], stack[0][0]] = True
    while stack:
        i, j = stack[-1]
        nbrs = [(i + di, j + dj) for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= i + di < nx and 0 <= j + dj < ny and not seen[j + dj, i + di]]
        if not nbrs:
            stack.pop()
            continue
        ni, nj = nbrs[int(rng.integers(len(nbrs)))]
        if ni != i:
            east[j, min(i, ni)] = False
        else:
            north[min(j, nj), i] = False
        seen[nj, ni] = True
        stack.append((ni, nj))
    return east, north


def build(rng: np.random.Generator) -> OccupancyGrid:
    """Draw the maze for one seed (no occupancy target: the maze sets it)."""
    cv = Canvas(WIDTH_M, HEIGHT_M, RESOLUTION_M)
    nx, ny = int(WIDTH_M // BAY_M), int(HEIGHT_M // BAY_M)
    east, north = maze_walls(nx, ny, rng)
    east &= rng.random(east.shape) >= BRAID
    north &= rng.random(north.shape) >= BRAID
    t = RACK_M / 2
    for j in range(ny):
        for i in range(nx):
            x, y = i * BAY_M, j * BAY_M
            if east[j, i] and i < nx - 1:
                cv.rect(x + BAY_M - t, y - t, x + BAY_M + t, y + BAY_M + t)
            if north[j, i] and j < ny - 1:
                cv.rect(x - t, y + BAY_M - t, x + BAY_M + t, y + BAY_M + t)
            if rng.random() < 0.3:  # a pallet stack in the bay
                px, py = x + float(rng.uniform(3, 6)), y + float(rng.uniform(3, 6))
                cv.rect(px, py, px + 1.5, py + 1.5)
    cv.outline(0.0, 0.0, WIDTH_M, HEIGHT_M, 1.0)
    cv.clear_disk(*BASE_M, 2.5)
    cv.clear_disk(*LEAK_M, 2.5)
    return cv.finish(None, rng, block_m=1.5)


def main(argv: list[str] | None = None) -> int:
    return generator_main(NAME, build, DEFAULT_SEED, {"leak": LEAK_M, "base": BASE_M}, argv)


if __name__ == "__main__":
    raise SystemExit(main())
