"""CPU of one vehicle host process (``python -m uav_firmware_sim``) against its vehicle count.

Default (``--swarm``): the host runs as a ``python -m gcs_mec --swarm`` run starts it (the
swarm brain, quiet telemetry, ``--no-leak-broadcast``, the stack's tick and truth rates,
ground truth on Zenoh) against a stand-in MEC in this process: one UDP sink that sends the
round tick (SYSTEM_TIME) to every vehicle each iteration and answers each SWARM_STATE with a
SWARM_GBEST, plus a Zenoh subscriber for the truth records. The host's CPU (user + system,
psutil) is taken over ``--seconds`` after a warm-up that covers take-off and the first
rounds, so the figure is the steady state of a real-time run::

    python benchmarks/bench_vehicles.py --counts 25,50,100,200 --seconds 20
    python benchmarks/bench_vehicles.py --counts 25 --py-spy logs/bench_vehicles   # + a profile

``--telemetry``: the older figure, vehicles on the ground (or ``--airborne``) with the
default streams (about 22 frames/s each) and no app, no Zenoh.
"""

from __future__ import annotations

import argparse
import collections
import functools
import heapq
import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import psutil

from missions import builtin_mission, load_mission
from uav_firmware_sim.dialect import MEC_COMPID, MEC_SYSID, mavlink_module

mav = mavlink_module()
ROOT = Path(__file__).resolve().parents[1]


class StandInMec:
    """Round ticks and a gbest reply per upload, to every vehicle that has been heard."""

    def __init__(self, iteration_s: float, speedup: float, spread_s: float = 0.0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.rx = mav.MAVLink(None, MEC_SYSID, MEC_COMPID)
        self.rx.robust_parsing = True
        self.tx = mav.MAVLink(None, MEC_SYSID, MEC_COMPID)
        self.addr: dict[int, tuple] = {}
        self.uploaders: set[int] = set()
        self.counts: collections.Counter[str] = collections.Counter()
        self.period_s = iteration_s / speedup
        self.iteration_s = iteration_s
        self.round = 0
        self.next_tick = time.monotonic() + self.period_s
        self.best = (0.0, 0.0, float("inf"))
        self.spread_s = float(spread_s)  # --spread-ms: each datagram out held U[0, spread] (virtual wall s)
        self.now = 0.0  # the virtual wall clock (run_virtual sets it)
        self._late: list[tuple] = []  # heap of (due, seq, bytes, addr)
        self._spread_rng = random.Random(0)

    def _send(self, msg, addr) -> None:
        data = msg.pack(self.tx)
        if self.spread_s > 0:
            due = self.now + self._spread_rng.uniform(0.0, self.spread_s)
            heapq.heappush(self._late, (due, len(self.counts) + self.counts["held"], data, addr))
            self.counts["held"] += 1
            return
        self._sendto(data, addr)

    def _sendto(self, data: bytes, addr) -> None:
        try:
            self.sock.sendto(data, addr)
        except OSError:
            self.counts["tx_errors"] += 1

    def release(self, now: float) -> None:
        """Send the held datagrams due by ``now`` (--spread-ms)."""
        while self._late and self._late[0][0] <= now:
            _, _, data, addr = heapq.heappop(self._late)
            self._sendto(data, addr)

    def serve(self, until: float, uploaders: int | None = None) -> None:
        """Answer until ``until`` (monotonic s), or until ``uploaders`` vehicles have uploaded."""
        while time.monotonic() < until and (uploaders is None or len(self.uploaders) < uploaders):
            if not self.drain(1):
                now = time.monotonic()
                self.maybe_tick(now)
                time.sleep(min(0.005, max(0.0, self.next_tick - now)))

    def drain(self, most: int = 1 << 30) -> int:
        """Handle up to ``most`` waiting datagrams; returns how many there were."""
        n = 0
        while n < most:
            try:
                data, addr = self.sock.recvfrom(65535)
            except BlockingIOError:
                break
            n += 1
            self.counts["datagrams"] += 1
            for m in self.rx.parse_buffer(data) or []:
                self._on(m, addr)
        return n

    def maybe_tick(self, now: float) -> None:
        if now >= self.next_tick:
            self._tick(now)

    def _on(self, m, addr) -> None:
        src = m.get_srcSystem()
        self.addr[src] = addr
        name = m.get_type()
        self.counts[name] += 1
        if name == "SWARM_STATE":
            self.uploaders.add(src)
            if m.distance < self.best[2]:
                self.best = (m.x, m.y, m.distance)
            x, y, d = self.best
            self._send(mav.MAVLink_swarm_gbest_message(src, 1, m.round, x, y, d, 0, 0, float("nan"), float("nan")), addr)

    def _tick(self, now: float) -> None:
        self.round += 1
        msg = mav.MAVLink_system_time_message(int(time.time() * 1e6), int(self.round * self.iteration_s * 1000))
        for addr in self.addr.values():
            self._send(msg, addr)
        self.next_tick += self.period_s
        if self.next_tick < now:
            self.next_tick = now + self.period_s


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stack_rates_hz(speedup: float, iteration_s: float) -> tuple[float, float]:
    """Host tick and truth rates a ``python -m gcs_mec --swarm`` run passes its vehicle hosts
    (gcs_mec/swarm/session.py): 50 and 5 Hz at speed-up 1."""
    return (min(200.0, max(50.0, 20.0 * speedup / iteration_s)), min(20.0, max(5.0, 1.0 * speedup / iteration_s)))


def _host_argv(a, count: int, port: int, zenoh_ep: str | None, iteration_s: float) -> list[str]:
    tick_hz, truth_hz = stack_rates_hz(a.speedup, iteration_s)
    argv = [sys.executable, "-m", "uav_firmware_sim", "--mission", str(ROOT / "missions" / "paper_plant.toml"),
            "--count", str(count), "--connect", f"udpout:127.0.0.1:{port}", "--connect-port-step", "0",
            "--speedup", repr(a.speedup)]
    if a.telemetry:
        return argv + (["--autostart"] if a.airborne else [])
    argv += ["--brain", "--brain-mode", "dt1", "--swarm-agents", str(count), "--no-leak-broadcast", "--spawn-key", f"0,{count},0,0", "--run-id", "bench",
             "--tick-hz", repr(a.tick_hz or tick_hz), "--truth-hz", repr(a.truth_hz or truth_hz)]
    return argv + (["--zenoh-connect", zenoh_ep] if zenoh_ep else [])


def _py_spy(pid: int, seconds: float, out: Path) -> subprocess.Popen | None:
    try:
        return subprocess.Popen(["py-spy", "record", "--pid", str(pid), "--duration", str(int(seconds)),
                                 "--format", "raw", "--rate", "50", "-o", str(out)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except OSError as exc:
        print(f"py-spy not available ({exc}); no profile")
        return None


def summarize_raw(path: Path, top: int = 20) -> None:
    """Top functions of a py-spy raw (collapsed stacks) file, by own and by total samples."""
    own: collections.Counter[str] = collections.Counter()
    total: collections.Counter[str] = collections.Counter()
    n = 0
    for line in path.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack:
            continue
        k = int(count)
        n += k
        frames = [f.split(" (")[0] + " (" + f.split(" (")[-1].split(":")[0].rsplit("/", 1)[-1] + ")" for f in stack.split(";")]
        own[frames[-1]] += k
        for f in set(frames):
            total[f] += k
    print(f"profile {path}: {n} samples")
    for title, c in (("own", own), ("total", total)):
        print(f"  by {title} samples:")
        for f, k in c.most_common(top):
            print(f"    {100 * k / max(n, 1):5.1f} %  {f}")


def run_one(a, count: int, mission) -> dict:
    mec = StandInMec(float(mission.config.motion.iteration_s), a.speedup)
    zs = zep = None
    truth = collections.Counter()
    if not a.telemetry and not a.no_zenoh:
        import zenoh

        from link_emulator.emulator.zenoh_io import zenoh_config

        zep = f"tcp/127.0.0.1:{_free_port()}"
        zs = zenoh.open(zenoh_config(listen=[zep], mode="peer"))
        zs.declare_subscriber("swarm/bench/truth/*", lambda s: truth.update(("n",)))
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(_host_argv(a, count, mec.port, zep, mec.iteration_s), env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))  # killed: still stop the host (finally)
        p = psutil.Process(proc.pid)
        # warm-up: start-up, take-off and every vehicle in the rounds (or --telemetry: a fixed time)
        mec.serve(time.monotonic() + (a.warmup if a.telemetry else 120.0), None if a.telemetry else count)
        mec.serve(time.monotonic() + (0.0 if a.telemetry else a.warmup))
        c0, d0, t0, r0, z0 = p.cpu_times(), dict(mec.counts), time.monotonic(), mec.round, truth["n"]
        spy = _py_spy(proc.pid, a.seconds, Path(a.py_spy) / f"host_{count}.txt") if a.py_spy else None
        mec.serve(t0 + a.seconds)
        c1, t1 = p.cpu_times(), time.monotonic()
        rss = p.memory_info().rss
        if spy is not None:
            spy.wait(timeout=30)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        if zs is not None:
            zs.close()
        mec.sock.close()
    wall = t1 - t0
    cpu = (c1.user + c1.system) - (c0.user + c0.system)
    rate = {k: (mec.counts[k] - d0.get(k, 0)) / wall for k in mec.counts}
    return {"count": count, "cpu_pct": 100 * cpu / wall, "per_vehicle_pct": 100 * cpu / wall / count,
            "frames_s": rate.get("datagrams", 0.0), "uploads_s": rate.get("SWARM_STATE", 0.0),
            "truth_s": (truth["n"] - z0) / wall, "rounds": mec.round - r0, "rss_mb": rss / 2**20,
            "heard": len(mec.addr)}


def _host_pass(host, truth_due: bool, wall_s: float) -> None:
    """One pass of ``VehicleHost.run``: datagrams, tick, truth (the loop body of the hosts
    before 2026-12-15 when they lack ``poll`` / ``tick``, so the same script measures both)."""
    if hasattr(host, "tick"):
        host.poll(0.0)
        host.tick()
        if truth_due:
            host._publish_truth(wall_s=wall_s)
        return
    for key, _ in host._sel.select(0.0):
        key.data[0].on_readable(key.data[1])
    for v in host.vehicles:
        v.tick()
    if truth_due:
        host._publish_truth()


def run_virtual(a, count: int, mission) -> dict:
    """The host in this process on a manual clock, stepped at its tick rate; its CPU is this
    thread's time inside the host's calls (poll, tick, truth), so the figure does not depend
    on what else the machine runs (wall-clock mode: a starved host falls behind and does less)."""
    from uav_firmware_sim.host import VehicleHost
    from uav_firmware_sim.swarm_agent import brain_app
    from uav_firmware_sim.vehicle import ManualClock

    make_app = functools.partial(brain_app, mode="dt1", n_agents=count, sysid_base=1, lockstep=False)
    it_s = float(mission.config.motion.iteration_s)
    tick_hz, truth_hz = stack_rates_hz(a.speedup, it_s)
    tick_hz, truth_hz = a.tick_hz or tick_hz, a.truth_hz or truth_hz
    clock = ManualClock(a.speedup)
    mec = StandInMec(it_s, a.speedup, a.spread_ms / 1000.0)
    mec.next_tick = mec.period_s
    zs, truth, listen = None, collections.Counter(), []
    if not a.no_zenoh:
        import zenoh

        from link_emulator.emulator.zenoh_io import zenoh_config

        listen = [f"tcp/127.0.0.1:{_free_port()}"]
    host = VehicleHost(mission, count, connect=f"udpout:127.0.0.1:{mec.port}", connect_port_step=0, clock=clock,
                       app_factory=make_app, spawn_key=(0, count, 0, 0), run_id="bench", tick_hz=tick_hz,
                       truth_hz=truth_hz, zenoh_listen=listen, leak_broadcast=False)
    if listen:
        zs = zenoh.open(zenoh_config(connect=listen, mode="peer"))
        zs.declare_subscriber("swarm/bench/truth/*", lambda s: truth.update(("n",)))
    step_s, next_truth, cpu, t_meas, c0 = 1.0 / tick_hz, 0.0, 0.0, None, None
    try:
        while True:
            clock.advance(step_s)
            wall = clock.wall_s()
            if t_meas is None and len(mec.uploaders) >= count:
                t_meas = wall + a.warmup  # every vehicle in the rounds: warm up, then measure
            if t_meas is not None and wall >= t_meas and c0 is None:
                c0, z0, r0 = dict(mec.counts), truth["n"], mec.round
            if t_meas is not None and wall >= t_meas + a.seconds:
                break
            t0 = time.thread_time()
            _host_pass(host, wall >= next_truth, wall)
            if wall >= next_truth:
                next_truth = wall + 1.0 / truth_hz
            if c0 is not None:
                cpu += time.thread_time() - t0
            mec.now = wall
            mec.drain()
            mec.maybe_tick(wall)
            mec.release(wall)
            time.sleep(0)  # let the kernel deliver the replies before the next step
    finally:
        if os.environ.get("BENCH_DEBUG"):
            print({k: v for k, v in host.counters().items() if v})
        ab = getattr(host, "agent_batch", None)
        per_call = ab.agent_calls / max(ab.calls, 1) if ab is not None else float("nan")
        host.close()
        if zs is not None:
            zs.close()
        mec.sock.close()
    span = a.seconds
    rate = {k: (mec.counts[k] - c0.get(k, 0)) / span for k in mec.counts}
    return {"count": count, "cpu_pct": 100 * cpu / span, "per_vehicle_pct": 100 * cpu / span / count,
            "frames_s": rate.get("datagrams", 0.0), "uploads_s": rate.get("SWARM_STATE", 0.0),
            "truth_s": (truth["n"] - z0) / span, "rounds": mec.round - r0,
            "rss_mb": psutil.Process().memory_info().rss / 2**20, "heard": len(mec.addr), "agents_per_call": per_call}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--counts", "--count", default="25,50,100,200", help="vehicle counts of the host, comma-separated")
    ap.add_argument("--seconds", type=float, default=20.0, help="measurement window (wall s)")
    ap.add_argument("--warmup", type=float, default=5.0,
                    help="wall s after every vehicle's first upload before measuring (--telemetry: after start)")
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--tick-hz", type=float, default=None, help="host loop rate (default: the stack's)")
    ap.add_argument("--truth-hz", type=float, default=None, help="truth rate (default: the stack's)")
    ap.add_argument("--no-zenoh", action="store_true", help="no ground truth on Zenoh")
    ap.add_argument("--telemetry", action="store_true", help="no brain: default streams, no Zenoh (older figure)")
    ap.add_argument("--airborne", action="store_true", help="with --telemetry: arm and take off (--autostart)")
    ap.add_argument("--virtual", action="store_true",
                    help="host in this process on a manual clock: CPU of its calls per virtual second "
                         "(independent of the machine's load; --seconds is then virtual)")
    ap.add_argument("--spread-ms", type=float, default=0.0,
                    help="with --virtual: hold each frame of the stand-in MEC U[0, X] ms (virtual), as the link "
                         "emulator's latency spreads a round's frames, so the host's brain batches are small")
    ap.add_argument("--py-spy", default=None, metavar="DIR", help="also record a py-spy profile of each host here")
    a = ap.parse_args()
    if a.py_spy:
        Path(a.py_spy).mkdir(parents=True, exist_ok=True)
    mission = load_mission(builtin_mission("paper_plant"))
    tick_hz, truth_hz = stack_rates_hz(a.speedup, float(mission.config.motion.iteration_s))
    print(f"load average {os.getloadavg()[0]:.1f}; speedup {a.speedup}; " + ("telemetry only" if a.telemetry else
          f"swarm brain, stand-in MEC, tick {a.tick_hz or tick_hz:g} Hz, truth {a.truth_hz or truth_hz:g} Hz"))
    print(f"{'vehicles':>8} {'host CPU %':>10} {'% / vehicle':>11} {'frames/s':>9} {'uploads/s':>9} "
          f"{'truth/s':>8} {'rounds':>6} {'heard':>5} {'RSS MiB':>7}")
    for count in (int(x) for x in a.counts.split(",")):
        r = run_virtual(a, count, mission) if a.virtual else run_one(a, count, mission)
        print(f"{r['count']:>8} {r['cpu_pct']:>10.1f} {r['per_vehicle_pct']:>11.3f} {r['frames_s']:>9.0f} "
              f"{r['uploads_s']:>9.1f} {r['truth_s']:>8.0f} {r['rounds']:>6} {r['heard']:>5} {r['rss_mb']:>7.0f}"
              + (f"  {r['agents_per_call']:.1f} agents per brain call" if "agents_per_call" in r else ""), flush=True)
        if a.py_spy:
            raw = Path(a.py_spy) / f"host_{count}.txt"
            if raw.exists():
                summarize_raw(raw)
    print(f"load average {os.getloadavg()[0]:.1f}", flush=True)


if __name__ == "__main__":
    main()
    os._exit(0)  # a Zenoh callback thread can keep the interpreter from exiting
