"""A tiny hand-made mission (20 m x 15 m at 0.5 m cells, one block) for loader and CLI tests."""

from __future__ import annotations

import numpy as np

from missions import OccupancyGrid
from missions.mapfile import save_map_yaml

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
    """Write the tiny map and ``text`` as tiny.toml under ``tmp_path``; return its path."""
    occ = np.zeros((30, 40), bool)  # 0.5 m cells: 20 m x 15 m
    occ[10:20, 10:30] = True  # a block in the middle: cells x 10..29, y 10..19
    (tmp_path / "maps").mkdir(exist_ok=True)
    save_map_yaml(OccupancyGrid(occ, 0.5, (0.0, 0.0)), tmp_path / "maps" / "tiny.yaml")
    path = tmp_path / "tiny.toml"
    path.write_text(text)
    return path
