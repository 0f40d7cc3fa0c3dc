"""Lockstep SITL on the paper plant: the plain command's wall time, equality with batch, real time.

    python benchmarks/bench_lockstep.py                      # plain run, then dt1 n = 20 seed 0 at PER 0 and 0.3
    python benchmarks/bench_lockstep.py --plain-only --repeat 3   # the target: median of 3 plain runs
    python benchmarks/bench_lockstep.py --modes dt1,p2p --n 20 --pers 0.3 --seeds 0,1 --realtime
    python benchmarks/bench_lockstep.py --profile paper --modes dt1,dt2 --n 10 --pers 0.3

First the plain command, ``python -m gcs_mec --swarm N --lockstep`` with its defaults (paper
plant, dt1, seed 0, PER map, latency, run.rrd and the report on): its process wall time (the
target, measured around the process), the summary's session wall, start-up marks, rounds wall
and shutdown marks, the report and exit time after the session, CPU seconds of each process
(MEC, emulator, vehicle hosts; whole run and % of one core over the rounds), the CPU of the
whole process tree and the load average before and after (the machine is shared: quote CPU).
``--realtime`` also runs the same command without --lockstep (``--speedup 10``).

Then, for each (mode, PER, seed): ``python -m gcs_mec --swarm N --lockstep --no-latency --per P
--seed S --run 0`` and the batch row (mode, N, tau 0, run 0, seed S) of ``run_batch`` at the
same PER; prints the eight compared metrics of both worlds, whether they are equal, and the
lockstep wall time (total and rounds only). ``--realtime`` runs each case without --lockstep
too. Exit status 1 when a lockstep run differs from its batch row.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import time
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


def plain(n: int, out_dir: Path, lockstep: bool = True) -> dict:
    """``python -m gcs_mec --swarm n [--lockstep | --speedup 10]`` with its defaults; the summary plus
    ``process_wall_s`` (around the process), ``tree_cpu_s`` (every process of the run) and the load."""
    out = out_dir / f"plain_{'ls' if lockstep else 'rt'}_{time.monotonic_ns()}.json"
    cmd = [sys.executable, "-m", "gcs_mec", "--swarm", str(n), "--log-dir", str(out_dir / out.stem), "--json", str(out),
           *(["--lockstep"] if lockstep else ["--speedup", "10"])]
    load0, ru0 = os.getloadavg()[0], resource.getrusage(resource.RUSAGE_CHILDREN)
    t0, t0_unix = time.monotonic(), time.time()
    subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=ROOT)
    wall = time.monotonic() - t0
    t1_unix = time.time()
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    s = json.loads(out.read_text()) if out.exists() else {"status": "no summary"}
    s["process_wall_s"] = round(wall, 2)
    s["outside_s"] = _outside(out_dir / out.stem, s, t0_unix, t1_unix, out)
    s["tree_cpu_s"] = round(ru1.ru_utime - ru0.ru_utime + ru1.ru_stime - ru0.ru_stime, 2)
    s["load"] = (round(load0, 2), round(os.getloadavg()[0], 2))
    return s


def _outside(log_dir: Path, s: dict, t0_unix: float, t1_unix: float, summary_json: Path) -> dict:
    """Wall s outside the session, from the run folder's file times: ``before`` (start to the MEC
    log's first line: imports, mission), ``report`` (summary.json to the later of report.png and
    report.pdf) and ``exit``
    (the --json file to the process's end: the interpreter's exit)."""
    run = log_dir / str(s.get("run_id", ""))
    out = {}
    try:
        first = (run / "mec.log").read_text().splitlines()[0][:23]
        t_first = time.mktime(time.strptime(first[:19], "%Y-%m-%d %H:%M:%S")) + int(first[20:23]) / 1000  # local time
        out["before"] = round(t_first - t0_unix, 2)
        if (run / "report.pdf").exists():  # the later of the two files (the PDF may be drawn beside the PNG)
            done = max((run / f).stat().st_mtime for f in ("report.png", "report.pdf") if (run / f).exists())
            out["report"] = round(done - (run / "summary.json").stat().st_mtime, 2)
        out["exit"] = round(t1_unix - summary_json.stat().st_mtime, 2)
    except (OSError, IndexError, ValueError):
        pass
    return out


def print_plain(s: dict, label: str) -> None:
    cpu = ", ".join(f"{k} {v.get('cpu_s')} s ({v.get('rounds_cpu_percent')} % over the rounds)"
                    for k, v in (s.get("processes") or {}).items())
    after = s["process_wall_s"] - (s.get("wall_s") or 0.0)
    print(f"{label}: process wall {s['process_wall_s']} s  (session {s.get('wall_s')} s; before the session and "
          f"report + exit after it {after:.2f} s)  status {s.get('status')}  iterations {s.get('iterations')}  "
          f"converged {s.get('converged')}")
    print(f"    start-up {s.get('startup_s')}  rounds {s.get('rounds_wall_s')} s  shutdown {s.get('shutdown_s')}  "
          f"outside the session {s.get('outside_s')}  datagrams {s.get('datagrams')}")
    print(f"    CPU: {cpu}; whole tree {s['tree_cpu_s']} s; load average {s['load'][0]} -> {s['load'][1]}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", default=str(builtin_mission("paper_plant")))
    ap.add_argument("--modes", default="dt1")
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--pers", default="0,0.3")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--realtime", action="store_true", help="also run real-time mode (--speedup 10) for the wall time")
    ap.add_argument("--profile", choices=list(PROFILES), default=None, help="rule profile, in both worlds")
    ap.add_argument("--plain-only", action="store_true", help="only the plain command (no equality cases)")
    ap.add_argument("--no-plain", action="store_true", help="skip the plain command")
    ap.add_argument("--repeat", type=int, default=1, help="plain runs (the median process wall is printed)")
    args = ap.parse_args(argv)
    if not args.no_plain:
        with tempfile.TemporaryDirectory(prefix="bench_lockstep_plain_") as tmp:
            walls = []
            for i in range(max(1, args.repeat)):
                s = plain(args.n, Path(tmp))
                walls.append(s["process_wall_s"])
                print_plain(s, f"plain --swarm {args.n} --lockstep, run {i + 1}")
                sys.stdout.flush()
            print(f"plain --swarm {args.n} --lockstep: median process wall {statistics.median(walls):.2f} s of {walls}")
            if args.realtime:
                print_plain(plain(args.n, Path(tmp), lockstep=False), f"plain --swarm {args.n} --speedup 10 (real time)")
        if args.plain_only:
            return 0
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
