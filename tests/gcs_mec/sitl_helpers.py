"""Shared by the SITL tests: a small easy mission (60 m x 60 m, one wall) and a CLI runner."""

from __future__ import annotations

import json
import signal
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


def stop_tree(proc: subprocess.Popen, grace_s: float = 15.0) -> tuple[str, str]:
    """SIGTERM ``proc`` (the MEC stops its children and writes its summary), then SIGKILL whatever
    of its process tree is left: no process survives a test, even one that timed out."""
    import psutil

    try:
        kids = psutil.Process(proc.pid).children(recursive=True)
    except psutil.Error:
        kids = []
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        out, err = proc.communicate(timeout=grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate(timeout=5)
    for k in kids:
        try:
            k.kill()
        except psutil.Error:
            pass
    return out or "", err or ""


def run_bounded(cmd: list[str], timeout_s: float) -> subprocess.CompletedProcess:
    """``subprocess.run`` whose timeout stops the whole process tree cleanly (see :func:`stop_tree`)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        _, err = stop_tree(proc)
        raise AssertionError(f"{' '.join(cmd[2:5])}... did not finish in {timeout_s:g} s: {err[-1500:]}") from None
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def run_swarm(tmp: Path, *args: str, timeout_s: float = 90.0) -> tuple[subprocess.CompletedProcess, dict]:
    """Run ``python -m gcs_mec --swarm ...`` with --json; returns (process, summary)."""
    out = Path(tmp) / "summary_cli.json"
    p = run_bounded(swarm_cmd(*args, "--log-dir", str(Path(tmp) / "logs"), "--json", str(out)), timeout_s)
    summary = json.loads(out.read_text()) if out.exists() else {}
    return p, summary
