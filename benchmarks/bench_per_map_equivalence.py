"""Equivalence of lockstep SITL and batch with the mission's PER map (issue 8, item 4).

    python benchmarks/bench_per_map_equivalence.py --mode dt1 --sitl-runs 30 --batch-runs 300

With the position-dependent PER map the link emulator looks the PER up at the vehicle's *true*
cell (ground truth from the hosts), the batch engine at the brain's cell; lockstep makes the two
the same (docs/sitl.md, "Lockstep"), and ``--paired`` counts the runs equal to their own batch
row. The distribution check is an equivalence test, not a difference test: the
medians of iterations and moves of ``--sitl-runs`` lockstep runs (seed s, run 0, s = 0, 1, ...)
and of ``--batch-runs`` batch rows (seed 1000, runs 0..) must agree within +-``--margin`` (10 %):
TOST at alpha = 0.05, i.e. the 90 % bootstrap interval of median(SITL) / median(batch) lies inside
[1 - margin, 1 + margin]. Prints both medians, the interval and EQUIVALENT / NOT SHOWN; with
``--paired`` it also prints how many lockstep runs equal their own batch row (same seed) exactly.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs_mec.batch.engine import run_batch  # noqa: E402
from missions import builtin_mission, load_mission  # noqa: E402


def lockstep_run(mission: str, mode: str, n: int, seed: int, tmp: Path) -> dict:
    out = tmp / f"{mode}_{seed}.json"
    cmd = [sys.executable, "-m", "gcs_mec", "--swarm", str(n), "--mode", mode, "--mission", mission, "--seed", str(seed),
           "--run", "0", "--lockstep", "--no-latency", "--no-rerun", "--log-dir", str(tmp / out.stem), "--json", str(out)]
    subprocess.run(cmd, capture_output=True, text=True, timeout=1800, cwd=ROOT)
    return json.loads(out.read_text()) if out.exists() else {}


def ratio_interval(a: np.ndarray, b: np.ndarray, level: float = 0.90, n_boot: int = 5000, seed: int = 0):
    """Bootstrap percentile interval of median(a) / median(b)."""
    rng = np.random.default_rng(seed)
    ra = np.median(rng.choice(a, (n_boot, len(a))), axis=1)
    rb = np.median(rng.choice(b, (n_boot, len(b))), axis=1)
    r = ra / rb
    lo, hi = np.quantile(r, [(1 - level) / 2, 1 - (1 - level) / 2])
    return float(lo), float(hi)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", default=str(builtin_mission("paper_plant")))
    ap.add_argument("--mode", default="dt1")
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--sitl-runs", type=int, default=30)
    ap.add_argument("--batch-runs", type=int, default=300)
    ap.add_argument("--margin", type=float, default=0.10)
    ap.add_argument("--paired", action="store_true", help="also compare each lockstep run with its own batch row")
    ap.add_argument("--out", default=None, help="append the lockstep summaries' counts here (JSON lines)")
    args = ap.parse_args(argv)
    mission = load_mission(args.mission)
    batch = run_batch(mission, args.mode, args.n, 0, range(args.batch_runs), seed=1000)
    sitl, exact = [], 0
    with tempfile.TemporaryDirectory(prefix="bench_equiv_") as tmp:
        for seed in range(args.sitl_runs):
            s = lockstep_run(args.mission, args.mode, args.n, seed, Path(tmp))
            if s.get("status") != "completed":
                print(f"seed {seed}: {s.get('status')} {s.get('error')}", flush=True)
                continue
            row = {k: s[k] for k in ("iterations", "moves", "ul_ok", "dl_ok", "detours", "wall_s")}
            if args.paired:
                b = run_batch(mission, args.mode, args.n, 0, [0], seed=seed)[0]
                row["batch_iterations"], row["batch_moves"] = b["iterations"], b["moves"]
                exact += b["iterations"] == s["iterations"] and b["moves"] == s["moves"]
            sitl.append(row)
            print(json.dumps({"seed": seed, **row}), flush=True)
            if args.out:
                with open(args.out, "a") as f:
                    f.write(json.dumps({"mode": args.mode, "seed": seed, **row}) + "\n")
    ok = True
    for key in ("iterations", "moves"):
        a = np.array([r[key] for r in sitl], float)
        b = np.array([r[key] for r in batch], float)
        lo, hi = ratio_interval(a, b)
        eq = 1 - args.margin <= lo and hi <= 1 + args.margin
        ok &= eq
        print(f"{args.mode} n={args.n} {key}: median lockstep {np.median(a):g} ({len(a)} runs), batch {np.median(b):g} "
              f"({len(b)} runs); 90 % interval of the ratio [{lo:.3f}, {hi:.3f}] -> "
              f"{'EQUIVALENT' if eq else 'NOT SHOWN'} (+-{100 * args.margin:g} %)")
    if args.paired:
        print(f"lockstep runs equal to their own batch row (iterations and moves): {exact} of {len(sitl)}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
