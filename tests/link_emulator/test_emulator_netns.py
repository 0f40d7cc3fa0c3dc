"""SITL over a network: two network namespaces joined by a veth pair stand in for two hosts.

Vehicle host (namespace A): ``python -m uav_firmware_sim`` (3 PX4-flavoured vehicles) and the
emulator's vehicle edge (``python -m link_emulator --role vehicle-edge``), on A's loopback.
Edge server (namespace B): a Zenoh router (``python -m link_emulator router``), the
emulator's bs edge and the MEC (``python -m gcs_mec serve``), on B's loopback. Every Zenoh
session connects to the router with an explicit endpoint; only Zenoh crosses the "network"
(tcp to B's veth address: link/up, link/down, truth). The addresses are a private /30 that exists only inside the two
namespaces this test makes; they are deleted (with every process in them) on every exit path.
Needs root and iproute2; with ``CI=true`` a missing prerequisite fails instead of skipping.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from ci_helpers import skip_unless_ci
from mission_helpers import write_easy_mission
from missions import load_mission

ROOT = Path(__file__).resolve().parents[2]
TAG = f"{os.getpid() % 100000}"
NS_A, NS_B = f"swarmA{TAG}", f"swarmB{TAG}"
SUBNET = f"10.254.{os.getpid() % 250}"
ADDR_A, ADDR_B = f"{SUBNET}.1", f"{SUBNET}.2"
ZENOH = f"tcp/{ADDR_B}:7447"
N = 3

OBSERVER = r"""
import json, sys, time, zenoh, numpy as np
from missions import load_mission
m = load_mission(sys.argv[1]); leak = np.array(m.config.leak.position_m); r = m.config.convergence.radius_m
cfg = zenoh.Config(); cfg.insert_json5("mode", '"client"'); cfg.insert_json5("connect/endpoints", json.dumps([sys.argv[2]]))
cfg.insert_json5("scouting/multicast/enabled", "false")
s = zenoh.open(cfg); done = {}
def on(sample):
    st = json.loads(sample.payload.to_bytes()); cells = st.get("truth_cells", {})
    d = {k: float(np.linalg.norm(m.grid.center_m(np.array(c)) - leak)) for k, c in cells.items()}
    if len(d) == int(sys.argv[3]) and max(d.values()) <= r: done.update(d)
sub = s.declare_subscriber("swarm/ns/link/stats", on); t0 = time.monotonic()
while not done and time.monotonic() - t0 < float(sys.argv[4]): time.sleep(0.1)
print(json.dumps({"converged": bool(done), "distance_m": done, "after_s": round(time.monotonic() - t0, 1)})); s.close()
"""


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=10)


def _remove_namespaces() -> None:
    for ns in (NS_A, NS_B):
        pids = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split()
        for pid in pids:  # only processes this test started can live in its namespaces
            try:
                os.kill(int(pid), signal.SIGKILL)
            except (ProcessLookupError, ValueError):
                pass
        subprocess.run(["ip", "netns", "delete", ns], capture_output=True)  # takes its veth end along


@pytest.fixture
def namespaces():
    if shutil.which("ip") is None or os.geteuid() != 0:
        skip_unless_ci("network namespaces need root and iproute2 (ip)")
    try:
        _ip("netns", "add", NS_A)
        _ip("netns", "add", NS_B)
        _ip("link", "add", f"vA{TAG}", "netns", NS_A, "type", "veth", "peer", "name", f"vB{TAG}", "netns", NS_B)
        for ns, dev, addr in ((NS_A, f"vA{TAG}", ADDR_A), (NS_B, f"vB{TAG}", ADDR_B)):
            _ip("-n", ns, "addr", "add", f"{addr}/30", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
    except (subprocess.CalledProcessError, OSError) as exc:
        _remove_namespaces()
        skip_unless_ci(f"cannot create network namespaces here: {getattr(exc, 'stderr', exc)}")
    try:
        yield
    finally:
        _remove_namespaces()


class Procs:
    """Processes started in a namespace; all stopped (TERM, then KILL) on exit."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir, self.procs = log_dir, {}

    def start(self, name: str, ns: str, *argv: str, ready: str | None = None) -> subprocess.Popen:
        log = open(self.log_dir / f"{name}.log", "w")
        env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
        proc = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", *argv], cwd=ROOT, env=env,
                                stdout=log, stderr=subprocess.STDOUT if ready is None else subprocess.PIPE, text=True)
        self.procs[name] = (proc, log)
        if ready is not None:
            line = proc.stderr.readline()
            assert ready in line, f"{name} did not start: {line}{proc.stderr.read() if proc.poll() is not None else ''}"
        return proc

    def stop(self) -> dict[str, int]:
        for proc, _ in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        codes = {}
        for name, (proc, log) in self.procs.items():
            try:
                codes[name] = proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                codes[name] = proc.wait(timeout=5)
            log.close()
        return codes


def _veth_bytes(ns: str, dev: str) -> dict:
    out = json.loads(subprocess.run(["ip", "-n", ns, "-s", "-j", "link", "show", dev], capture_output=True,
                                    text=True, check=True).stdout)
    return {k: out[0]["stats64"][k]["bytes"] for k in ("rx", "tx")}


@pytest.mark.slow
def test_swarm_converges_across_two_network_namespaces(namespaces, tmp_path):
    mission_path = write_easy_mission(tmp_path)
    mission = load_mission(mission_path)
    procs = Procs(tmp_path)
    speed = "20"
    try:
        procs.start("router", NS_B, "link_emulator", "router", "--listen", ZENOH, ready="; ready")
        procs.start("bs_edge", NS_B, "link_emulator", "--role", "bs-edge", "--mission", str(mission_path),
                    "--run-id", "ns", "--vehicles", str(N), "--zenoh-connect", ZENOH, "--zenoh-listen", "none",
                    "--mec", "127.0.0.1:14550",
                    "--speedup", speed, "--stats-period", "0.5", "--stats-json", str(tmp_path / "bs_stats.json"),
                    ready="; ready")
        procs.start("mec", NS_B, "gcs_mec", "serve", "--listen", "udpin:127.0.0.1:14550", "--mission", str(mission_path),
                    "--log-dir", str(tmp_path / "logs"), "--run-id", "served", "--seed", "1")
        procs.start("vehicle_edge", NS_A, "link_emulator", "--role", "vehicle-edge", "--run-id", "ns",
                    "--vehicles", str(N), "--vehicle-port-base", "14600", "--zenoh-connect", ZENOH,
                    "--stats-json", str(tmp_path / "ve_stats.json"), ready="; ready")
        procs.start("vehicles", NS_A, "uav_firmware_sim", "--mission", str(mission_path), "--count", str(N),
                    "--connect", "udpout:127.0.0.1:14600", "--speedup", speed, "--seed", "1", "--run-id", "ns",
                    "--zenoh-connect", ZENOH)
        observer = subprocess.run(["ip", "netns", "exec", NS_B, sys.executable, "-c", OBSERVER, str(mission_path), ZENOH,
                                   str(N), "60"], cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                                  capture_output=True, text=True, timeout=90)
        crossed = _veth_bytes(NS_A, f"vA{TAG}")
    finally:
        codes = procs.stop()
    seen = json.loads(observer.stdout.strip().splitlines()[-1]) if observer.stdout.strip() else {"stderr": observer.stderr}
    assert seen.get("converged"), (seen, {n: (tmp_path / f"{n}.log").read_text()[-800:] for n in procs.procs})
    assert codes == {"router": 0, "bs_edge": 0, "mec": 0, "vehicle_edge": 0, "vehicles": 0}
    bs = json.loads((tmp_path / "bs_stats.json").read_text())
    ve = json.loads((tmp_path / "ve_stats.json").read_text())
    # all vehicles within the convergence radius at once, from the bs edge's own truth (the MEC
    # keeps guiding afterwards: serve has no stop rule, so later positions may drift out again)
    assert sorted(seen["distance_m"]) == ["1", "2", "3"] and bs["truth_cells"].keys() == {"1", "2", "3"}
    assert max(seen["distance_m"].values()) <= mission.config.convergence.radius_m
    for d in ("up", "down"):  # MAVLink both ways, every datagram through the bs edge across the veth
        assert bs["totals"][d]["delivered"] > 20, bs["totals"]
    # every datagram the vehicle edge took in reached the bs edge (but those in flight at the common SIGTERM)
    # (what is in flight at the stop depends on the shutdown's timing, not on the run's length: a
    # second's worth of the vehicles' traffic, or 2 %, whichever is larger)
    in_flight = ve["events"]["vehicle_rx"] - bs["totals"]["up"]["attempts"]
    assert 0 <= in_flight <= max(0.02 * ve["events"]["vehicle_rx"], 40), in_flight
    assert ve["events"]["vehicle_tx"] > 20 and bs["events"].get("truth_reports", 0) > 10
    assert crossed["tx"] > 10_000 and crossed["rx"] > 2_000  # the traffic really went over the veth
    summary = json.loads((tmp_path / "logs" / "served" / "summary.json").read_text())
    assert sorted(summary["external_vehicles"]) == ["1", "2", "3"]
    ext = summary["external_vehicles"]
    # every vehicle admitted and none failed; phases at the stop vary (a vehicle may be re-engaging)
    assert all(v["phase"] != "failed" for v in ext.values()) and sum(v["iterations"] for v in ext.values()) >= 10, ext
