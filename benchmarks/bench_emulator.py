"""Datagrams per second through ``python -m link_emulator`` and its CPU use.

Starts the emulator as a subprocess (--per 0, the mission's latency unless --no-latency),
offers HEARTBEAT datagrams from N vehicle sockets at a fixed rate for a few seconds and
counts what reaches a fake MEC socket. CPU is the emulator's utime+stime from /proc.

    python benchmarks/bench_emulator.py [--vehicles 5] [--rates 1000,2000,4000,8000] [--seconds 3]
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from missions import builtin_mission  # noqa: E402
from uav_firmware_sim.dialect import mavlink_module  # noqa: E402


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_rate(proc_pid: int, mec: socket.socket, vehicles: list, frames: list, base: int, rate: float, seconds: float) -> dict:
    n = int(rate * seconds)
    mec.settimeout(0.05)
    got = 0
    c0, t0 = cpu_s(proc_pid), time.perf_counter()
    for i in range(n):
        k = i % len(vehicles)
        vehicles[k].sendto(frames[k], ("127.0.0.1", base + k))
        target = t0 + (i + 1) / rate
        while True:  # receive while pacing
            try:
                mec.setblocking(False)
                while True:
                    mec.recv(2048)
                    got += 1
            except BlockingIOError:
                pass
            if time.perf_counter() >= target:
                break
            time.sleep(min(0.0005, max(0.0, target - time.perf_counter())))
    mec.settimeout(0.5)
    try:
        while True:
            mec.recv(2048)
            got += 1
    except (socket.timeout, BlockingIOError):
        pass
    wall = time.perf_counter() - t0
    cpu = cpu_s(proc_pid) - c0
    return {"offered_per_s": rate, "sent": n, "delivered": got, "delivered_per_s": got / seconds,
            "loss": 1 - got / n, "emulator_cpu_pct": 100 * cpu / wall}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=5)
    ap.add_argument("--rates", default="500,1000,2000,4000,8000")
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--no-latency", action="store_true")
    ap.add_argument("--no-packet-log", action="store_true")
    ap.add_argument("--release-spin-ms", default="0.2")
    args = ap.parse_args()

    mav_mod = mavlink_module()
    mec = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mec.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    mec.bind(("127.0.0.1", 0))
    base = free_port(socket.SOCK_DGRAM)
    cmd = [sys.executable, "-m", "link_emulator", "--mission", str(builtin_mission("paper_plant")), "--per", "0",
           "--vehicles", str(args.vehicles), "--vehicle-port-base", str(base),
           "--mec", f"127.0.0.1:{mec.getsockname()[1]}", "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}",
           "--run-id", "bench"]
    cmd += ["--no-latency"] if args.no_latency else []
    cmd += ["--no-packet-log"] if args.no_packet_log else []
    cmd += ["--release-spin-ms", args.release_spin_ms]
    proc = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()
        if "ready" not in line:
            print("emulator did not start:", line.strip(), file=sys.stderr)
            return 1
        vehicles, frames = [], []
        for k in range(args.vehicles):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            vehicles.append(s)
            m = mav_mod.MAVLink(None, srcSystem=1 + k, srcComponent=1)
            frames.append(m.heartbeat_encode(2, 3, 0, 0, 0).pack(m))
        time.sleep(0.5)
        idle = cpu_s(proc.pid)
        time.sleep(1.0)
        print(f"idle CPU {100 * (cpu_s(proc.pid) - idle):.1f} %  ({args.vehicles} vehicles, "
              f"latency {'off' if args.no_latency else 'mission'}, packet log {'off' if args.no_packet_log else 'on'})")
        print(f"{'offered/s':>10} {'delivered/s':>12} {'loss':>7} {'emulator CPU %':>15}")
        for rate in [float(r) for r in args.rates.split(",")]:
            r = run_rate(proc.pid, mec, vehicles, frames, base, rate, args.seconds)
            print(f"{r['offered_per_s']:>10.0f} {r['delivered_per_s']:>12.0f} {r['loss']:>7.2%} {r['emulator_cpu_pct']:>15.0f}")
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
