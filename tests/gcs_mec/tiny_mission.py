"""A tiny real mission (60 m x 40 m, a wall with a gap) for the batch/sweep tests."""

from pathlib import Path

import numpy as np

from missions.grid import OccupancyGrid
from missions.mapfile import save_map_yaml

TOML = """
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
    save_map_yaml(OccupancyGrid(occ, 1.0, (0.0, 0.0)), folder / "tiny.yaml")
    path = folder / "tiny.toml"
    path.write_text(TOML.format(max_it=max_it))
    return path
