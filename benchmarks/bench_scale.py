"""Swarm size against CPU per process and round lag, in real time (issue 11, part 1).

    python benchmarks/bench_scale.py --sizes 200,300,500,750,1000 [--iterations 30] [--mode dt1] [--speedup 1]
        [--vehicles-per-host K] [--stop-at-first-miss] [--lockstep] [--threshold X] [--emulator-rt-priority P]

Runs ``python -m gcs_mec --swarm N --speedup 1`` on the paper plant for each size (packet log
and run.rrd on, as a user runs it) and prints, per size: the CPU of each process over the rounds
alone (``summary.json["processes"][*]["rounds_cpu_percent"]``, % of one core; vehicle hosts
summed and per vehicle), the round lag p50/p99/max (how late a round started against its
schedule, in wall s), the rounds skipped, the datagrams per wall second through the emulator,
and whether the size held real time (lag p99 below one iteration, no round skipped, and the
telemetry the MEC received per vehicle-s within 90 % of the smallest size's, ``rates_kept``). Above 250
vehicles the run uses several MAVLink networks (``networks``). Beside the CPU % it prints each
process's CPU-seconds per round (``*_cpu_s_per_round``: CPU over the rounds / rounds run), the
figure that stays comparable on a shared machine, where the % and the lag only say how much CPU
the run got; ``--lockstep`` gives CPU-s per round that hardly depend on the load (no verdict).
The machine's load average is printed beside: other jobs on the cores inflate every figure.
``release_late_ms`` is the emulator's own timing (``summary.json["link_release_late_ms"]``):
how late its releases left against their modelled time, p50 / p99 / p99.9 / max.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def run_size(n: int, a, tmp: Path) -> dict:
    out = tmp / f"n{n}.json"
    cmd = [sys.executable, "-m", "gcs_mec", "--swarm", str(n), "--mode", a.mode, "--speedup", str(a.speedup),
           "--max-iterations", str(a.iterations), "--seed", str(a.seed), "--log-dir", str(tmp / "logs"),
           "--json", str(out), *(["--no-rerun"] if a.no_rerun else []),
           *(["--vehicles-per-host", str(a.vehicles_per_host)] if a.vehicles_per_host else []),
           *(["--threshold", str(a.threshold)] if a.threshold else []),
           *(["--emulator-rt-priority", str(a.emulator_rt_priority)] if a.emulator_rt_priority else []),
           *(["--lockstep", "--no-latency", "--per", "0.1"] if a.lockstep else [])]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=a.timeout, cwd=ROOT, env=env)
    if p.returncode != 0 or not out.exists():
        return {"n": n, "error": (p.stderr.strip().splitlines() or ["no output"])[-1]}
    return json.loads(out.read_text())


def row(n: int, s: dict, iteration_s: float) -> dict:
    procs = s.get("processes", {})
    cpu = {k: v.get("rounds_cpu_percent", v.get("cpu_percent", 0.0)) for k, v in procs.items() if "cpu_s" in v}
    hosts = sum(v for k, v in cpu.items() if k.startswith("vehicles"))
    lag = s.get("round_lag_s", {})
    wall = max(s.get("rounds_wall_s", 0.0), 1e-9)
    held = lag.get("p99", 1e9) < iteration_s and not s.get("rounds_skipped") if not s.get("lockstep") else None
    rounds = max(int(s.get("iterations") or 0) - int(s.get("rounds_skipped") or 0), 1)  # rounds that ran
    per_round = {k: round(v / 100.0 * wall / rounds, 4) for k, v in cpu.items()}  # CPU-s over the rounds / rounds
    return {"n": n, "networks": max(len(s.get("networks") or []), 1), "iterations": s.get("iterations"),
            "mec_cpu_s_per_round": per_round.get("mec", 0.0),
            "emulator_cpu_s_per_round": per_round.get("link_emulator", 0.0),
            "hosts_cpu_s_per_round": round(sum(v for k, v in per_round.items() if k.startswith("vehicles")), 4),
            "mec_%": cpu.get("mec", 0.0),
            "emulator_%": cpu.get("link_emulator", 0.0), "hosts_%": round(hosts, 1),
            "per_vehicle_%": round(hosts / n, 3), "total_%": round(sum(cpu.values()), 1),
            "lag_p50_s": lag.get("p50"), "lag_p99_s": lag.get("p99"), "lag_max_s": lag.get("max"),
            "skipped": s.get("rounds_skipped", 0), "dg_per_s": round(s.get("datagrams", 0) / wall),
            "dg_per_vehicle_s": round(s.get("datagrams", 0) / wall / n, 2),
            "telemetry_hz": s.get("telemetry_rx_hz") or {}, "accounting": accounting(s),
            "release_late_ms": s.get("link_release_late_ms"), "real_time": held}


def accounting(s: dict) -> dict:
    """Every datagram accounted for (the identities tests/gcs_mec/test_sitl_1000.py checks in
    lockstep), as differences: ``in_unaccounted`` = datagrams the emulator counted as attempts
    minus those that came in (vehicles' uplinks, the MEC's frames, link-level retries), 0 when
    each one was counted once (in real time, minus those still being read when the emulator
    stopped); ``up_not_taken`` = uplinks the emulator delivered minus frames the MEC's
    endpoints took (in flight when the run stopped, or refused: ``mec_refused``)."""
    try:
        link = json.loads(Path(s["link_stats_file"]).read_text())
    except (KeyError, OSError, ValueError):
        return {}
    t, ev = link["totals"], link["events"]
    came_in = ev["vehicle_rx"] + s["mec_endpoint"]["tx_frames"] + ev.get("control_retries", 0)
    taken = sum(n["rx_frames"] for n in s.get("networks") or []) or s["mec_endpoint"]["rx_frames"]
    return {"in_unaccounted": t["up"]["attempts"] + t["down"]["attempts"] + t["peer"]["attempts"] - came_in,
            "up_not_taken": t["up"]["delivered"] - taken, "up_delivered": t["up"]["delivered"],
            "mec_refused": sum((s["mec_endpoint"].get("rejected_by_reason") or {}).values())}


def rates_kept(rows: list[dict], share: float = 0.9) -> None:
    """A size holds real time only if the telemetry the MEC received over the rounds, per
    vehicle and second (HEARTBEAT and GLOBAL_POSITION_INT, 1 Hz each at the vehicle), stays
    within ``share`` of the smallest size's: saturated hosts keep the round lag but send their
    streams late. (Datagrams per vehicle-s are no measure of that: the detours' mission uploads
    per vehicle, most of them, fall as the swarm grows.)"""
    ok = [r for r in rows if r.get("telemetry_hz")]
    if not ok:
        return
    ref = min(ok, key=lambda r: r["n"])["telemetry_hz"]
    for r in ok:
        low = {m: hz for m, hz in r["telemetry_hz"].items() if ref.get(m) and hz < share * ref[m]}
        if r.get("real_time") and low:
            r["real_time"] = False
            r["why_not"] = "telemetry per vehicle-s " + ", ".join(f"{m} {hz} < {share} x {ref[m]}" for m, hz in low.items())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="200,300,500,750,1000",
                    help="comma-separated swarm sizes (default 200,300,500,750,1000)")
    ap.add_argument("--vehicles-per-host", type=int, default=None, help="vehicles per host process (default: --swarm's)")
    ap.add_argument("--lockstep", action="store_true",
                    help="lockstep rounds (PER 0.1, no latency) instead of real time: CPU-s per round that do not "
                         "depend on how loaded the machine is (no real-time verdict)")
    ap.add_argument("--stop-at-first-miss", action="store_true", help="stop after the first size that missed real time")
    ap.add_argument("--iterations", type=int, default=30, help="rounds per run (default 30)")
    ap.add_argument("--mode", default="dt1")
    ap.add_argument("--speedup", type=float, default=1.0, help="sim / wall time (default 1: real time)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threshold", type=float, default=None,
                    help="--threshold of the runs (1: every run lasts --iterations rounds unless all agents converge)")
    ap.add_argument("--emulator-rt-priority", type=int, default=0, metavar="P",
                    help="the emulator under real-time scheduling (root, CAP_SYS_NICE or ulimit -r)")
    ap.add_argument("--no-rerun", action="store_true", help="without run.rrd (the issue's figure keeps it on)")
    ap.add_argument("--timeout", type=float, default=900.0, help="wall s per run")
    ap.add_argument("--json", default=None, help="also write the rows here")
    a = ap.parse_args()
    from missions import builtin_mission, load_mission

    iteration_s = load_mission(builtin_mission("paper_plant")).config.motion.iteration_s / a.speedup
    rows = []
    with tempfile.TemporaryDirectory() as td:
        for n in (int(x) for x in a.sizes.split(",")):
            load = os.getloadavg()[0]
            s = run_size(n, a, Path(td))
            r = {"error": s["error"], "n": n} if "error" in s else row(n, s, iteration_s)
            r["load_avg"] = round(load, 1)
            rows.append(r)
            rates_kept(rows)
            print(json.dumps(r), flush=True)
            if a.stop_at_first_miss and r.get("real_time") is False:
                break
    if a.json:
        Path(a.json).write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    held = [r["n"] for r in rows if r.get("real_time")]
    print(f"largest size that held real time: {max(held) if held else 'none'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
