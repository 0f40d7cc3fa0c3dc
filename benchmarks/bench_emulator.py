"""Datagrams per second through ``python -m link_emulator``, end to end with every packet recorded.

Processes (all on this machine, all counted in the CPU columns):
- ``emulator``: ``python -m link_emulator`` with ``--per``, a fixed latency (a copy of the
  paper_plant mission with ``[latency]`` fixed ``--latency-ms``, jitter 0, so the model's
  delay of every datagram is known), the packet log on. ``--shards K`` starts K emulator
  processes on one run (``--shard i/K``), shard 1 listening on Zenoh, the others connected.
- ``gen``: one load generator per shard. It offers HEARTBEATs (each one unique) to that
  shard's vehicle ports at ``rate / K`` per second, from one socket (so every vehicle's
  downlink comes back to it), and its fake MEC socket (the shard's ``--mec``) counts what
  arrives and, with ``--echo``, sends every datagram back (downlink), so each offered
  datagram makes two through the emulator. It sends and reads in ``sendmmsg`` / ``recvmmsg``
  batches (``udp_batch``), so it leaves the cores to the emulator. Receive times are the
  kernel's (SO_TIMESTAMPNS), so the generator's own lag does not count as emulator latency.
- ``sink``: what the MEC does with the packet records: ``MecBus`` subscribes
  ``swarm/<run>/link/packets``, every 50 ms the batches go through ``RunRecorder.add_packets``
  (in columns, as ``Coordinator.pump``) and every 100 ms ``flush_packets`` writes them into a
  real ``.rrd``, which is read back at the end and its ``/link/packets`` rows counted.
  ``--sink-nice N`` / ``--emulator-nice N`` run the sink / the emulator at that nice value,
  to study what sets the added-latency tail when all three share 2 cores (docs/performance.md:
  the recording's CPU bursts and the scheduler, not the emulator's own CPU per datagram).

Per offered rate it prints: datagrams/s offered to the emulator (up + echoed down) and
carried, the loss (should equal the PER), the share recorded by the sink, the emulator's CPU
per datagram it decided (the sink's count; kernel drops before the emulator excluded), the added latency
(measured one-way delay minus the model's) p50 / p99 / max per direction, kernel UDP
receive-buffer drops on the host, CPU in % of one core per process (utime+stime from /proc),
and what else used the cores meanwhile (load average, the busiest other processes).

    python benchmarks/bench_emulator.py [--vehicles 10] [--shards 1] [--rates 4000,8000,16000]
        [--seconds 5] [--echo] [--per 0.1] [--latency-ms 5] [--no-sink] [--no-packet-log]
        [--tree DIR] [--json FILE] [--threads] [--batch-window-ms MS] [--sink-nice N] [--emulator-nice N]
    python benchmarks/bench_emulator.py --decider-only [--swarm-mix] [--tree DIR] [--compare DIR]   # the decision path alone
    python benchmarks/bench_emulator.py --gil-convoy [--seconds 3]   # sends next to a busy thread, with and without the GIL

``--tree DIR`` runs the emulator and the sink from another checkout (before/after comparisons).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import selectors
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "link_emulator"))
from emu_helpers import free_udp_run  # noqa: E402
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def thread_cpu_s(pid: int) -> dict[str, float]:
    """CPU seconds per thread name of a process (Python threads and Zenoh's native ones)."""
    out: dict[str, float] = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            name = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
            fields = Path(f"/proc/{pid}/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        name = re.sub(r"[-_]?\d+$", "", name) or name  # tokio/zenoh workers numbered: one line per kind
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return out


def udp_rcvbuf_errors() -> int:
    lines = [ln.split() for ln in Path("/proc/net/snmp").read_text().splitlines() if ln.startswith("Udp:")]
    return int(dict(zip(lines[0], lines[1])).get("RcvbufErrors", 0))


def free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


# -- the load generator (one per shard) --------------------------------------------------------
def gen_main(args) -> int:
    sys.path.insert(0, str(Path.cwd()))
    from uav_firmware_sim.dialect import mavlink_module

    mod = mavlink_module()
    sysids, ports = json.loads(args.sysids), json.loads(args.ports)
    mec, vehicles = udp_socket(), udp_socket()  # one socket sends every vehicle's uplink (to its port) and gets every downlink
    mavs = [mod.MAVLink(None, srcSystem=s, srcComponent=1) for s in sysids]
    counter = [0]

    def frames(n: int) -> list[bytes]:  # unique bytes per datagram: custom_mode counts
        out = []
        for i in range(n):
            k = i % len(mavs)
            counter[0] += 1
            if args.p2p:
                out.append(mavs[k].swarm_state_encode(0, 0, counter[0] & 0xFFFF, 1.0, 2.0, 3.0, 1.0, 2.0, float(counter[0]), 0).pack(mavs[k]))
            else:
                out.append(mavs[k].heartbeat_encode(2, 3, 0, counter[0], 0).pack(mavs[k]))
        return out

    print(json.dumps({"mec_port": mec.getsockname()[1]}), flush=True)
    batch: list[bytes] = []
    for line in sys.stdin:
        cmd = json.loads(line)
        if cmd.get("stop"):
            break
        if "prepare" in cmd:  # the frames are built before the measured window (pymavlink packs ~10 us each)
            batch = frames(int(cmd["prepare"]))
            print(json.dumps({"prepared": len(batch)}), flush=True)
            continue
        if len(batch) != int(cmd["rate"] * cmd["seconds"]):
            batch = frames(int(cmd["rate"] * cmd["seconds"]))
        print(json.dumps(offer(batch, cmd, mec, vehicles, ports, args.echo)), flush=True)
    return 0


def offer(batch: list[bytes], cmd: dict, mec, vehicles, ports, echo: bool) -> dict:
    """Send ``batch`` at ``cmd['rate']``/s from ``cmd['t0']`` in 1 ms bursts; receive meanwhile.

    Cheap on purpose, so the emulator gets the cores: a burst (datagram i to vehicle port
    ``i % len(ports)``) is one ``sendmmsg`` from the one vehicle-side socket, reads are
    ``recvmmsg`` batches with the kernel's receive stamps, and the echoes of a read go back in
    one ``sendmmsg`` (``udp_batch``). A burst's send stamp is taken before its call: a
    datagram late in the burst counts the few us before it as added latency (never less)."""
    from link_emulator.emulator.udp_batch import BatchReader, BatchSender

    reader, sender = BatchReader(), BatchSender()
    sel = selectors.DefaultSelector()
    sel.register(mec, selectors.EVENT_READ, "mec")
    sel.register(vehicles, selectors.EVENT_READ, "vehicle")
    sent_t: dict[bytes, float] = {}
    echo_t: dict[bytes, float] = {}
    up_ms, down_ms = [], []
    echoes: list[tuple[bytes, tuple]] = []
    counts = {"got": 0, "back": 0, "echoed": 0}
    rate, t0, n = cmd["rate"], cmd["t0"], len(batch)
    dests = [("127.0.0.1", p) for p in ports]

    def on_mec(data: bytes, addr: tuple, t_rx: float) -> None:
        t_tx = sent_t.get(data)
        if t_tx is not None:
            up_ms.append(1e3 * (t_rx - t_tx))
        if echo:
            echoes.append((data, addr))

    def on_vehicle(data: bytes, addr: tuple, t_rx: float) -> None:
        t_tx = echo_t.get(data, sent_t.get(data))
        if t_tx is not None:
            down_ms.append(1e3 * (t_rx - t_tx))

    handlers = {"mec": on_mec, "vehicle": on_vehicle}
    time.sleep(max(0.0, t0 - time.time()))
    i, nv = 0, len(dests)
    end = t0 + n / rate + 1.0  # the in-flight tail
    while True:
        now = time.time()
        due = min(n, int((now - t0) * rate) + 1)
        if i < due:
            t_tx = time.time()
            for k in range(i, due):
                sent_t[batch[k]] = t_tx
            sender.send(vehicles, [(batch[k], dests[k % nv]) for k in range(i, due)])
            i = due
        if i >= n and now >= end:
            break
        for key, _ in sel.select(timeout=0.001):
            got = reader.drain(key.fileobj, handlers[key.data])
            counts["got" if key.data == "mec" else "back"] += got
        if echoes:
            t_tx = time.time()
            for data, _ in echoes:
                echo_t[data] = t_tx
            counts["echoed"] += sender.send(mec, echoes)[0]
            echoes.clear()
    sel.close()
    return {"sent": n, **counts, "up_ms": up_ms, "down_ms": down_ms, "wall_s": time.time() - t0}


class Child:
    """A subprocess speaking one JSON line per request on stdin/stdout."""

    def __init__(self, argv: list[str], cwd: Path):
        self.proc = subprocess.Popen(argv, cwd=cwd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                     env={**os.environ, "PYTHONPATH": str(cwd)})
        self.first = json.loads(self.proc.stdout.readline())

    def send(self, obj) -> None:
        self.proc.stdin.write((obj if isinstance(obj, str) else json.dumps(obj)) + "\n")
        self.proc.stdin.flush()

    def read(self) -> dict:
        return json.loads(self.proc.stdout.readline())


# -- the sink (MEC side of the packet records) -------------------------------------------------
def sink_main(args) -> int:
    sys.path.insert(0, str(Path.cwd()))
    if args.sink_nice:  # before any thread: Zenoh's and Rerun's threads inherit it
        os.nice(args.sink_nice)
    from gcs_mec.mec.zenoh_bus import MecBus
    from gcs_mec.recording.rerun_log import RunRecorder
    from missions import builtin_mission, load_mission

    recorder = RunRecorder(args.rrd, load_mission(builtin_mission("paper_plant")), "bench")
    bus = MecBus("bench", connect=[args.connect])
    rows, lock, stop = 0, threading.Lock(), threading.Event()

    def pump() -> None:
        nonlocal rows
        import ctypes

        ctypes.CDLL(None).prctl(15, ctypes.c_char_p(b"sink-recorder"), 0, 0, 0)  # PR_SET_NAME: its CPU in --threads
        k, next_flush = 0, time.monotonic() + 0.1
        while not stop.wait(0.05):
            with lock:
                for cols in bus.drain_packet_columns():  # as the MEC does (Coordinator.pump)
                    recorder.add_packets(cols, k)
                    rows += cols["n"]
                if time.monotonic() >= next_flush:
                    recorder.flush_packets()
                    k += 1
                    next_flush += 0.1

    th = threading.Thread(target=pump, daemon=True)
    th.start()
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        if line.strip() == "count":
            with lock:
                print(json.dumps({"rows": rows}), flush=True)
        elif line.strip() == "stop":
            break
    stop.set()
    th.join()
    with lock:
        for rec in bus.drain_packets():
            recorder.add_packet(rec, 0)
            rows += 1
    missed = bus.missed_batches
    bus.close()
    recorder.close()
    from rerun.chunk import RrdReader

    rrd_rows = sum(c.to_record_batch().num_rows for c in RrdReader(str(args.rrd)).stream()
                   if c.entity_path == "/link/packets")
    print(json.dumps({"rows": rows, "rrd_rows": rrd_rows, "missed_batches": missed,
                      "rrd_bytes": Path(args.rrd).stat().st_size}), flush=True)
    return 0


# -- the decision path alone (no sockets, no Zenoh): CPU per datagram by batch size ----------------
def decider_main(args) -> int:
    """``BaseStationEdge._decide`` on batches of HEARTBEATs (10 vehicles, up and down, PER 0.1,
    fixed 5 ms), the releases not scheduled and the bus a no-op: inspection, draws, release
    times, accounting and the packet rows with their encoding. CPU (``process_time``) per
    datagram, so it hardly depends on what else runs on the cores (cache contention aside)."""
    sys.path.insert(0, str(Path.cwd()))
    from link_emulator.emulator.config import EmulatorConfig
    from link_emulator.emulator.edges import BaseStationEdge
    from link_emulator.emulator.fate import FateModel
    from link_emulator.emulator.frames import FrameInspector
    from link_emulator.emulator.packets import encode_batch
    from link_emulator.emulator.stats import LinkStats
    from missions.schema import Latency, LatencyDirection
    from uav_firmware_sim.dialect import mavlink_module

    class NoBus:
        def publish(self, *a, **k): ...
        def subscribe(self, *a): ...

    mod, fixed = mavlink_module(), LatencyDirection(fixed_s=0.005, jitter_s=0.0)
    cfg = EmulatorConfig(n_vehicles=10, vehicle_port_base=0, per_override=0.1)
    fate = FateModel(cfg.all_sysids, 0, truth=None, per_maps=None, base_station_cell=None, per_override=0.1, draw_key=(0, 0, 1))
    edge = BaseStationEdge(cfg, NoBus(), LinkStats("bench", "bs-edge"), time.time, fate=fate, truth=None,
                           latency=Latency(uplink=fixed, downlink=fixed), inspector=FrameInspector())
    edge.scheduler.schedule_many = lambda entries: None
    mavs = [mod.MAVLink(None, srcSystem=s, srcComponent=1) for s in cfg.sysids]
    frames = [mavs[i % 10].heartbeat_encode(2, 3, 0, i, 0).pack(mavs[i % 10]) for i in range(1000)]
    out = {}
    for size in (1, 5, 25, 100, 500):
        t = time.time()
        batches = [[("up" if i % 2 else "down", 1 + i % 10, frames[i % 1000], t) for i in range(k, k + size)]
                   for k in range(0, args.decider_n, size)]
        t0 = time.process_time()
        for b in batches:
            edge._decide(b)
        rows = edge.packets.take()
        for k in range(0, len(rows), 1000):
            encode_batch(rows[k:k + 1000], 0)
        out[size] = 1e6 * (time.process_time() - t0) / (len(batches) * size)
    print(json.dumps(out), flush=True)
    return 0


def swarm_mix_main(args) -> int:
    """The decision path on a swarm's traffic (``--decider-only --swarm-mix``): 200 vehicles on
    the paper_plant PER maps, the truth table updated once a round for every vehicle (a step
    of 2 m: most stay in their cell), each round every vehicle's SWARM_STATE up (keyed: a
    counter-based draw by round and attempt), SWARM_GBEST down and two HEARTBEATs up,
    shuffled, decided in batches of 8 / 32 / 128. CPU (``process_time``) per datagram, truth
    updates included; the fates are printed as a checksum (equal across trees)."""
    sys.path.insert(0, str(Path.cwd()))
    from link_emulator.emulator.config import EmulatorConfig
    from link_emulator.emulator.edges import BaseStationEdge
    from link_emulator.emulator.emulator import mission_per_maps
    from link_emulator.emulator.fate import FateModel, TruthTable
    from link_emulator.emulator.frames import FrameInspector
    from link_emulator.emulator.stats import LinkStats
    from missions import builtin_mission, load_mission
    from uav_firmware_sim.dialect import mavlink_module

    class NoBus:
        def publish(self, *a, **k): ...
        def subscribe(self, *a): ...

    mission, mod, n = load_mission(builtin_mission("paper_plant")), mavlink_module(), 200
    cfg = EmulatorConfig(n_vehicles=n, vehicle_port_base=0, seed=3)
    out = {}
    for size in (8, 32, 128):
        truth = TruthTable(mission.grid)
        fate = FateModel(cfg.all_sysids, 3, truth=truth, per_maps=mission_per_maps(mission),
                         base_station_cell=mission.base_station_cell, draw_key=(3, 0, 1))
        edge = BaseStationEdge(cfg, NoBus(), LinkStats("bench", "bs-edge"), time.time, fate=fate, truth=truth,
                               latency=mission.config.latency, inspector=FrameInspector())
        edge.scheduler.schedule_many = lambda entries: None
        mavs = {s: mod.MAVLink(None, srcSystem=s, srcComponent=1) for s in (*cfg.sysids, 250)}
        rng, xy = np.random.default_rng(1), np.random.default_rng(2).uniform(100.0, 900.0, (n, 2))
        cpu, count, fates = 0.0, 0, []
        for rnd in range(args.mix_rounds):
            items = []
            for k, s in enumerate(cfg.sysids):
                items.append(("up", s, mavs[s].swarm_state_encode(250, 1, rnd, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 0).pack(mavs[s])))
                items.append(("down", s, mavs[250].swarm_gbest_encode(s, 1, rnd, 1.0, 2.0, 3.0, 0, 0, 0.0, 0.0).pack(mavs[250])))
                items += [("up", s, mavs[s].heartbeat_encode(2, 3, 0, rnd * 2 + j, 0).pack(mavs[s])) for j in range(2)]
            order = rng.permutation(len(items))
            xy += rng.normal(0.0, 2.0, xy.shape)
            t_in = time.time()
            batches = [[(*items[j], t_in) for j in order[k:k + size]] for k in range(0, len(order), size)]
            t0 = time.process_time()
            for k, s in enumerate(cfg.sysids):
                truth.update(s, float(xy[k, 0]), float(xy[k, 1]), rnd)
            for b in batches:
                edge._decide(b)
            cpu += time.process_time() - t0
            count += len(items)
            fates += [r[5] for r in edge.packets.take()]
        out[size] = {"us": 1e6 * cpu / count, "delivered": int(sum(fates)), "checksum": int(np.packbits(fates).sum())}
    print(json.dumps(out), flush=True)
    return 0


# -- the GIL convoy: sends next to a busy thread ----------------------------------------------------
def convoy_main(args) -> int:
    """Wall time of 10 back-to-back UDP sends every ms while one other thread runs Python code,
    with ``socket.sendto`` (releases the GIL per send) and with the emulator's ``HeldSender``
    (libc ``sendto``, GIL held). The gap is the convoy effect the emulator's release path had."""
    sys.path.insert(0, str(Path.cwd()))
    from link_emulator.emulator.udp_io import HeldSender, bind_udp

    sys.setswitchinterval(0.0005)  # as the emulator's CLI
    rx, tx = bind_udp("127.0.0.1", 0), bind_udp("127.0.0.1", 0)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    held, addr, payload = HeldSender(), rx.getsockname(), b"x" * 30
    stop = threading.Event()

    def busy() -> None:
        x = 0
        while not stop.is_set():
            for i in range(100):
                x += i

    th = threading.Thread(target=busy, daemon=True)
    th.start()
    out = {}
    for name, send in (("socket.sendto", lambda: tx.sendto(payload, addr)), ("HeldSender", lambda: held.sendto(tx, payload, addr))):
        took, t_end = [], time.time() + args.seconds
        while time.time() < t_end:
            time.sleep(0.001)
            t0 = time.perf_counter()
            for _ in range(10):
                send()
            took.append(1e3 * (time.perf_counter() - t0))
            try:
                while True:
                    rx.recv(64)
            except BlockingIOError:
                pass
        out[name] = percentiles(took)
    stop.set()
    for name, p in out.items():
        print(f"10 sends next to a busy thread, {name}: ms p50 p99 max {p} (load {os.getloadavg()[0]:.1f})")
    return 0


def run_decider(args) -> None:
    me = [sys.executable, str(Path(__file__).resolve()), "--decider", "--decider-n", str(args.decider_n)]
    me += ["--swarm-mix", "--mix-rounds", str(args.mix_rounds)] if args.swarm_mix else []
    for tree in [t.resolve() for t in (args.tree, *args.compare)]:
        res = subprocess.run(me, cwd=tree, env={**os.environ, "PYTHONPATH": str(tree)}, capture_output=True, text=True)
        if res.returncode:
            print(f"{tree}: failed: {res.stderr.strip().splitlines()[-1:]}")
            continue
        us = json.loads(res.stdout.strip().splitlines()[-1])
        if args.swarm_mix:
            print(f"decision path on a swarm's mix, CPU us per datagram by batch size, {tree}: "
                  + ", ".join(f"{k}: {v['us']:.1f} (delivered {v['delivered']}, checksum {v['checksum']})" for k, v in us.items())
                  + f"; load {os.getloadavg()[0]:.1f}")
            continue
        print(f"decision path CPU us per datagram by batch size, {tree}: "
              + ", ".join(f"{k}: {v:.1f}" for k, v in us.items()) + f"; load {os.getloadavg()[0]:.1f}")


# -- the host: what else runs on the cores -----------------------------------------------------
def process_cpu() -> dict[int, tuple[str, float]]:
    import psutil

    out = {}
    for p in psutil.process_iter(["name", "cmdline", "cpu_times"]):
        try:
            t = p.info["cpu_times"]
            cmd = " ".join(p.info["cmdline"] or [p.info["name"] or "?"])
            out[p.pid] = (cmd, t.user + t.system)
        except (TypeError, AttributeError):
            continue
    return out


def others(before: dict, after: dict, ours: set[int], wall_s: float, top: int = 3) -> str:
    busy = []
    for pid, (cmd, t) in after.items():
        if pid in ours or pid not in before:
            continue
        share = 100 * (t - before[pid][1]) / wall_s
        if share >= 1:
            busy.append((share, re.sub(r"\s+", " ", cmd)[:60]))
    busy.sort(reverse=True)
    total = sum(s for s, _ in busy)
    return f"others {total:.0f} % ({'; '.join(f'{s:.0f} % {c}' for s, c in busy[:top]) or '-'})"


# -- orchestration -----------------------------------------------------------------------------
def bench_mission(tmp: Path, latency_ms: float) -> Path:
    """paper_plant with a fixed latency (jitter 0): every datagram's modelled delay is known."""
    from missions import builtin_mission

    src = Path(builtin_mission("paper_plant"))
    text = src.read_text().replace('yaml = "maps/', f'yaml = "{src.parent.as_posix()}/maps/')
    lat = f"fixed_s = {latency_ms / 1e3}\njitter_s = 0.0\n"
    path = tmp / "bench_mission.toml"
    path.write_text(text + f"\n[latency.uplink]\n{lat}\n[latency.downlink]\n{lat}")
    return path


def start_emulators(args, tree: Path, mission: Path, endpoint: str, mec_ports: list[int], base: int, tmp: Path):
    procs, stats = [], []
    for i in range(args.shards):
        stats.append(tmp / f"link_stats_{i}.json")
        cmd = [sys.executable, "-m", "link_emulator", "--mission", str(mission), "--per", args.per,
               "--vehicles", str(args.vehicles), "--vehicle-port-base", str(base), "--run-id", "bench",
               "--mec", f"127.0.0.1:{mec_ports[i]}", "--stats-json", str(stats[-1])]
        if (tree / "link_emulator" / "ratelimit.py").exists():
            cmd += ["--rate-limit-hz", "0"]  # a throughput benchmark: every source sends far above a vehicle's rate
        if args.shards > 1:
            cmd += ["--shard", f"{i + 1}/{args.shards}"]
        cmd += ["--zenoh-listen", endpoint] if i == 0 else ["--zenoh-connect", endpoint]
        cmd += ["--no-packet-log"] if args.no_packet_log else []
        cmd += ["--release-spin-ms", args.release_spin_ms] if args.release_spin_ms is not None else []
        cmd += ["--batch-window-ms", args.batch_window_ms] if args.batch_window_ms is not None else []
        cmd += ["--gil-switch-ms", args.gil_switch_ms] if args.gil_switch_ms is not None else []
        if args.emulator_nice:  # every thread of it inherits; below 0 needs root or CAP_SYS_NICE
            cmd = ["nice", "-n", str(args.emulator_nice)] + cmd
        p = subprocess.Popen(cmd, cwd=tree, stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(tree)})
        line = p.stderr.readline()
        if not line.rstrip().endswith("; ready"):  # not just "ready" in it: "Address already in use" has it too
            raise RuntimeError(f"emulator {i + 1} did not start: {line.strip()}")
        threading.Thread(target=p.stderr.read, daemon=True).start()  # never block on a full pipe
        procs.append(p)
    return procs, stats


def percentiles(values: list[float]) -> str:
    if not values:
        return "     -      -      -"
    a = np.asarray(values)
    return f"{np.percentile(a, 50):6.2f} {np.percentile(a, 99):6.2f} {a.max():6.1f}"


def run_rate(rate: float, args, gens: list[Child], sink: Child | None, pids: dict, ours: set[int]) -> dict:
    for g in gens:
        g.send({"prepare": int(rate / len(gens) * args.seconds)})
    for g in gens:
        g.read()
    rows0 = sink.read() if sink and not sink.send("count") else None
    c0, host0, drops0, load0 = {k: cpu_s(p) for k, p in pids.items()}, process_cpu(), udp_rcvbuf_errors(), os.getloadavg()
    emus = [p for k, p in pids.items() if k.startswith("emulator")]
    thr0 = [thread_cpu_s(p) for p in emus]
    sink_thr0 = thread_cpu_s(pids["sink"]) if "sink" in pids else {}
    t0 = time.time() + 0.5
    for g in gens:
        g.send({"rate": rate / len(gens), "seconds": args.seconds, "t0": t0})
    res = [g.read() for g in gens]
    wall = time.time() - t0
    cpu = {k: 100 * (cpu_s(p) - c0[k]) / wall for k, p in pids.items()}
    threads: dict[str, float] = {}
    for before, p in zip(thr0, emus):
        for name, t in thread_cpu_s(p).items():
            threads[name] = threads.get(name, 0.0) + t - before.get(name, 0.0)
    sink_threads = {name: t - sink_thr0.get(name, 0.0) for name, t in thread_cpu_s(pids["sink"]).items()} if "sink" in pids else {}
    emu_cpu = sum(v for k, v in cpu.items() if k.startswith("emulator")) * wall / 100
    busy = others(host0, process_cpu(), ours, wall)
    sent = sum(r["sent"] for r in res)
    got = sum(r["got"] for r in res)
    echoed = sum(r["echoed"] for r in res)
    back = sum(r["back"] for r in res)
    offered = sent * (args.vehicles - 1) if args.p2p else sent + echoed  # transmissions the emulator decides
    carried = back if args.p2p else got + back
    recorded = None
    if sink:
        deadline = time.monotonic() + 5.0
        while True:  # the records' tail (bounded)
            sink.send("count")
            recorded = sink.read()["rows"] - rows0["rows"]
            if recorded >= offered or time.monotonic() > deadline:
                break
            time.sleep(0.1)
    up = [d - args.latency_ms for r in res for d in r["up_ms"]]
    down = [d - args.latency_ms * (2 if args.p2p else 1) for r in res for d in r["down_ms"]]
    decided = offered if recorded is None else recorded  # the sink counts what the emulator decided (kernel drops excluded)
    return {"offered_up_per_s": rate, "offered_per_s": offered / args.seconds, "carried_per_s": carried / args.seconds,
            "loss_up": 1 - (back if args.p2p else got) / max(offered if args.p2p else sent, 1), "recorded_share": None if recorded is None else recorded / max(offered, 1),
            "emulator_us_per_datagram": 1e6 * emu_cpu / max(decided, 1), "emulator_threads_cpu_s": threads, "sink_threads_cpu_s": sink_threads, "added_up_ms": up, "added_down_ms": down, "udp_drops": udp_rcvbuf_errors() - drops0, "cpu": cpu,
            "others": busy, "load": [load0, os.getloadavg()]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=10)
    ap.add_argument("--shards", type=int, default=1, help="emulator processes (each with its own load generator)")
    ap.add_argument("--rates", default="4000,8000,16000", help="offered uplink datagrams/s (echo doubles them)")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--latency-ms", type=float, default=5.0, help="fixed one-way latency of the model (jitter 0)")
    ap.add_argument("--no-packet-log", action="store_true")
    ap.add_argument("--release-spin-ms", default=None)
    ap.add_argument("--per", default="0")
    ap.add_argument("--echo", action="store_true", help="the fake MEC sends every datagram back (downlink)")
    ap.add_argument("--p2p", action="store_true", help="offer SWARM_STATE broadcasts: each becomes vehicles-1 peer copies")
    ap.add_argument("--no-sink", action="store_true", help="no packet subscriber / Rerun recording")
    ap.add_argument("--tree", type=Path, default=ROOT, help="checkout to run the emulator and the sink from")
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--sink-nice", type=int, default=0,
                    help="the sink (recorder) at this nice value (19: its CPU bursts wait for a free core)")
    ap.add_argument("--emulator-nice", type=int, default=0,
                    help="the emulator at this nice value (below 0 needs root or CAP_SYS_NICE)")
    ap.add_argument("--threads", action="store_true", help="print the emulator's CPU per thread (Python and Zenoh) per rate")
    ap.add_argument("--batch-window-ms", default=None, help="passed to the emulator (an older --tree without the flag refuses it)")
    ap.add_argument("--gil-switch-ms", default=None, help="passed to the emulator (an older --tree without the flag refuses it)")
    ap.add_argument("--decider-only", action="store_true",
                    help="only time the bs edge's decision path in-process (CPU per datagram by batch size), for --tree and each --compare tree")
    ap.add_argument("--compare", type=Path, action="append", default=[], metavar="DIR", help="with --decider-only: another checkout")
    ap.add_argument("--gil-convoy", action="store_true",
                    help="only time 10 UDP sends next to a busy thread: socket.sendto against the emulator's HeldSender")
    ap.add_argument("--swarm-mix", action="store_true",
                    help="with --decider-only: a swarm's traffic on the PER maps (keyed SWARM_STATE/GBEST, truth updates)")
    ap.add_argument("--mix-rounds", type=int, default=30, help=argparse.SUPPRESS)
    ap.add_argument("--decider-n", type=int, default=20000, help=argparse.SUPPRESS)
    for hidden in ("--gen", "--sink", "--decider"):
        ap.add_argument(hidden, action="store_true", help=argparse.SUPPRESS)
    for hidden in ("--connect", "--rrd", "--sysids", "--ports"):
        ap.add_argument(hidden, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.sink:
        return sink_main(args)
    if args.gen:
        return gen_main(args)
    if args.decider:
        return swarm_mix_main(args) if args.swarm_mix else decider_main(args)
    if args.gil_convoy:
        return convoy_main(args)
    if args.decider_only:
        run_decider(args)
        return 0
    return orchestrate(args)


def orchestrate(args) -> int:
    tree = args.tree.resolve()
    sys.path.insert(0, str(ROOT))
    from link_emulator.emulator.config import shard_sysids

    tmp = tempfile.TemporaryDirectory()
    tmpd = Path(tmp.name)
    mission = bench_mission(tmpd, args.latency_ms)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    base = free_udp_run(args.vehicles)  # the emulator binds base .. base + vehicles - 1
    sysids = tuple(range(1, args.vehicles + 1))
    gens = []
    me = [sys.executable, str(Path(__file__).resolve())]
    for i in range(args.shards):
        mine = shard_sysids(sysids, i, args.shards)
        gens.append(Child(me + ["--gen", "--sysids", json.dumps(mine), "--ports", json.dumps([base + s - 1 for s in mine])]
                          + (["--echo"] if args.echo else []) + (["--p2p"] if args.p2p else []), ROOT))
    emus, stats_files = start_emulators(args, tree, mission, endpoint, [g.first["mec_port"] for g in gens], base, tmpd)
    sink = None if args.no_sink else Child(me + ["--sink", "--connect", endpoint, "--rrd", str(tmpd / "bench.rrd"),
                                                 "--sink-nice", str(args.sink_nice)], tree)
    pids = {f"emulator{i + 1}": p.pid for i, p in enumerate(emus)}
    pids |= {f"gen{i + 1}": g.proc.pid for i, g in enumerate(gens)}
    pids |= {"sink": sink.proc.pid} if sink else {}
    ours = {os.getpid(), *pids.values()}
    results = []
    try:
        time.sleep(1.5)  # Zenoh sessions meet
        print(f"tree {tree}; {args.vehicles} vehicles on {args.shards} emulator process(es), per {args.per}, latency "
              f"{args.latency_ms} ms fixed, packet log {'off' if args.no_packet_log else 'on'}, sink "
              f"{'off' if sink is None else 'MecBus+RunRecorder -> .rrd' + (f' at nice {args.sink_nice}' if args.sink_nice else '')}, echo {'on' if args.echo else 'off'}, "
              f"{f'emulator at nice {args.emulator_nice}, ' if args.emulator_nice else ''}"
              f"{'p2p broadcasts' if args.p2p else 'HEARTBEAT'}; {os.cpu_count()} cores; pids "
              + " ".join(f"{k} {v}" for k, v in pids.items()))
        print(f"{'up/s':>6} {'offered/s':>9} {'carried/s':>9} {'loss':>6} {'recorded':>8} {'emu us/dg':>9} | added ms up p50 p99 max"
              f" | down p50 p99 max | udp drops | CPU % " + " ".join(pids))
        for rate in [float(r) for r in args.rates.split(",")]:
            r = run_rate(rate, args, gens, sink, pids, ours)
            results.append({k: v for k, v in r.items() if not k.startswith("added")}
                           | {k: percentiles(v) for k, v in r.items() if k.startswith("added")})
            rec = "-" if r["recorded_share"] is None else f"{r['recorded_share']:.1%}"
            print(f"{rate:>6.0f} {r['offered_per_s']:>9.0f} {r['carried_per_s']:>9.0f} {r['loss_up']:>6.1%} {rec:>8} "
                  f"{r['emulator_us_per_datagram']:>9.1f} | "
                  f"{percentiles(r['added_up_ms'])} | {percentiles(r['added_down_ms'])} | {r['udp_drops']:>9} | "
                  + " ".join(f"{r['cpu'][k]:.0f}" for k in pids), flush=True)
            print(f"{'':>6} host: load {r['load'][0][0]:.1f} -> {r['load'][1][0]:.1f}; {r['others']}", flush=True)
            if args.threads:
                top = sorted(r["emulator_threads_cpu_s"].items(), key=lambda kv: -kv[1])
                print(f"{'':>6} emulator threads, CPU s: " + ", ".join(f"{k} {v:.2f}" for k, v in top if v >= 0.01), flush=True)
                top = sorted(r["sink_threads_cpu_s"].items(), key=lambda kv: -kv[1])
                print(f"{'':>6} sink threads (sink-recorder: MecBus.drain_packets + RunRecorder), CPU s: "
                      + ", ".join(f"{k} {v:.2f}" for k, v in top if v >= 0.01), flush=True)
    finally:
        for g in gens:
            g.send({"stop": True})
        emu_cpu_s = sum(cpu_s(p.pid) for p in emus)  # before they exit: the load-independent cost figure
        for p in emus:
            p.terminate()
        for p in emus:
            p.wait(timeout=20)
        report_final(stats_files, sink, results, emu_cpu_s)
        for g in gens:
            g.proc.wait(timeout=10)
        tmp.cleanup()
    if args.json:
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    return 0


def report_final(stats_files: list[Path], sink: Child | None, results: list, emu_cpu_s: float) -> None:
    attempts = 0
    for i, path in enumerate(stats_files):
        if not path.exists():
            print(f"emulator {i + 1}: no final stats", file=sys.stderr)
            continue
        st = json.loads(path.read_text())
        tot = st["totals"]
        attempts += sum(tot[d]["attempts"] for d in ("up", "down", "peer"))
        print(f"emulator {i + 1}: " + ", ".join(f"{d} {tot[d]['delivered']}/{tot[d]['attempts']}" for d in ("up", "down", "peer"))
              + f" delivered/attempts; events {st['events']}; max release lateness {1e3 * st.get('scheduler_max_lateness_s', 0.0):.1f} ms")
        for edge, parts in st.get("timing", {}).items():  # newer emulators: where the added latency comes from
            print(f"emulator {i + 1} {edge}: " + "; ".join(
                f"{part} ms p50 {h['p50_ms']:.2f} p99 {h['p99_ms']:.2f} p99.9 {h['p999_ms']:.2f} max {h['max_ms']:.1f} (n {h['n']})"
                for part, h in parts.items() if h["n"]))
        results.append({"emulator_final": {"totals": tot, "events": st["events"], "timing": st.get("timing")}})
    if attempts:
        us = 1e6 * emu_cpu_s / attempts
        print(f"emulator CPU over its lifetime (start-up included): {emu_cpu_s:.1f} s for {attempts} datagrams "
              f"= {us:.1f} us per datagram")
        results.append({"emulator_cpu_us_per_datagram": us})
    if sink is not None:
        sink.send("stop")
        final = sink.read()
        print(f"sink: {final['rows']} records, {final['rrd_rows']} /link/packets rows read back from the .rrd "
              f"({final['rrd_bytes'] / 1e6:.1f} MB), {final['missed_batches']} missed batches; emulator attempts {attempts}")
        results.append({"sink_final": final})
        sink.proc.wait(timeout=30)


if __name__ == "__main__":
    raise SystemExit(main())
