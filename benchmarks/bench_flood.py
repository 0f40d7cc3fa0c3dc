"""Flood: what one source at 10x a vehicle's normal rate does to the others (issue 10, part 4).

Part 1, latency (real ``python -m link_emulator --no-latency`` and the MEC's own ``MavEndpoint``
with its flood guard as the sink, so the latency is what the stack adds). ``--vehicles`` - 1
honest vehicles send HEARTBEATs at the normal per-vehicle rate
(``link_emulator.ratelimit.normal_rate_hz(--speedup)``); the sink timestamps each arrival and
the latency of every honest datagram (``sendto`` -> ``poll``) is recorded. The last vehicle
sends at the normal rate too in ``baseline``.
Scenarios: ``baseline`` (no flood), ``flood`` (the last vehicle sends valid frames of its
sysid at 10x, and raw random bytes hit the sink's port at 10x) and
``flood_unlimited`` (the same with ``--rate-limit-hz 0`` everywhere). Prints the others' p50 /
p99 latency per scenario and the p99 increase.

Part 2, convergence (``--sitl``): two ``python -m gcs_mec --swarm`` runs (same seed), one with
the flood of ``tests/gcs_mec/test_sitl_flood.py`` (10x raw bytes and 10x frames of a foreign
sysid at the MEC port): iterations, conv_fraction and rate-limited counts of both.

    python benchmarks/bench_flood.py [--vehicles 5] [--speedup 10] [--seconds 15] [--sitl] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT)]

from gcs_mec.mec.endpoint import MavEndpoint  # noqa: E402
from gcs_mec.mec.flood import mec_flood_guard  # noqa: E402
from link_emulator.ratelimit import normal_rate_hz  # noqa: E402
from missions import builtin_mission  # noqa: E402
from uav_firmware_sim.dialect import mavlink_module  # noqa: E402

MAV = mavlink_module()


def heartbeat(packer, seq: int) -> bytes:
    return packer.heartbeat_encode(2, 3, 0, seq & 0xFFFFFFFF, 4).pack(packer)


class Paced(threading.Thread):
    """Calls ``send(k)`` at ``rate_hz`` until ``stop`` (k = 0, 1, ...)."""

    def __init__(self, rate_hz: float, send, stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.rate_hz, self.send, self.stop, self.sent = rate_hz, send, stop, 0

    def run(self) -> None:
        t0 = time.monotonic()
        while not self.stop.is_set():
            delay = t0 + self.sent / self.rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            self.send(self.sent)
            self.sent += 1


def _start_emulator(args, mec_port: int, tmp: Path, limited: bool) -> tuple[subprocess.Popen, dict]:
    ports_file = tmp / "ports.json"
    ports_file.unlink(missing_ok=True)
    cmd = [sys.executable, "-m", "link_emulator", "--mission", str(builtin_mission("paper_plant")), "--per", "0",
           "--vehicles", str(args.vehicles), "--vehicle-port-base", "0", "--ports-json", str(ports_file),
           "--mec", f"127.0.0.1:{mec_port}", "--speedup", str(args.speedup), "--no-packet-log", "--no-latency",
           "--zenoh-listen", f"tcp/127.0.0.1:{_free_tcp()}"]
    if not limited:
        cmd += ["--rate-limit-hz", "0"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    while "ready" not in (line := proc.stderr.readline()):
        if not line and proc.poll() is not None:
            raise SystemExit(f"emulator exited: {proc.stderr.read()[-500:]}")
    return proc, {int(k): v for k, v in json.loads(ports_file.read_text()).items()}


def _free_tcp() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _last_vehicle(sysid: int, port: int, sink_addr, rate_hz: float, raw_flood: bool, seconds: float) -> None:
    """Valid frames of ``sysid`` at ``rate_hz`` to its port and, if ``raw_flood``, random bytes at
    the same rate to the sink, for ``seconds``."""
    stop = threading.Event()
    sock, junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    packer, rng = MAV.MAVLink(None, srcSystem=sysid, srcComponent=1), np.random.default_rng(1)
    threads = [Paced(rate_hz, lambda k: sock.sendto(heartbeat(packer, k), ("127.0.0.1", port)), stop)]
    if raw_flood:
        threads.append(Paced(rate_hz, lambda k: junk.sendto(rng.bytes(64), sink_addr), stop))
    for t in threads:
        t.start()
    time.sleep(seconds)
    stop.set()


def latency_scenario(args, flood: bool, limited: bool) -> dict:
    normal = normal_rate_hz(args.speedup)
    guard = mec_flood_guard(args.speedup, None if limited else 0.0)
    sink = MavEndpoint(("127.0.0.1", 0), flood=guard)
    with tempfile.TemporaryDirectory() as tmpd:
        emu, ports = _start_emulator(args, sink.address[1], Path(tmpd), limited)
    stop = threading.Event()
    sent_at: dict[tuple[int, int], float] = {}
    honest = list(ports)[:-1]  # measured; the last vehicle floods, or (baseline) sends at the normal rate
    fl = list(ports)[-1]
    socks = {s: socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for s in ports}
    senders = []
    for s in honest:
        packer = MAV.MAVLink(None, srcSystem=s, srcComponent=1)

        def send(k, s=s, packer=packer):
            sent_at[(s, k)] = time.time()
            socks[s].sendto(heartbeat(packer, k), ("127.0.0.1", ports[s]))
        senders.append(Paced(normal, send, stop))
    # the last vehicle: the normal rate (baseline) or 10x, plus the raw flood; in a child process
    # so that the flooders do not compete with the sink for this process's GIL
    child = multiprocessing.get_context("fork").Process(
        target=_last_vehicle, args=(fl, ports[fl], sink.address, (10 if flood else 1) * normal, flood, args.seconds),
        daemon=True)
    lat: list[float] = []
    t_end = time.monotonic() + args.seconds
    child.start()
    for t in senders:
        t.start()
    try:
        while time.monotonic() < t_end + 1.0:
            if time.monotonic() > t_end:
                stop.set()
            for msg, _addr in sink.poll(0.05):
                if msg.get_type() != "HEARTBEAT":
                    continue
                key = (msg.get_srcSystem(), msg.custom_mode)
                if key[0] in honest and key in sent_at:
                    lat.append(time.time() - sent_at[key])
    finally:
        stop.set()
        child.join(timeout=5)
        emu.terminate()
        emu.wait(timeout=10)
        sink.close()
    lat_ms = np.array(lat) * 1e3
    offered = {"honest_per_vehicle_hz": round(normal, 1), "honest_vehicles": len(honest)}
    if flood:
        offered |= {"sysid_flood_hz": round(10 * normal, 1), "raw_udp_flood_hz": round(10 * normal, 1)}
    return {"offered": offered, "received": len(lat), "sent": sum(t.sent for t in senders[:len(honest)]),
            "p50_ms": round(float(np.percentile(lat_ms, 50)), 3), "p99_ms": round(float(np.percentile(lat_ms, 99)), 3),
            "mec_rate_limit": guard.snapshot()}


def sitl_pair(args) -> dict:
    sys.path.insert(0, str(ROOT / "tests"))
    sys.path.insert(0, str(ROOT / "tests" / "gcs_mec"))
    import test_sitl_flood as t  # the flood of the suite's test, same mission
    from mission_helpers import write_easy_mission

    out = {}
    with tempfile.TemporaryDirectory() as tmpd:
        mission = write_easy_mission(Path(tmpd) / "mission")
        for flood in (False, True):
            s, sent = t.run_swarm_with_flood(Path(tmpd) / ("flood" if flood else "base"), mission, flood)
            out["flood" if flood else "baseline"] = {
                "converged": s["converged"], "iterations": s["iterations"], "conv_fraction": s["conv_fraction"],
                "round_lag_s": s.get("round_lag_s"), "sent": sent,
                "rate_limited": {k: s["mec_endpoint"]["rate_limit"][k] for k in ("rate_limited_address", "rate_limited_sysid")}}
    return out


def main() -> int:
    import logging

    logging.basicConfig(level=logging.ERROR)  # the MEC endpoint's rejection warnings are counted, not printed
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=5)
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--repeats", type=int, default=3, help="each scenario this often, interleaved (median of the p99s)")
    ap.add_argument("--sitl", action="store_true", help="also the two --swarm runs (convergence)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    res = {"vehicles": args.vehicles, "speedup": args.speedup, "seconds": args.seconds}
    scenarios = (("baseline", False, True), ("flood", True, True), ("flood_unlimited", True, False))
    runs: dict[str, list] = {name: [] for name, _, _ in scenarios}
    for rep in range(args.repeats):  # interleaved: a load spike on the host hits every scenario alike
        for name, flood, limited in scenarios:
            r = latency_scenario(args, flood, limited)
            runs[name].append(r)
            print(f"{rep} {name:16s} offered {r['offered']}  others' latency p50 {r['p50_ms']:.2f} ms  "
                  f"p99 {r['p99_ms']:.2f} ms  ({r['received']}/{r['sent']} received)  MEC limited "
                  f"{r['mec_rate_limit']['rate_limited_address']} by address", flush=True)
    for name, rs in runs.items():
        res[name] = {"offered": rs[0]["offered"], "runs": rs,
                     "p50_ms": round(float(np.median([r["p50_ms"] for r in rs])), 3),
                     "p99_ms": round(float(np.median([r["p99_ms"] for r in rs])), 3)}
        print(f"median over {len(rs)}: {name:16s} p50 {res[name]['p50_ms']:.2f} ms  p99 {res[name]['p99_ms']:.2f} ms")
    res["p99_increase_ms"] = round(res["flood"]["p99_ms"] - res["baseline"]["p99_ms"], 3)
    res["p99_increase_unlimited_ms"] = round(res["flood_unlimited"]["p99_ms"] - res["baseline"]["p99_ms"], 3)
    print(f"others' p99 increase with the flood: {res['p99_increase_ms']:+.2f} ms limited, "
          f"{res['p99_increase_unlimited_ms']:+.2f} ms without limits (target <= 5 ms)")
    if args.sitl:
        res["sitl"] = sitl_pair(args)
        for k, v in res["sitl"].items():
            print(f"sitl {k:9s} converged {v['converged']} iterations {v['iterations']} share {v['conv_fraction']} "
                  f"round lag {v['round_lag_s']} sent {v['sent']} rate-limited {v['rate_limited']}")
    if args.json:
        args.json.write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
