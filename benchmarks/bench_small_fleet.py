"""Small fleets on the paper plant: the MEC's small-fleet rule against the paper's PSO.

    python benchmarks/bench_small_fleet.py [--runs 50] [--sizes 1,2] [--mode dt1] [--seed 0]

Vehicles start on free cells 50-150 m from the leak (``run_batch(..., spawn_ring_m=)``).
For each size and rule it prints: the share of runs within the convergence radius in
120 s of sim time (all vehicles), the medians of the time to the radius (successful
runs), of the path flown per vehicle and of the final leak-estimate error, and the
wall time. Asserts nothing (the test is tests/gcs_mec/test_twin_small_fleet.py).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from gcs_mec.batch import run_batch, run_trace
from gcs_mec.twin.small_fleet import config_for
from missions import builtin_mission, load_mission

RING_M = (50.0, 150.0)
LIMIT_S = 120.0


def _path_m(mission, mode, n, seed, run, small_fleet) -> list[float]:
    tr = run_trace(mission, mode, n, seed, run, small_fleet=small_fleet, spawn_ring_m=RING_M)
    steps = np.diff(tr["positions"], axis=0).astype(float)
    return (np.hypot(steps[..., 0], steps[..., 1]).sum(0) * mission.grid.resolution_m).tolist()


def measure(mission, mode: str, n: int, runs: int, seed: int, small_fleet) -> dict:
    it_s = mission.config.motion.iteration_s
    t0 = time.perf_counter()
    rows = run_batch(mission, mode, n, 0, range(runs), seed, small_fleet=small_fleet, spawn_ring_m=RING_M)
    wall = time.perf_counter() - t0
    ok = [r for r in rows if r["converged"] and r["iterations"] * it_s <= LIMIT_S]
    paths = [p for r in ok for p in _path_m(mission, mode, n, seed, r["run"], small_fleet)]
    med = lambda xs: statistics.median(xs) if xs else float("nan")  # noqa: E731
    return {"success": len(ok) / len(rows), "time_s": med([r["iterations"] * it_s for r in ok]),
            "path_m": med(paths), "error_m": med([r["estimate_error_m"] for r in rows]),
            "detours": med([r["detours"] for r in rows]), "wall_s": wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--sizes", default="1,2")
    ap.add_argument("--mode", default="dt1")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    mission = load_mission(builtin_mission("paper_plant"))
    rules = {"small-fleet auto": config_for("auto", mission=mission), "off (paper PSO)": None}
    print(f"paper_plant, {args.mode}, {args.runs} runs, start {RING_M[0]:.0f}-{RING_M[1]:.0f} m from the leak, "
          f"limit {LIMIT_S:.0f} s sim time")
    print(f"{'n':>2} {'rule':<17} {'success':>8} {'time_s':>7} {'path_m':>7} {'error_m':>8} {'detours':>7} {'wall_s':>7}")
    for n in (int(v) for v in args.sizes.split(",")):
        for name, cfg in rules.items():
            m = measure(mission, args.mode, n, args.runs, args.seed, cfg)
            print(f"{n:>2} {name:<17} {m['success']:>8.0%} {m['time_s']:>7.1f} {m['path_m']:>7.1f} "
                  f"{m['error_m']:>8.2f} {m['detours']:>7.1f} {m['wall_s']:>7.1f}")


if __name__ == "__main__":
    main()
