"""Lockstep SITL on the paper plant: wall time beside real-time mode, and equality with batch.

    python benchmarks/bench_lockstep.py                      # dt1, n = 20, seed 0, run 0, PER 0 and 0.3
    python benchmarks/bench_lockstep.py --modes dt1,p2p --n 20 --pers 0.3 --seeds 0,1 --realtime
    python benchmarks/bench_lockstep.py --profile paper --modes dt1,dt2 --n 10 --pers 0.3

For each (mode, PER, seed): ``python -m gcs_mec --swarm N --lockstep --no-latency --per P
--seed S --run 0`` and the batch row (mode, N, tau 0, run 0, seed S) of ``run_batch`` at the
same PER; prints the eight compared metrics of both worlds, whether they are equal, and the
lockstep wall time (total and rounds only). ``--realtime`` also runs the same case without
--lockstep (``--speedup 10``) and prints its wall time beside it. Exit status 1 when a
lockstep run differs from its batch row.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs_mec.batch.engine import run_batch  # noqa: E402
from missions import builtin_mission, load_mission  # noqa: E402
from missions.profiles import PROFILES, apply_profile  # noqa: E402

KEYS = ("iterations", "moves", "ul_tx", "dl_tx", "ul_ok", "dl_ok", "detours", "conv_fraction")


def sitl(mission: Path, mode: str, n: int, seed: int, per: float, out_dir: Path, lockstep: bool,
         profile: str | None = None) -> dict:
    out = out_dir / f"{mode}_{per}_{seed}_{'ls' if lockstep else 'rt'}.json"
    cmd = [sys.executable, "-m", "gcs_mec", "--swarm", str(n), "--mode", mode, "--mission", str(mission),
           "--seed", str(seed), "--run", "0", "--per", str(per), "--no-latency", "--no-rerun",
           "--log-dir", str(out_dir / out.stem), "--json", str(out)]
    cmd += ["--lockstep"] if lockstep else ["--speedup", "10"]
    cmd += ["--profile", profile] if profile else []
    subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=ROOT)
    return json.loads(out.read_text()) if out.exists() else {"status": "no summary"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", default=str(builtin_mission("paper_plant")))
    ap.add_argument("--modes", default="dt1")
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--pers", default="0,0.3")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--realtime", action="store_true", help="also run real-time mode (--speedup 10) for the wall time")
    ap.add_argument("--profile", choices=list(PROFILES), default=None, help="rule profile, in both worlds")
    args = ap.parse_args(argv)
    mission = apply_profile(load_mission(args.mission), args.profile)
    bad = 0
    with tempfile.TemporaryDirectory(prefix="bench_lockstep_") as tmp:
        for mode in args.modes.split(","):
            for per in (float(p) for p in args.pers.split(",")):
                for seed in (int(s) for s in args.seeds.split(",")):
                    row = run_batch(mission, mode, args.n, 0, [0], seed=seed, per=per)[0]
                    s = sitl(Path(args.mission), mode, args.n, seed, per, Path(tmp), lockstep=True, profile=args.profile)
                    equal = all(row[k] == s.get(k) for k in KEYS)
                    bad += not equal
                    print(f"{mode} n={args.n} PER {per:g} seed {seed}: {'EQUAL' if equal else 'DIFFERENT'}")
                    for k in KEYS:
                        print(f"    {k:14s} batch {row[k]!s:>8}  lockstep {s.get(k)!s:>8}")
                    print(f"    lockstep wall {s.get('wall_s')} s (rounds {s.get('rounds_wall_s')} s, "
                          f"start-up {s.get('startup_s', {}).get('ready')} s)  status {s.get('status')}")
                    if args.realtime:
                        r = sitl(Path(args.mission), mode, args.n, seed, per, Path(tmp), lockstep=False, profile=args.profile)
                        print(f"    real-time --speedup 10: wall {r.get('wall_s')} s (rounds {r.get('rounds_wall_s')} s), "
                              f"iterations {r.get('iterations')}, detours_busy {r.get('detours_busy')}, "
                              f"detour_failures {r.get('detour_failures')}")
                    sys.stdout.flush()
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
