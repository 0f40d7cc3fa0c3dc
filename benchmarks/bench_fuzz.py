"""Fuzz at scale: N fuzzed datagrams (``uav_firmware_sim.fuzz``) to a real MEC (``python -m gcs_mec
serve``) and a real simulated vehicle (``python -m uav_firmware_sim``) over loopback UDP.

For each target it checks 0 crashes, that it still serves a legitimate client afterwards, and
RSS after N <= RSS after N/10 + 10 MB, and prints the figures. Sending is paced so that every
datagram is read by the target: in batches, each waiting until the target's socket queue
(``/proc/net/udp``) is empty. The vehicle is also held under its flood guard (2000 datagrams/s)
so that its parser, not the guard, sees the fuzz. Kernel drops are printed (expected 0).

    python benchmarks/bench_fuzz.py                        # 10^6 to each (the issue's figure)
    python benchmarks/bench_fuzz.py --datagrams 10000 --vehicle-datagrams 4000   # the test suite's run
    python benchmarks/bench_fuzz.py --target mec --json out.json

Exit status 0 when every check passes, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil

from missions import builtin_mission
from uav_firmware_sim.dialect import MEC_SYSID, mavlink_module
from uav_firmware_sim.fuzz import Fuzzer

MAV = mavlink_module()
MISSION = str(builtin_mission("paper_plant"))
LEGIT_SYSID = 240  # the fuzz uses system ids 1..199 only, so this one is the legitimate client's


def udp_state(port: int) -> tuple[int, int] | None:
    """(rx_queue bytes, kernel drops) of the UDP socket bound to ``port`` (Linux /proc/net/udp); None if unbound."""
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        f = line.split()
        if int(f[1].split(":")[1], 16) == port:
            return int(f[4].split(":")[1], 16), int(f[-1])
    return None


def udp_queue(port: int) -> tuple[int, int]:
    return udp_state(port) or (0, 0)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_listening(port: int, proc, timeout_s: float = 30.0) -> None:
    end = time.monotonic() + timeout_s
    while udp_state(port) is None:
        if proc.poll() is not None or time.monotonic() > end:
            raise RuntimeError(f"target never bound UDP {port} (exit {proc.poll()})")
        time.sleep(0.05)


def finish(proc, res: dict) -> None:
    """SIGTERM the target, wait for a clean exit; exit code and traceback into ``res``."""
    proc.terminate()
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    res["exit_code"] = proc.returncode
    res["traceback"] = "Traceback" in err


def blast(proc, dest: tuple[str, int], n: int, seed: int, rate_per_s: float | None, batch: int = 200,
          checkpoint: int | None = None) -> dict:
    """Send ``n`` fuzzed datagrams; RSS at ``checkpoint`` and at the end; crash = the process exited."""
    fuzz = Fuzzer(seed)
    fuzz.packers = fuzz.packers[:199]  # system ids 1..199 (LEGIT_SYSID stays the client's)
    ps = psutil.Process(proc.pid)
    out = {"sent": 0, "bytes": 0, "rss_checkpoint_mb": None}
    t0 = time.monotonic()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.setblocking(True)
        while out["sent"] < n and proc.poll() is None:
            for _ in range(min(batch, n - out["sent"])):
                _, data = fuzz.next()
                try:
                    s.sendto(data, dest)
                except OSError:  # e.g. EMSGSIZE never happens below 64 KB; ENOBUFS: retry once
                    time.sleep(0.001)
                    s.sendto(data, dest)
                out["sent"] += 1
                out["bytes"] += len(data)
            end = time.monotonic() + 10.0
            while udp_queue(dest[1])[0] > 0 and time.monotonic() < end and proc.poll() is None:
                time.sleep(0.0005)
            if rate_per_s:
                lag = out["sent"] / rate_per_s - (time.monotonic() - t0)
                if lag > 0:
                    time.sleep(lag)
            if checkpoint and out["rss_checkpoint_mb"] is None and out["sent"] >= checkpoint:
                time.sleep(0.5)
                out["rss_checkpoint_mb"] = ps.memory_info().rss / 2**20
    out["wall_s"] = round(time.monotonic() - t0, 1)
    out["rate_per_s"] = round(out["sent"] / max(out["wall_s"], 1e-9))
    out["crashed"] = proc.poll() is not None
    time.sleep(0.5)
    out["rss_end_mb"] = ps.memory_info().rss / 2**20 if not out["crashed"] else None
    out["kernel_drops"] = udp_queue(dest[1])[1]
    out["kinds"] = fuzz.counts
    return out


def legit_mec_client(port: int, timeout_s: float = 15.0) -> bool:
    """A standard autopilot (HEARTBEAT PX4) is admitted and hears the MEC (sysid MEC_SYSID)."""
    mav = MAV.MAVLink(None, srcSystem=LEGIT_SYSID, srcComponent=1)
    parser = MAV.MAVLink(None)
    parser.robust_parsing = True
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.settimeout(0.2)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            s.sendto(MAV.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav), ("127.0.0.1", port))
            try:
                data = s.recv(65535)
            except socket.timeout:
                continue
            if any(m.get_srcSystem() == MEC_SYSID for m in parser.parse_buffer(data) or []):
                return True
    return False


def run_mec(n: int, seed: int, workdir: Path) -> dict:
    port = free_port()
    cmd = [sys.executable, "-m", "gcs_mec", "serve", "--listen", f"udpin:127.0.0.1:{port}", "--mission", MISSION,
           "--mode", "rw1", "--no-takeoff", "--max-vehicles", "254", "--log-dir", str(workdir), "--run-id", "fuzz",
           "--rate-limit-hz", "0"]  # every fuzzed datagram reaches the parser (flood limits: bench_flood.py)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    res: dict = {"crashed": True, "legit_client_served": False}
    try:
        wait_listening(port, proc)
        res = blast(proc, ("127.0.0.1", port), n, seed, None, checkpoint=max(n // 10, 1))
        res["legit_client_served"] = (not res["crashed"]) and legit_mec_client(port)
    finally:
        finish(proc, res)
    summary = workdir / "fuzz" / "summary.json"
    if summary.exists():
        s = json.loads(summary.read_text())
        res["mec_endpoint"] = {k: s["mec_endpoint"][k] for k in ("rx_frames", "bad_datagrams", "rejected_frames")}
        res["rejected_by_reason"] = s["mec_endpoint"]["rejected_by_reason"]
        res["admission"] = {k: s["admission"][k] for k in ("admitted", "dropped_frames")}
    return res


def legit_vehicle_client(gcs: socket.socket, vehicle_addr, timeout_s: float = 10.0) -> bool:
    """COMMAND_LONG (an unsupported id) to the vehicle -> COMMAND_ACK back on the GCS link."""
    mav = MAV.MAVLink(None, srcSystem=255, srcComponent=190)
    parser = MAV.MAVLink(None)
    parser.robust_parsing = True
    end = time.monotonic() + timeout_s
    gcs.settimeout(0.2)
    while time.monotonic() < end:
        gcs.sendto(MAV.MAVLink_command_long_message(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav), vehicle_addr)
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end:
            try:
                data = gcs.recv(65535)
            except socket.timeout:
                continue
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "COMMAND_ACK" and m.command == 31999:
                    return True
    return False


def run_vehicle(n: int, seed: int, workdir: Path, rate_per_s: float) -> dict:
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    stats = workdir / "vehicle_stats.json"
    cmd = [sys.executable, "-m", "uav_firmware_sim", "--mission", MISSION, "--connect",
           f"udpout:127.0.0.1:{gcs.getsockname()[1]}", "--stats-json", str(stats)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    res: dict = {"crashed": True, "legit_client_served": False}
    try:
        gcs.settimeout(30.0)
        _, vehicle_addr = gcs.recvfrom(65535)  # its first HEARTBEAT: where it listens
        res = blast(proc, vehicle_addr, n, seed, rate_per_s, batch=100, checkpoint=max(n // 10, 1))
        res["legit_client_served"] = (not res["crashed"]) and legit_vehicle_client(gcs, vehicle_addr)
    finally:
        finish(proc, res)
        gcs.close()
    if stats.exists():
        s = json.loads(stats.read_text())
        links = [v for v in s.get("vehicles", {}).values()] if isinstance(s.get("vehicles"), dict) else []
        res["vehicle_counters"] = s.get("totals", links[0] if links else s)
    return res


def verdict(res: dict) -> bool:
    rss_ok = res.get("rss_end_mb") is not None and res["rss_end_mb"] <= res["rss_checkpoint_mb"] + 10.0
    res["rss_ok"] = rss_ok
    return bool(not res["crashed"] and res["exit_code"] == 0 and not res["traceback"] and res["legit_client_served"]
                and rss_ok)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datagrams", type=float, default=1e6)
    ap.add_argument("--target", choices=("mec", "vehicle", "both"), default="both")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--vehicle-datagrams", type=float, default=None, help="to the vehicle (default --datagrams)")
    ap.add_argument("--vehicle-rate", type=float, default=1800.0, help="datagrams/s to the vehicle (its guard: 2000)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    n = int(args.datagrams)
    results = {}
    with tempfile.TemporaryDirectory(prefix="bench_fuzz_") as tmp:
        if args.target in ("mec", "both"):
            results["mec"] = run_mec(n, args.seed, Path(tmp))
        if args.target in ("vehicle", "both"):
            nv = int(args.vehicle_datagrams or n)
            results["vehicle"] = run_vehicle(nv, args.seed + 1, Path(tmp), args.vehicle_rate)
    ok = True
    for name, res in results.items():
        n = res["sent"]
        passed = verdict(res)
        ok &= passed
        print(f"{name}: {res['sent']} datagrams ({res['bytes'] / 2**20:.0f} MB) in {res['wall_s']} s "
              f"({res['rate_per_s']}/s), crashed {res['crashed']}, exit {res['exit_code']}, "
              f"kernel drops {res['kernel_drops']}, legit client served {res['legit_client_served']}, "
              f"RSS after {max(n // 10, 1)} {res['rss_checkpoint_mb']:.1f} MB, after {n} "
              f"{res['rss_end_mb'] or float('nan'):.1f} MB -> {'PASS' if passed else 'FAIL'}")
        for key in ("mec_endpoint", "rejected_by_reason", "admission", "vehicle_counters"):
            if key in res:
                print(f"  {key}: {json.dumps(res[key], sort_keys=True)}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1, default=str) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
