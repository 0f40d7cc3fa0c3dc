"""Small hand-made missions for the tests, written the map_server way into a tmp folder.

- ``tiny_mission``: 20 m x 15 m at 0.5 m cells, one block (loader and check-mission tests);
- ``write_tiny_mission``: 60 m x 40 m, a wall with a gap at its north end (batch and sweep);
- ``write_easy_mission``: 60 m x 60 m, a 30 m wall south of the leak (SITL: traps and detours).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from missions import OccupancyGrid
from missions.mapfile import save_map_yaml


def write_mission(folder, name: str, toml_text: str, occupied: np.ndarray, resolution_m: float = 1.0,
                  map_dir: str = "") -> Path:
    """Write ``<map_dir>/<name>.yaml``/``.pgm`` from ``occupied`` and ``<name>.toml``; return the TOML path."""
    folder = Path(folder)
    (folder / map_dir).mkdir(parents=True, exist_ok=True)
    save_map_yaml(OccupancyGrid(occupied, resolution_m, (0.0, 0.0)), folder / map_dir / f"{name}.yaml")
    path = folder / f"{name}.toml"
    path.write_text(toml_text)
    return path


TINY_TOML = """
[mission]
name = "tiny"
[map]
yaml = "maps/tiny.yaml"
extent_m = [20.0, 15.0]
[geodetic_origin]
lat_deg = 50.0
lon_deg = 8.0
alt_m = 100.0
[leak]
position_m = [15.25, 3.25]
[base_station]
position_m = [2.25, 12.25]
antenna_height_m = 8.0
[spawn]
min_m = [1.0, 1.0]
max_m = [19.0, 14.0]
"""


def tiny_mission(tmp_path, text=TINY_TOML):
    """The loader tests' mission (its map lives in ``maps/``) with ``text`` as tiny.toml."""
    occ = np.zeros((30, 40), bool)  # 0.5 m cells: 20 m x 15 m
    occ[10:20, 10:30] = True  # a block in the middle: cells x 10..29, y 10..19
    return write_mission(tmp_path, "tiny", text, occ, 0.5, map_dir="maps")


BATCH_TOML = """
[mission]
name = "tiny"
[map]
yaml = "tiny.yaml"
extent_m = [60.0, 40.0]
[geodetic_origin]
lat_deg = 49.0
lon_deg = 7.0
alt_m = 100.0
[leak]
position_m = [50.5, 20.5]
[base_station]
position_m = [30.5, 35.5]
antenna_height_m = 8.0
[spawn]
min_m = [1.0, 1.0]
max_m = [25.0, 39.0]
[convergence]
radius_m = 6.0
max_iterations = {max_it}
[planner]
roadmap_vertices = 120
[pso]
r_low = 0.0
"""


def write_tiny_mission(folder: Path, max_it: int = 80) -> Path:
    occ = np.zeros((40, 60), dtype=bool)
    occ[0:28, 35] = True  # wall with a gap at the north end
    occ[:, 0] = occ[:, -1] = True
    occ[0, :] = occ[-1, :] = True
    return write_mission(folder, "tiny", BATCH_TOML.format(max_it=max_it), occ)


EASY_TOML = """
[mission]
name = "easy"
[map]
yaml = "easy.yaml"
extent_m = [60.0, 60.0]
[geodetic_origin]
lat_deg = 49.0
lon_deg = 7.0
alt_m = 200.0
[leak]
position_m = [30.5, 32.5]
[base_station]
position_m = [30.5, 28.5]
antenna_height_m = 8.0
[spawn]
min_m = [5.0, 5.0]
max_m = [55.0, 55.0]
[convergence]
max_iterations = 150
"""


def write_easy_mission(folder: Path, roadmap_vertices: int | None = None, max_iterations: int | None = None) -> Path:
    """A 60 x 60 cell map (1 m) with a 30 m wall south of the leak: traps and detours happen.

    ``roadmap_vertices`` (e.g. 400) shrinks the MEC's PRM roadmap from the default 1500: each
    MEC start (and ``run_batch``) then builds it in ~0.4 s of CPU instead of ~2.3 s.
    ``max_iterations`` replaces the mission's 150-round cap. Both change a run's course, so
    tests whose seeds were picked for it keep the defaults."""
    occ = np.zeros((60, 60), bool)
    occ[22:25, 15:45] = True
    toml = EASY_TOML
    if max_iterations is not None:
        toml = toml.replace("max_iterations = 150", f"max_iterations = {int(max_iterations)}")
    if roadmap_vertices is not None:
        toml += f"[planner]\nroadmap_vertices = {int(roadmap_vertices)}\n"
    return write_mission(folder, "easy", toml, occ)
