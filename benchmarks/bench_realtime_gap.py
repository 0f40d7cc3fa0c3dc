"""Real-time SITL (--speedup 10) against lockstep and batch on the paper plant (issue 8, item 5).

    python benchmarks/bench_realtime_gap.py --seeds 0-19            # dt1, n = 20, mission PER map

Per seed (run 0): the batch row, ``--swarm N --lockstep`` and ``--swarm N --speedup 10`` (both
with the mission's PER map and latency); prints iterations of the three, and of the two SITL
modes the detours (acknowledged), detours_busy (requests not planned because that vehicle's
previous upload was still running), detour_failures, mission upload time-outs (MEC log) and
late downlinks (``decide_no_gbest`` is not visible to the MEC: late_SWARM_STATE is), then the
medians. Writes the rows as JSON lines to ``--out`` (default: no file).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs_mec.batch.engine import run_batch  # noqa: E402
from missions import builtin_mission, load_mission  # noqa: E402


def _seeds(text: str) -> list[int]:
    a, _, b = text.partition("-")
    return list(range(int(a), int(b) + 1)) if b else [int(x) for x in text.split(",")]


def sitl(mission: str, mode: str, n: int, seed: int, tmp: Path, lockstep: bool, speedup: float) -> dict:
    tag = f"{mode}_{seed}_{'ls' if lockstep else 'rt'}"
    out = tmp / f"{tag}.json"
    cmd = [sys.executable, "-m", "gcs_mec", "--swarm", str(n), "--mode", mode, "--mission", mission, "--seed", str(seed),
           "--run", "0", "--no-rerun", "--log-dir", str(tmp / tag), "--json", str(out)]
    cmd += ["--lockstep"] if lockstep else ["--speedup", str(speedup)]
    subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=ROOT)
    s = json.loads(out.read_text()) if out.exists() else {}
    logs = list((tmp / tag).glob("*/mec.log"))
    s["upload_timeouts"] = sum(f.read_text(errors="replace").count("upload failed (timeout)") for f in logs)
    return s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", default=str(builtin_mission("paper_plant")))
    ap.add_argument("--mode", default="dt1")
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--seeds", default="0-19")
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    mission = load_mission(args.mission)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_rt_gap_") as tmp:
        for seed in _seeds(args.seeds):
            b = run_batch(mission, args.mode, args.n, 0, [0], seed=seed)[0]
            ls = sitl(args.mission, args.mode, args.n, seed, Path(tmp), True, args.speedup)
            rt = sitl(args.mission, args.mode, args.n, seed, Path(tmp), False, args.speedup)
            row = {"seed": seed, "batch_it": b["iterations"], "batch_detours": b["detours"], "batch_moves": b["moves"]}
            for name, s in (("ls", ls), ("rt", rt)):
                row.update({f"{name}_{k}": s.get(k) for k in ("iterations", "moves", "detours", "detours_busy",
                                                             "detour_failures", "upload_timeouts", "rounds_skipped",
                                                             "wall_s", "status")})
                row[f"{name}_late_ul"] = (s.get("msgs_by_type") or {}).get("late_SWARM_STATE", 0)
            rows.append(row)
            print(json.dumps(row), flush=True)
            if args.out:
                with open(args.out, "a") as f:
                    f.write(json.dumps(row) + "\n")
    keys = [k for k in rows[0] if k != "seed" and not k.endswith("status")]
    print("medians:", {k: statistics.median([r[k] for r in rows if r.get(k) is not None] or [float("nan")]) for k in keys})
    return 0


if __name__ == "__main__":
    sys.exit(main())
