"""The detour roadmap is a function of (map, seed, vertex count), never of CPU speed or load.

Two fresh interpreters build the paper plant's roadmap, one of them while a busy-looping
neighbour process competes for the CPU; their vertices and edges must be equal bit for bit
(SHA-256 of the arrays). Another seed must give another roadmap.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
_BUILD = """
import sys
from missions import builtin_mission, load_mission
from gcs_mec.planner import DetourPlanner
m = load_mission(builtin_mission("paper_plant"))
cfg = m.config.planner.model_copy(update={"seed": int(sys.argv[1])})
p = DetourPlanner(m.grid, cfg, v_max_cells=m.v_max_cells)
print(p.roadmap_digest(), len(p.vertices), p.n_edges)
"""
_BURN = "import time\nt = time.perf_counter() + 120\nwhile time.perf_counter() < t:\n    pass\n"


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _build(seed: int) -> str:
    out = subprocess.run([sys.executable, "-c", _BUILD, str(seed)], cwd=ROOT, env=_env(), capture_output=True,
                         text=True, timeout=120, check=True)
    return out.stdout.strip()


def test_roadmap_bit_identical_under_cpu_load_and_seeded():
    quiet = _build(0)
    burners = [subprocess.Popen([sys.executable, "-c", _BURN]) for _ in range(2)]
    try:
        loaded = _build(0)
    finally:
        for b in burners:
            b.kill()
            b.wait()
    digest, n_vertices, n_edges = quiet.split()
    assert int(n_vertices) >= 1000 and int(n_edges) > int(n_vertices)
    assert loaded == quiet
    assert _build(1).split()[0] != digest
