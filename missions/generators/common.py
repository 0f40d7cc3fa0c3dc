"""Shared command line of the map generators: ``--seed``, ``--out``, ``--png``.

Why: every generator must rewrite its shipped map byte-identically with the default
seed, and print nothing but a one-line summary; bad flags exit 2 with one line.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from missions.grid import OccupancyGrid
from missions.mapfile import save_map_yaml

MAPS_DIR = Path(__file__).resolve().parent.parent / "maps"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (CLI usage error)
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def generator_rng(seed: int) -> np.random.Generator:
    """The generator's only source of randomness."""
    return np.random.default_rng(np.random.SeedSequence(seed))


def write_map(grid: OccupancyGrid, out_dir: Path, name: str) -> Path:
    """Write ``<out_dir>/<name>.yaml`` and ``.pgm`` (map_server format)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    return save_map_yaml(grid, out_dir / f"{name}.yaml")


def generator_main(
    name: str, build: Callable[[np.random.Generator], OccupancyGrid], default_seed: int,
    marks_m: dict[str, tuple[float, float]], argv: list[str] | None = None,
) -> int:
    """Parse flags, build the map from the seed, write it (and a preview PNG on request)."""
    parser = _Parser(prog=f"python -m missions.generators.{name}", description=f"generate maps/{name}.yaml/.pgm")
    parser.add_argument("--seed", type=int, default=default_seed, help=f"generator seed (default {default_seed}, the shipped map)")
    parser.add_argument("--out", type=Path, default=MAPS_DIR, help="output folder (default: the shipped missions/maps)")
    parser.add_argument("--png", type=Path, default=None, help="also write a colour preview PNG here")
    args = parser.parse_args(argv)
    if args.seed < 0:
        parser.error(f"--seed: must be >= 0, got {args.seed}")
    if args.out.exists() and not args.out.is_dir():
        parser.error(f"--out: {args.out} is not a folder")
    grid = build(generator_rng(args.seed))
    path = write_map(grid, args.out, name)
    if args.png is not None:
        from .preview import render_png

        render_png(grid, args.png, marks_m)
    sys.stdout.write(
        f"{path}: {grid.width_cells} x {grid.height_cells} cells at {grid.resolution_m:g} m, "
        f"occupancy {grid.occupancy:.4%}\n"
    )
    return 0
