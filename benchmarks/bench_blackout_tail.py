"""How often a blackout run's course never converges: the batch engine's tail for the SITL blackout test.

    python benchmarks/bench_blackout_tail.py                 # 8 agents, easy mission with and without its wall
    python benchmarks/bench_blackout_tail.py --agents 4 --runs 300 --seed 3 --max-iterations 250

A real-time SITL run's course depends on timing (rounds the vehicles run alone before the MEC is
heard, rounds the MEC is late for), so each run is a fresh draw of the algorithm's random course.
This takes the test's spawn (``--seed``, run 0), the draws of ``--runs`` other runs, no link at
all in iterations [0, p) (start-up rounds run alone, p = 0, 6, 12) and in [p + 3, p + 33) (the
test's 30-round outage), and prints, per map and p, the median iterations to convergence, how
many courses had not converged after ``--max-iterations`` (the test fails), and how many had
converged before the one-vehicle outage that follows it (round 33: the run ends before it
drops anything) or before round 48 (its recovery is not seen): the checks the test then skips
(tests/gcs_mec/test_sitl_blackout.py, docs/performance.md "Blackout test flake").
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from gcs_mec.batch.engine import _Sim, spawn  # noqa: E402
from mission_helpers import EASY_TOML, write_mission  # noqa: E402
from missions import load_mission  # noqa: E402
from uav_firmware_sim.brain import init_agents  # noqa: E402

OUTAGE, VICTIM_OUTAGE_END = (3, 33), 43


def _mission(folder: Path, wall: bool, max_iterations: int):
    occ = np.zeros((60, 60), bool)
    if wall:
        occ[22:25, 15:45] = True  # write_easy_mission's wall
    toml = EASY_TOML.replace("max_iterations = 150", f"max_iterations = {max_iterations}")
    return load_mission(write_mission(folder, "easy", toml, occ))


def convergence_iterations(mission, n_agents: int, seed: int, runs: int, prelude: int) -> np.ndarray:
    """Iterations to convergence (``max_iterations + 1``: not converged) of ``runs`` courses from
    seed ``seed``'s run-0 spawn, without a link in [0, prelude) and in the outage after it."""
    sim = _Sim(mission, "dt1", n_agents, 0, list(range(runs)), seed)
    sim.agents = init_agents(np.repeat(spawn(mission, n_agents, seed, [0]), runs, axis=0), sim.params.detour_slots)
    per_ul, per_dl = sim.per_ul, sim.per_dl
    cut = np.ones_like(per_ul)
    done = np.full(runs, sim.max_it + 1)
    while sim.t < sim.max_it and (done > sim.max_it).any():
        dark = sim.t < prelude or prelude + OUTAGE[0] <= sim.t < prelude + OUTAGE[1]
        sim.per_ul, sim.per_dl = (cut, cut) if dark else (per_ul, per_dl)
        share = sim.step()
        done[(share >= sim.threshold) & (done > sim.max_it)] = sim.t - prelude
    return done


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=8)
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--max-iterations", type=int, default=250)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        for wall in (True, False):
            mission = _mission(Path(tmp) / ("wall" if wall else "open"), wall, args.max_iterations)
            for prelude in (0, 6, 12):
                t = time.process_time()
                it = convergence_iterations(mission, args.agents, args.seed, args.runs, prelude)
                stuck = int((it > args.max_iterations).sum())
                early = int((it <= OUTAGE[1]).sum())
                unseen = int((it < VICTIM_OUTAGE_END + 5).sum())
                print(f"{args.agents} agents, {'wall' if wall else 'open'}, start-up {prelude:2d}: of {args.runs}, "
                      f"not converged after {args.max_iterations}: {stuck}, converged by round {OUTAGE[1]}: {early}, "
                      f"before {VICTIM_OUTAGE_END + 5}: {unseen}; median {np.median(it):.1f} iterations, "
                      f"cpu {time.process_time() - t:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
