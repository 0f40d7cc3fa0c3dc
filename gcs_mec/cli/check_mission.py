"""``python -m gcs_mec check-mission FILE``: load, validate and summarise a mission as JSON.

Why: one command that tells whether a mission file is usable (exit 2 and one line on
stderr when not) and what its world looks like: map size, occupancy, free-space
connectivity, leak and base station, and the PER statistics of the radio map.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from typing import Any

import numpy as np

from missions.cli import load_mission_or_usage
from missions import Mission
from missions.connectivity import label_free

log = logging.getLogger("gcs_mec.cli.check_mission")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", metavar="FILE", help="mission TOML (e.g. missions/paper_plant.toml)")
    parser.add_argument("--no-per", action="store_true", help="skip the PER map statistics")


def per_summary(mission: Mission) -> dict[str, Any]:
    """PER statistics over free cells from ``link_emulator.per_map`` (lazy import)."""
    try:
        from link_emulator.per_map import per_map
    except ImportError as exc:
        return {"available": False, "reason": f"link_emulator.per_map not importable ({exc})"}
    try:
        per = np.asarray(per_map(mission), dtype=float)
    except (ValueError, OSError, RuntimeError) as exc:
        log.warning("PER map failed: %s", exc)
        return {"available": False, "reason": f"per_map failed ({' '.join(str(exc).split())})"}
    if per.shape != mission.grid.shape:
        return {"available": False, "reason": f"PER map shape {per.shape} != grid shape {mission.grid.shape}"}
    free = per[~mission.grid.occupied]
    return {
        "available": True,
        "min": float(free.min()),
        "median": float(np.median(free)),
        "max": float(free.max()),
        "share_free_above_0.1": float((free > 0.1).mean()),
        "share_free_above_0.5": float((free > 0.5).mean()),
    }


def summary(mission: Mission, with_per: bool = True) -> dict[str, Any]:
    """The JSON-ready description of a validated mission."""
    grid, cfg = mission.grid, mission.config
    labels, n_comp = label_free(~grid.occupied)
    leak, base = mission.leak_cell, mission.base_station_cell
    return {
        "mission": mission.name,
        "file": str(mission.path),
        "map": {
            "width_cells": grid.width_cells,
            "height_cells": grid.height_cells,
            "width_m": grid.extent_m[0],
            "height_m": grid.extent_m[1],
            "resolution_m": grid.resolution_m,
            "obstacle_occupancy": round(grid.occupancy, 6),
        },
        "free_space": {
            "free_cells": int((~grid.occupied).sum()),
            "connected": n_comp == 1,
            "components": n_comp,
            "leak_reachable_from_base": bool(labels[leak[1], leak[0]] == labels[base[1], base[0]]),
        },
        "leak": {"position_m": list(cfg.leak.position_m), "cell": [int(v) for v in leak]},
        "base_station": {
            "position_m": list(cfg.base_station.position_m),
            "cell": [int(v) for v in base],
            "antenna_height_m": cfg.base_station.antenna_height_m,
        },
        "spawn": {"min_m": list(cfg.spawn.min_m), "max_m": list(cfg.spawn.max_m),
                  "free_cells": int(mission.spawn_cells.shape[0])},
        "v_max_cells_per_iter": mission.v_max_cells,
        "per": per_summary(mission) if with_per else {"available": False, "reason": "--no-per"},
    }


def run(args: argparse.Namespace) -> int:
    mission = load_mission_or_usage(args.mission)
    out = summary(mission, with_per=not args.no_per)
    out["file"] = str(args.mission)  # as given, not this machine's absolute path
    sys.stdout.write(json.dumps(out, indent=2) + "\n")
    return 0
