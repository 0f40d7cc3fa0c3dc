"""CPU seconds of one batch configuration, for back-to-back before/after comparisons.

    python benchmarks/bench_run_cpu.py [--profile ours|paper] [--mode dt1] [--n 100] [--runs 50] [--seed 1]

Builds the planner and loads the compiled kernels first (one dt1 run at n = 10, then 12 runs
of the mode at n = 10), clears the planner's result cache, then times
``run_batch(mission, mode, n, 0, range(runs), seed)`` with ``time.process_time`` (the machine is
shared: CPU time is the comparable figure). Prints the CPU seconds, the agent-iterations and a
hash of the rows (equal hashes: equal rows).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import time

from missions import builtin_mission, load_mission


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", default=str(builtin_mission("paper_plant")))
    ap.add_argument("--profile", choices=("ours", "paper"), default="ours")
    ap.add_argument("--mode", choices=("p2p", "dt1", "dt2", "rw1", "rw2"), default="dt1")
    ap.add_argument("--n", type=int, default=100, help="swarm size")
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    from gcs_mec.batch import engine
    from missions.profiles import apply_profile

    mission = apply_profile(load_mission(a.mission), a.profile)
    engine.run_batch(mission, "dt1", 10, 0, range(1), a.seed)
    engine.run_batch(mission, a.mode, 10, 0, range(12), a.seed + 6)  # loads the planner kernels
    if engine._planner_for.cache_info().currsize:
        engine._planner_for(mission)._cache.clear()
    c0 = time.process_time()
    rows = engine.run_batch(mission, a.mode, a.n, 0, range(a.runs), a.seed)
    cpu = time.process_time() - c0
    key = sorted((r["run"], r["iterations"], r["moves"], r["ul_tx"], r["dl_tx"], r["detours"]) for r in rows)
    digest = hashlib.sha256(repr(key).encode()).hexdigest()[:16]
    ai = sum(int(r["iterations"]) for r in rows) * a.n
    print(f"{a.profile} {a.mode} n={a.n} runs={a.runs}: {cpu:.3f} CPU s, {ai} agent-iterations, "
          f"{ai / max(cpu, 1e-9):.0f} agent-it/CPU s, rows {digest}; load average {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
