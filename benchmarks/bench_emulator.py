"""Datagrams per second through ``python -m link_emulator``, end to end with the packet records.

Starts the emulator as a subprocess (--per, the mission's latency unless --no-latency) and,
unless --no-sink, a *sink* subprocess that does what the MEC does with the packet records:
``gcs_mec.mec.zenoh_bus.MecBus`` subscribes ``swarm/<run>/link/packets``, every 50 ms the
records are drained and handed one by one to ``RunRecorder.add_packet`` (as
``Coordinator._drain_packets`` does), and every 100 ms (a round) ``flush_packets`` writes
them to a real ``.rrd``. This process offers HEARTBEAT datagrams from N vehicle sockets at
a fixed rate and counts what reaches a fake MEC socket; with --echo the fake MEC sends each
datagram back (downlink), so every offered datagram makes two through the emulator.

Per rate it prints: datagrams/s through the emulator (offered, delivered), records/s that
reached the sink, and CPU in % of one core of the emulator, the sink and this traffic
generator (utime+stime from /proc). At the end the sink reads its .rrd back and the number
of ``link/packets`` rows is compared with the emulator's attempt count.

    python benchmarks/bench_emulator.py [--vehicles 5] [--rates 1000,2000,4000,8000] [--seconds 3]
        [--echo] [--per 0.1] [--no-sink] [--no-packet-log] [--tree DIR]

``--tree DIR`` runs emulator and sink from another checkout (before/after comparisons).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- the sink (MEC side of the packet records) -------------------------------------------------
def sink_main(args) -> int:
    sys.path.insert(0, str(Path.cwd()))
    import numpy as np

    from gcs_mec.mec.zenoh_bus import MecBus
    from gcs_mec.recording.rerun_log import RunRecorder
    from missions import builtin_mission, load_mission

    mission = load_mission(builtin_mission("paper_plant"))
    recorder = RunRecorder(args.rrd, mission, "bench")
    bus = MecBus("bench", connect=[args.connect])
    rows = 0
    lock = threading.Lock()
    stop = threading.Event()
    xy = np.array([100.0, 100.0])

    def pump() -> None:
        nonlocal rows
        k, next_flush = 0, time.monotonic() + 0.1
        while not stop.wait(0.05):
            with lock:
                for rec in bus.drain_packets():
                    recorder.add_packet(rec, k, None if rec.get("delivered", True) else xy)
                    rows += 1
                if time.monotonic() >= next_flush:
                    recorder.flush_packets()
                    k += 1
                    next_flush += 0.1

    th = threading.Thread(target=pump, daemon=True)
    th.start()
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        cmd = line.strip()
        if cmd == "count":
            with lock:
                print(json.dumps({"rows": rows}), flush=True)
        elif cmd == "stop":
            break
    stop.set()
    th.join()
    with lock:
        for rec in bus.drain_packets():
            recorder.add_packet(rec, 0)
            rows += 1
    stats = bus.stats
    bus.close()
    recorder.close()
    from rerun.chunk import RrdReader

    rrd_rows = sum(c.to_record_batch().num_rows for c in RrdReader(str(args.rrd)).stream()
                   if c.entity_path == "/link/packets")
    attempts = sum(v.get("attempts", 0) for v in stats.get("totals", {}).values()) if stats else None
    print(json.dumps({"rows": rows, "rrd_rows": rrd_rows, "last_stats_attempts": attempts,
                      "rrd_bytes": Path(args.rrd).stat().st_size}), flush=True)
    return 0


class Sink:
    def __init__(self, cwd: Path, endpoint: str, rrd: Path):
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--sink", "--connect", endpoint, "--rrd", str(rrd)],
            cwd=cwd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert json.loads(self.proc.stdout.readline()).get("ready")

    def ask(self, cmd: str) -> dict:
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())


# -- traffic ------------------------------------------------------------------------------------
def run_rate(pids: dict, mec: socket.socket, vehicles: list, frames: list, base: int, rate: float, seconds: float,
             echo: bool, sink: Sink | None, p2p: bool = False) -> dict:
    n = int(rate * seconds)
    got = echoed = 0
    mec.setblocking(False)
    for v in vehicles:
        v.setblocking(False)
    rows0 = sink.ask("count")["rows"] if sink else 0
    c0 = {k: cpu_s(p) for k, p in pids.items()}
    t0 = time.perf_counter()

    def receive() -> None:
        nonlocal got, echoed
        try:
            while True:
                data, addr = mec.recvfrom(2048)
                got += 1
                if echo:
                    mec.sendto(data, addr)
        except BlockingIOError:
            pass
        if echo or p2p:
            for v in vehicles:
                try:
                    while True:
                        v.recv(2048)
                        echoed += 1
                except BlockingIOError:
                    pass

    for i in range(n):
        k = i % len(vehicles)
        vehicles[k].sendto(frames[k], ("127.0.0.1", base + k))
        target = t0 + (i + 1) / rate
        while True:  # receive while pacing
            receive()
            if time.perf_counter() >= target:
                break
            time.sleep(min(0.0005, max(0.0, target - time.perf_counter())))
    end = time.perf_counter() + 1.0
    while time.perf_counter() < end:  # the in-flight tail (latency)
        receive()
        time.sleep(0.002)
    wall = time.perf_counter() - t0
    cpu = {k: 100 * (cpu_s(p) - c0[k]) / wall for k, p in pids.items()}
    through = n * (len(vehicles) - 1) if p2p else n + (got if echo else 0)  # datagrams (attempts) the emulator handled
    if p2p:
        got = echoed
    recorded = None
    if sink:
        deadline = time.monotonic() + 5.0
        while True:  # wait for the records to catch up (bounded)
            recorded = sink.ask("count")["rows"] - rows0
            if recorded >= through or time.monotonic() > deadline:
                break
            time.sleep(0.1)
    return {"offered_per_s": rate, "sent": n, "delivered": got, "echoed": echoed, "through": through,
            "through_per_s": through / seconds, "loss": 1 - got / (through if p2p else n), "recorded": recorded, "cpu": cpu}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=5)
    ap.add_argument("--rates", default="500,1000,2000,4000,8000")
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--no-latency", action="store_true")
    ap.add_argument("--no-packet-log", action="store_true")
    ap.add_argument("--release-spin-ms", default=None)
    ap.add_argument("--per", default="0")
    ap.add_argument("--echo", action="store_true", help="the fake MEC sends every datagram back (downlink)")
    ap.add_argument("--p2p", action="store_true",
                    help="offer SWARM_STATE broadcasts (target 0): each becomes vehicles-1 peer copies")
    ap.add_argument("--no-sink", action="store_true", help="no packet subscriber / Rerun recording")
    ap.add_argument("--tree", type=Path, default=ROOT, help="checkout to run emulator and sink from")
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--sink", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--connect", help=argparse.SUPPRESS)
    ap.add_argument("--rrd", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.sink:
        return sink_main(args)

    tree = args.tree.resolve()
    sys.path.insert(0, str(tree))
    from missions import builtin_mission
    from uav_firmware_sim.dialect import mavlink_module

    mav_mod = mavlink_module()
    mec = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mec.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    mec.bind(("127.0.0.1", 0))
    base = free_port(socket.SOCK_DGRAM)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cmd = [sys.executable, "-m", "link_emulator", "--mission", str(builtin_mission("paper_plant")), "--per", args.per,
           "--vehicles", str(args.vehicles), "--vehicle-port-base", str(base),
           "--mec", f"127.0.0.1:{mec.getsockname()[1]}", "--zenoh-listen", endpoint, "--run-id", "bench"]
    cmd += ["--no-latency"] if args.no_latency else []
    cmd += ["--no-packet-log"] if args.no_packet_log else []
    cmd += ["--release-spin-ms", args.release_spin_ms] if args.release_spin_ms is not None else []
    tmp = tempfile.TemporaryDirectory()
    stats_json = Path(tmp.name) / "link_stats.json"
    cmd += ["--stats-json", str(stats_json)]
    proc = subprocess.Popen(cmd, cwd=tree, stderr=subprocess.PIPE, text=True)
    sink = None
    results = []
    try:
        line = proc.stderr.readline()
        if "ready" not in line:
            print("emulator did not start:", line.strip(), file=sys.stderr)
            return 1
        pids = {"emulator": proc.pid, "bench": os.getpid()}
        if not args.no_sink:
            sink = Sink(tree, endpoint, Path(tmp.name) / "bench.rrd")
            pids["sink"] = sink.proc.pid
        vehicles, frames = [], []
        for k in range(args.vehicles):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            s.bind(("127.0.0.1", 0))
            vehicles.append(s)
            m = mav_mod.MAVLink(None, srcSystem=1 + k, srcComponent=1)
            if args.p2p:
                frames.append(m.swarm_state_encode(0, 0, 1, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 0).pack(m))
            else:
                frames.append(m.heartbeat_encode(2, 3, 0, 0, 0).pack(m))
        time.sleep(1.0)
        idle = {k: cpu_s(p) for k, p in pids.items()}
        time.sleep(1.0)
        print(f"tree {tree}; {args.vehicles} vehicles, per {args.per}, latency {'off' if args.no_latency else 'mission'}, "
              f"packet log {'off' if args.no_packet_log else 'on'}, sink {'off' if sink is None else 'MecBus+RunRecorder'}, "
              f"echo {'on' if args.echo else 'off'}, {'p2p broadcasts' if args.p2p else 'HEARTBEAT'}; idle CPU "
              + ", ".join(f"{k} {100 * (cpu_s(p) - idle[k]):.0f} %" for k, p in pids.items()))
        print(f"{'offered/s':>9} {'through/s':>9} {'loss':>6} {'recorded':>9} |"
              + "".join(f" {k + ' CPU%':>13}" for k in pids))
        for rate in [float(r) for r in args.rates.split(",")]:
            r = run_rate(pids, mec, vehicles, frames, base, rate, args.seconds, args.echo, sink, args.p2p)
            results.append(r)
            rec = "-" if r["recorded"] is None else f"{r['recorded'] / max(r['through'], 1):.1%}"
            print(f"{r['offered_per_s']:>9.0f} {r['through_per_s']:>9.0f} {r['loss']:>6.1%} {rec:>9} |"
                  + "".join(f" {r['cpu'][k]:>13.0f}" for k in pids), flush=True)
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        if stats_json.exists():
            st = json.loads(stats_json.read_text())
            tot = st["totals"]
            print("emulator: " + ", ".join(f"{d} {tot[d]['delivered']}/{tot[d]['attempts']}" for d in ("up", "down", "peer"))
                  + f" delivered/attempts; events {st['events']}; max release lateness "
                  f"{1e3 * st.get('scheduler_max_lateness_s', 0.0):.1f} ms")
            results.append({"emulator_final": {"totals": tot, "events": st["events"]}})
        if sink is not None:
            try:
                final = sink.ask("stop")
                print(f"sink: {final['rows']} records, {final['rrd_rows']} link/packets rows read back from the .rrd "
                      f"({final['rrd_bytes'] / 1e6:.1f} MB); emulator's last stats: {final['last_stats_attempts']} attempts")
                results.append({"sink_final": final})
            except Exception as exc:  # noqa: BLE001 - a report, not a test
                print(f"sink failed: {exc}", file=sys.stderr)
            sink.proc.wait(timeout=30)
        tmp.cleanup()
    if args.json:
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
