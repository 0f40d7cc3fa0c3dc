"""An open field: 1000 m x 1000 m at 2 m cells, about 3 % obstacles.

``python -m missions.generators.open_field [--seed S] [--out DIR] [--png FILE]``.

Why: the other extreme from the plant. Large, nearly free, few traps: scattered farm
buildings, tree clumps and two hedgerows with gaps. Stresses range (the leak is
~390 m from the base, so the radio PER at the far side matters more than obstacles),
coarse resolution (2 m cells, v_max = 2.5 cells per iteration) and plain PSO
convergence with little need for detours.
"""

from __future__ import annotations

import numpy as np

from missions.grid import OccupancyGrid

from .canvas import Canvas
from .common import generator_main

NAME = "open_field"
DEFAULT_SEED = 3
SIZE_M = 1000.0
RESOLUTION_M = 2.0
TARGET_OCCUPANCY = 0.03
LEAK_M = (771.0, 233.0)  # far south-east quadrant; must match the TOML
BASE_M = (501.0, 501.0)  # map centre; must match the TOML


def build(rng: np.random.Generator) -> OccupancyGrid:
    """Draw the field for one seed and top it up to 3 % with small sheds."""
    cv = Canvas(SIZE_M, SIZE_M, RESOLUTION_M)
    for _ in range(14):  # farm buildings 10-40 m
        w, h = rng.uniform(10, 40, size=2)
        x, y = rng.uniform(20, SIZE_M - 60, size=2)
        cv.rect(float(x), float(y), float(x + w), float(y + h))
    for _ in range(25):  # tree clumps
        cx, cy = rng.uniform(20, SIZE_M - 20, size=2)
        for _ in range(int(rng.integers(3, 8))):
            dx, dy = rng.normal(0.0, 8.0, size=2)
            cv.disk(float(cx + dx), float(cy + dy), float(rng.uniform(2.0, 5.0)))
    cv.pipe_rack(50.0, 350.0, 950.0, 350.0, 4.0, 120.0, 20.0, rng)  # hedgerows with gaps
    cv.pipe_rack(650.0, 50.0, 650.0, 950.0, 4.0, 120.0, 20.0, rng)
    cv.mark_fillable(0.0, 0.0, SIZE_M, SIZE_M)
    cv.clear_disk(*BASE_M, 15.0)
    cv.clear_disk(*LEAK_M, 15.0)
    return cv.finish(TARGET_OCCUPANCY, rng, block_m=6.0)


def main(argv: list[str] | None = None) -> int:
    return generator_main(NAME, build, DEFAULT_SEED, {"leak": LEAK_M, "base": BASE_M}, argv)


if __name__ == "__main__":
    raise SystemExit(main())
