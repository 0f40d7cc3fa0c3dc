"""Detour planner speed inside real runs: ``plan_many`` requests/s and the agent-iterations/s
of the DT configurations that plan detours every round (under ``paper``: the incremental
roadmap), with the planner's share of the CPU time, and an estimate of the study's delay part
(dt1 at tau = 1..5, n = 10..100, 300 runs) and of the modes part's dt1/dt2 share.

    python benchmarks/bench_planner.py [--profile paper|ours] [--runs 20] [--sizes 10,40,100] [--taus 1,3,5] [--modes dt1,dt2]

CPU time of this process (``time.process_time``; the machine is shared, CPU time is what a
free core would take), load average printed beside. Each configuration starts with an empty
(start, goal) result cache, as a sweep worker meeting new runs does. Asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_batch import PAPER_RUNS, PAPER_SIZES, PAPER_TAUS, _csv_ints, _fit  # noqa: E402
from missions import builtin_mission, load_mission  # noqa: E402


class _Meter:
    """CPU time and request counts of one planner's batch entry (``plan_arrays``, the engine's;
    ``plan_many`` on trees without it), wrapped on the instance."""

    def __init__(self, planner):
        self.planner, self.cpu_s, self.requests = planner, 0.0, 0
        entry = "plan_arrays" if hasattr(planner, "plan_arrays") else "plan_many"
        real = getattr(planner, entry)

        def timed(starts, goals):
            c0 = time.process_time()
            try:
                return real(starts, goals)
            finally:
                self.cpu_s += time.process_time() - c0
                self.requests += len(starts)

        setattr(planner, entry, timed)

    def reset(self) -> None:
        self.planner._cache.clear()
        self.planner.hits = self.planner.misses = 0
        self.cpu_s, self.requests = 0.0, 0


def _config(mission, meter, mode: str, n: int, tau: int, runs: int, seed: int) -> dict:
    from gcs_mec.batch.engine import run_batch

    meter.reset()
    c0 = time.process_time()
    rows = run_batch(mission, mode, n, tau, range(runs), seed, planner=meter.planner)
    cpu = time.process_time() - c0
    ai = sum(int(r["iterations"]) for r in rows) * n
    return {"mode": mode, "n": n, "tau": tau, "cpu": cpu, "ai": ai, "plan": meter.cpu_s, "req": meter.requests,
            "miss": meter.planner.misses, "conv": float(np.mean([bool(r["converged"]) for r in rows]))}


def _estimate(res: list, sizes: list, taus: list, runs: int, workers: int) -> None:
    """The delay part (dt1, tau 1..5) and the DT modes (tau 0) of the 300-run study, from
    CPU seconds per configuration fitted over n (the mean over the measured taus)."""
    def part(mode, tau_set, paper_taus):
        cfg = [r for r in res if r["mode"] == mode and r["tau"] in tau_set]
        if not cfg:
            return None
        per_n = [np.mean([r["cpu"] for r in cfg if r["n"] == n]) * PAPER_RUNS / runs for n in sizes]
        ai_n = [np.mean([r["ai"] for r in cfg if r["n"] == n]) * PAPER_RUNS / runs for n in sizes]
        f, g = _fit(sizes, per_n), _fit(sizes, ai_n)
        cpu = len(paper_taus) * sum(f(n) for n in PAPER_SIZES)
        return cpu, len(paper_taus) * sum(g(n) for n in PAPER_SIZES)

    load = os.getloadavg()[0]
    total, parts = 0.0, []
    delay = part("dt1", [t for t in taus if t > 0], PAPER_TAUS)
    if delay:
        cpu, ai = delay
        total += cpu
        parts.append("delay")
        print(f"estimate, delay part (dt1 x tau {PAPER_TAUS[0]}..{PAPER_TAUS[-1]} x n 10..100 x {PAPER_RUNS} runs): "
              f"{ai / 1e6:.0f} M agent-it, {cpu:.0f} CPU-s, ~{cpu / workers:.0f} s on {workers} workers (ideal split), "
              f"{ai / cpu / 1e6:.2f} M agent-it/s per core; load average {load:.1f}")
    for mode in ("dt1", "dt2", "p2p", "rw1", "rw2"):
        p = part(mode, [0], (0,))
        if p:
            total += p[0]
            parts.append(mode)
            print(f"estimate, modes part {mode} (tau 0, n 10..100, {PAPER_RUNS} runs): {p[1] / 1e6:.0f} M agent-it, "
                  f"{p[0]:.0f} CPU-s, ~{p[0] / workers:.0f} s on {workers} workers, {p[1] / p[0] / 1e6:.2f} M agent-it/s per core")
    if len(parts) > 1:
        print(f"estimate, sum of the parts measured ({', '.join(parts)}): {total:.0f} CPU-s, ~{total / workers:.0f} s "
              f"on {workers} workers (ideal split; the study also runs the rw sensitivity at n = 40)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", default=str(builtin_mission("paper_plant")))
    ap.add_argument("--profile", choices=("ours", "paper"), default="paper", help="rule profile (default paper)")
    ap.add_argument("--runs", type=int, default=20, help="runs per configuration (default 20)")
    ap.add_argument("--sizes", type=_csv_ints, default=[10, 40, 100], help="swarm sizes (default 10,40,100)")
    ap.add_argument("--taus", type=_csv_ints, default=[1, 3, 5], help="dt1 delays (default 1,3,5; 0 adds tau 0)")
    ap.add_argument("--modes", default="", help="modes at tau 0 as well (comma-separated, e.g. dt1,dt2; default none)")
    ap.add_argument("--workers", type=int, default=2, help="workers of the estimate (default 2)")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)

    from gcs_mec.batch.engine import _planner_for, run_batch
    from missions.profiles import apply_profile

    mission = apply_profile(load_mission(a.mission), a.profile)
    run_batch(mission, "dt1", 40, 1, range(1000, 1002), a.seed)  # warm: PER maps, roadmap, numba kernels
    meter = _Meter(_planner_for(mission))
    print(f"profile {a.profile}, roadmap {mission.config.planner.roadmap}; {a.runs} runs per config; "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"{'mode':<5} {'n':>4} {'tau':>3} {'cpu s':>7} {'M ait/s':>8} {'plan s':>7} {'share':>6} {'requests':>9} "
          f"{'misses':>7} {'req/s':>8} {'conv':>5}")
    configs = [("dt1", n, t) for t in a.taus if t > 0 for n in a.sizes]
    configs += [(m, n, 0) for m in a.modes.split(",") if m for n in a.sizes]
    res = []
    for mode, n, tau in configs:
        r = _config(mission, meter, mode, n, tau, a.runs, a.seed)
        res.append(r)
        print(f"{mode:<5} {n:>4} {tau:>3} {r['cpu']:>7.2f} {r['ai'] / r['cpu'] / 1e6:>8.3f} {r['plan']:>7.2f} "
              f"{r['plan'] / r['cpu']:>6.0%} {r['req']:>9} {r['miss']:>7} {r['req'] / max(r['plan'], 1e-9):>8.0f} "
              f"{r['conv']:>5.0%}")
    tot = {k: sum(r[k] for r in res) for k in ("cpu", "ai", "plan", "req")}
    print(f"all: {tot['ai'] / 1e6:.1f} M agent-it in {tot['cpu']:.1f} CPU-s = {tot['ai'] / tot['cpu'] / 1e6:.3f} M agent-it/s "
          f"per core; planner {tot['plan']:.1f} s ({tot['plan'] / tot['cpu']:.0%}), {tot['req'] / tot['plan']:.0f} requests/s; "
          f"load average {os.getloadavg()[0]:.1f}")
    _estimate(res, a.sizes, a.taus, a.runs, a.workers)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
