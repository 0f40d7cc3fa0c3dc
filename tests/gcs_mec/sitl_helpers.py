"""Shared by the SITL tests: a small easy mission (60 m x 60 m, one wall) and a CLI runner."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from missions.grid import OccupancyGrid
from missions.mapfile import save_map_yaml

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


def write_easy_mission(folder: Path) -> Path:
    """A 60 x 60 cell map (1 m) with a 30 m wall south of the leak: traps and detours happen."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    occ = np.zeros((60, 60), bool)
    occ[22:25, 15:45] = True
    save_map_yaml(OccupancyGrid(occ, 1.0, (0.0, 0.0)), folder / "easy.yaml")
    (folder / "easy.toml").write_text(EASY_TOML)
    return folder / "easy.toml"


def swarm_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "gcs_mec", *args]


def run_swarm(tmp: Path, *args: str, timeout_s: float = 90.0) -> tuple[subprocess.CompletedProcess, dict]:
    """Run ``python -m gcs_mec --swarm ...`` with --json; returns (process, summary)."""
    out = Path(tmp) / "summary_cli.json"
    p = subprocess.run(swarm_cmd(*args, "--log-dir", str(Path(tmp) / "logs"), "--json", str(out)),
                       capture_output=True, text=True, timeout=timeout_s)
    summary = json.loads(out.read_text()) if out.exists() else {}
    return p, summary
