"""The paper's chemical plant: 600 m x 600 m, 1 m cells, 13.71 % obstacle occupancy.

``python -m missions.generators.paper_plant [--seed S] [--out DIR] [--png FILE]``; the
default seed rewrites ``missions/maps/paper_plant.{yaml,pgm}`` byte-identically.

Layout (not random blobs): a perimeter wall with four gates; a 4 x 4 grid of plots
between 12 m roads; pipe racks with gaps along three roads; plots are tank farms
(circular tanks inside a bund wall with one or two gates: a large dead end), process
units (buildings, reactors, U-shaped bays, machinery rows, an internal rack), a
warehouse block with narrow passages and loading bays, machinery yards and a rack yard.
The leak sits in a courtyard walled on its north, west and south sides (facing the
base station at the central road crossing), so a swarm coming from the centre must
detour through the east opening. A final top-up with small machinery blocks inside
plots hits the paper's occupancy exactly; closed pockets are filled so free space is
one 4-connected region.
"""

from __future__ import annotations

import numpy as np

from missions.grid import OccupancyGrid

from .canvas import Canvas
from .common import generator_main

NAME = "paper_plant"
DEFAULT_SEED = 20240613
SIZE_M = 600.0
RESOLUTION_M = 1.0
TARGET_OCCUPANCY = 0.1371  # paper, Simulation Setup
LEAK_M = (338.5, 271.5)  # "slightly offset from the map's center" (paper); must match the TOML
BASE_M = (300.5, 300.5)  # "base station at the center" (paper); must match the TOML
WALL_INSET_M = 6.0
WALL_M = 2.0
ROAD_CENTRES_M = (150.0, 300.0, 450.0)
ROAD_HALF_M = 6.0


def _plots() -> list[tuple[float, float]]:
    """(start, end) metres of the four plot bands between the wall and the roads."""
    edges = [WALL_INSET_M + WALL_M + 6.0] + [e for c in ROAD_CENTRES_M for e in (c - ROAD_HALF_M, c + ROAD_HALF_M)]
    edges.append(SIZE_M - WALL_INSET_M - WALL_M - 6.0)
    return [(edges[2 * i], edges[2 * i + 1]) for i in range(4)]


def tank_farm(cv: Canvas, x0: float, y0: float, x1: float, y1: float, rng: np.random.Generator) -> None:
    """Circular tanks in a grid inside a 1 m bund wall with one or two 6 m gates."""
    sides = list(rng.permutation(list("nsew")))[: int(rng.integers(1, 3))]
    gaps = tuple((s, float(rng.uniform(20, (x1 - x0 if s in "ns" else y1 - y0) - 20)), 6.0) for s in sides)
    cv.outline(x0 + 3, y0 + 3, x1 - 3, y1 - 3, 1.0, gaps)
    n = int(rng.integers(3, 5))
    pitch_x, pitch_y = (x1 - x0 - 14) / n, (y1 - y0 - 14) / n
    for i in range(n):
        for j in range(n):
            r = min(pitch_x, pitch_y) / 2 - float(rng.uniform(9.0, 12.0))
            cv.disk(x0 + 7 + (i + 0.5) * pitch_x, y0 + 7 + (j + 0.5) * pitch_y, r)


def _feature(cv: Canvas, x0: float, y0: float, x1: float, y1: float, kind: str, rng: np.random.Generator) -> None:
    """One sub-plot of a process unit."""
    w, h = x1 - x0, y1 - y0
    if kind == "building":
        bw, bh = w * float(rng.uniform(0.4, 0.65)), h * float(rng.uniform(0.35, 0.6))
        ox, oy = float(rng.uniform(0, w - bw)), float(rng.uniform(0, h - bh))
        cv.rect(x0 + ox, y0 + oy, x0 + ox + bw, y0 + oy + bh)
    elif kind == "bay":  # U-shaped dead end with machinery at its closed end
        side = str(rng.choice(list("nsew")))
        cv.u_bay(x0 + 2, y0 + 2, x1 - 2, y1 - 2, 1.5, side)
        cv.machinery_row(x0 + 8, y0 + h / 2 - 2, int((w - 16) // 7), 3.0, 7.0)
    elif kind == "reactors":
        n = int(rng.integers(2, 4))
        for i in range(n):
            for j in range(2):
                cv.disk(x0 + (i + 0.5) * w / n, y0 + (j + 0.5) * h / 2, min(w / n, h / 2) / 2 - 6.0)
    elif kind == "machinery":
        for j in range(int(h // 14)):
            cv.machinery_row(x0 + 3, y0 + 4 + 14 * j, int((w - 6) // 8), 3.0, 8.0)
    elif kind == "l_building":
        cv.rect(x0 + 4, y0 + 4, x1 - 4, y0 + h * 0.3)
        cv.rect(x0 + 4, y0 + 4, x0 + w * 0.3, y1 - 4)
    else:
        raise ValueError(f"unknown feature {kind!r}")


def process_unit(cv: Canvas, x0: float, y0: float, x1: float, y1: float, rng: np.random.Generator) -> None:
    """2 x 2 sub-plots (building, U-bay, reactors, machinery, L-building) and a central rack."""
    kinds = ["building", "bay", "reactors", "machinery", "l_building", "building", "bay"]
    xm, ym = (x0 + x1) / 2, (y0 + y1) / 2
    for sx0, sx1 in ((x0, xm - 5), (xm + 5, x1)):
        for sy0, sy1 in ((y0, ym - 5), (ym + 5, y1)):
            _feature(cv, sx0, sy0, sx1, sy1, str(rng.choice(kinds)), rng)
    cv.pipe_rack(x0, ym, x1, ym, 2.0, 25.0, 4.0, rng)


def warehouse_block(cv: Canvas, x0: float, y0: float, x1: float, y1: float, rng: np.random.Generator) -> None:
    """Big buildings separated by 3-4 m passages, with loading bays cut into them."""
    n = int(rng.integers(2, 4))
    pitch = (y1 - y0) / n
    for j in range(n):
        by1 = y0 + (j + 1) * pitch - float(rng.uniform(8.0, 14.0))
        by0 = by1 - 0.26 * pitch
        xm = (x0 + x1) / 2 + float(rng.uniform(-20.0, 20.0))
        cv.rect(x0 + 4, by0, xm - 1.5, by1)  # two halls with a 3 m passage between
        cv.rect(xm + 1.5, by0, x1 - float(rng.uniform(4.0, 30.0)), by1)
        for _ in range(int(rng.integers(1, 3))):  # loading bays: notches open to the passage
            bx = float(rng.uniform(x0 + 15, x1 - 30))
            cv.rect(bx, by1 - 12, bx + 14, by1, False)


def rack_yard(cv: Canvas, x0: float, y0: float, x1: float, y1: float, rng: np.random.Generator) -> None:
    """Parallel pipe racks 16 m apart with few gaps: long corridors and dead ends."""
    y = y0 + 6
    while y < y1 - 4:
        cv.pipe_rack(x0 + 2, y, x1 - 2, y, 3.0, 45.0, 5.0, rng)
        y += 16


def leak_unit(cv: Canvas, x0: float, y0: float, x1: float, y1: float, rng: np.random.Generator) -> None:
    """Process unit whose NW sub-plot is the leak courtyard, open to the east only."""
    process_unit(cv, x0, y0, x1, y1, rng)
    lx, ly = LEAK_M
    cv.rect(lx - 30, ly - 26, lx + 30, ly + 20, False)  # clear the courtyard's footprint
    cv.outline(lx - 22, ly - 18, lx + 22, ly + 16, 1.5, gaps=(("e", 17.0, 28.0),))
    cv.machinery_row(lx - 18, ly + 8, 4, 3.0, 8.0)  # pumps along the north wall
    cv.disk(lx + 8, ly - 8, 4.0)  # a reactor beside the leak


def machinery_yard(cv: Canvas, x0: float, y0: float, x1: float, y1: float, rng: np.random.Generator) -> None:
    """Rows of pumps and compressors over the whole plot."""
    _feature(cv, x0, y0, x1, y1, "machinery", rng)


def bay_unit(cv: Canvas, x0: float, y0: float, x1: float, y1: float, rng: np.random.Generator) -> None:
    """Three deep U-shaped bays (loading docks, alternately open north and south)."""
    for i in range(3):
        cv.u_bay(x0 + 5 + 45 * i, y0 + 10, x0 + 40 + 45 * i, y1 - 10, 1.5, "ns"[i % 2])


PLOT_TYPES = (  # [row from south][column from west]
    ("warehouse", "machinery", "tanks", "bay_unit"),
    ("tanks", "process", "leak", "process"),
    ("process", "warehouse", "process", "machinery"),
    ("tanks", "process", "racks", "tanks"),
)


def build(rng: np.random.Generator, max_attempts: int = 50) -> OccupancyGrid:
    """Draw the plant for one seed and finish it to the target occupancy.

    Layouts denser than the target (the random choices of one draw) are redrawn from
    the same generator, so every seed gives a map; the top-up then adds < 2 points.
    """
    for _ in range(max_attempts):
        cv = draw_layout(rng)
        if TARGET_OCCUPANCY - 0.02 <= cv.occ.mean() <= TARGET_OCCUPANCY - 0.0005:
            return cv.finish(TARGET_OCCUPANCY, rng, block_m=3.0)
    raise RuntimeError(f"no layout under the target occupancy in {max_attempts} attempts")


def draw_layout(rng: np.random.Generator) -> Canvas:
    """Wall, plots, racks and clear zones (before pocket filling and top-up)."""
    cv = Canvas(SIZE_M, SIZE_M, RESOLUTION_M)
    a, b = WALL_INSET_M, SIZE_M - WALL_INSET_M
    span = b - a
    cv.outline(a, a, b, b, WALL_M, gaps=tuple((s, span / 2 + off, 12.0) for s, off in
                                               (("n", -60.0), ("s", 90.0), ("e", 30.0), ("w", -120.0))))
    bands = _plots()
    draw = {
        "tanks": tank_farm, "process": process_unit, "leak": leak_unit, "warehouse": warehouse_block,
        "racks": rack_yard,
        "machinery": machinery_yard, "bay_unit": bay_unit,
    }
    for j, row in enumerate(PLOT_TYPES):
        for i, kind in enumerate(row):
            (x0, x1), (y0, y1) = bands[i], bands[j]
            draw[kind](cv, x0, y0, x1, y1, rng)
            cv.mark_fillable(x0, y0, x1, y1)
    for y in (150.0, 450.0):  # main racks on road centre lines, broken at random
        cv.pipe_rack(20.0, y, 580.0, y, 2.0, 40.0, 6.0, rng)
    cv.pipe_rack(450.0, 20.0, 450.0, 580.0, 2.0, 40.0, 6.0, rng)
    cv.clear_disk(*BASE_M, 10.0)
    cv.clear_disk(*LEAK_M, 6.0)
    return cv


def main(argv: list[str] | None = None) -> int:
    return generator_main(NAME, build, DEFAULT_SEED, {"leak": LEAK_M, "base": BASE_M}, argv)


if __name__ == "__main__":
    raise SystemExit(main())
