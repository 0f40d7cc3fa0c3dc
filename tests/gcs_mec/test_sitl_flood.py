"""Flood in a real ``python -m gcs_mec --swarm`` run (docs/faults.md, "A source floods").

Four vehicles fly dt1 on the small easy mission while two flooders hit the MEC's UDP port,
each at 10x a vehicle's normal rate: raw random bytes from one socket (caught per source
address), and valid HEARTBEAT frames of one foreign sysid spread over four source sockets,
each under the per-address limit (caught per sysid). The four vehicles must still converge,
the flooders' datagrams must be counted as rate-limited, and the foreign sysid never admitted.
"""

from __future__ import annotations

import json
import re
import socket
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from link_emulator.ratelimit import normal_rate_hz
from sitl_helpers import child_cmdline, stop_tree, swarm_cmd, write_easy_mission

N, SPEEDUP, FLOOD_SYSID = 4, 10.0, 60
FLOOD_HZ = 10 * normal_rate_hz(SPEEDUP)


def _mec_port(proc: subprocess.Popen, timeout_s: float = 60.0) -> int:
    """The MEC's UDP port, from the link emulator's --mec flag."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        cmd = child_cmdline(proc.pid, "link_emulator", "--mec")
        if cmd:
            return int(cmd[cmd.index("--mec") + 1].rsplit(":", 1)[1])
        assert proc.poll() is None, "the run exited early"
        time.sleep(0.1)
    raise AssertionError("no link emulator")


def _flood(port: int, stop: threading.Event, sent: dict) -> None:
    """Both floods, paced at FLOOD_HZ each, until ``stop``."""
    from gcs_mec.mec.messages import mav

    rng = np.random.default_rng(7)
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoof = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(4)]
    packer = mav.MAVLink(None, srcSystem=FLOOD_SYSID, srcComponent=1)
    t0, k = time.monotonic(), 0
    try:
        while not stop.is_set():
            due = t0 + k / FLOOD_HZ
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            junk.sendto(rng.bytes(int(rng.integers(8, 200))), ("127.0.0.1", port))
            hb = mav.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(packer)
            spoof[k % 4].sendto(hb, ("127.0.0.1", port))
            sent["junk"] += 1
            sent["frames"] += 1
            k += 1
    finally:
        for s in (junk, *spoof):
            s.close()


def run_swarm_with_flood(tmp: Path, mission: Path, flood: bool = True) -> tuple[dict, dict]:
    """One ``--swarm`` run, flooded from its first round if ``flood``; (summary, datagrams sent)."""
    out = tmp / "s.json"
    proc = subprocess.Popen(swarm_cmd("--swarm", str(N), "--mode", "dt1", "--mission", str(mission), "--seed", "3",
                                      "--speedup", str(SPEEDUP), "--max-iterations", "150", "--no-rerun",
                                      "--log-dir", str(tmp / "logs"), "--json", str(out)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    stop, sent = threading.Event(), {"junk": 0, "frames": 0}
    flooder = None
    try:
        if flood:
            flooder = threading.Thread(target=_flood, args=(_mec_port(proc), stop, sent), daemon=True)
            flooder.start()
        _, stderr = proc.communicate(timeout=150)
    finally:
        stop.set()
        if flooder is not None:
            flooder.join(timeout=5)
        if proc.poll() is None:
            stop_tree(proc)
    assert proc.returncode == 0, stderr[-2000:]
    assert "Traceback" not in stderr
    return json.loads(out.read_text()), sent


@pytest.mark.slow
def test_flooders_are_rate_limited_and_the_others_converge(tmp_path):
    mission = write_easy_mission(tmp_path / "mission")
    s, sent = run_swarm_with_flood(tmp_path, mission)
    print(f"offered {FLOOD_HZ:.0f}/s per flooder, sent {sent}; converged {s['converged']} share {s['conv_fraction']}")
    rl = s["mec_endpoint"]["rate_limit"]
    print(json.dumps(rl))
    assert s["converged"] is True and s["conv_fraction"] >= 0.75
    assert s["truth_vehicles"] == N and s["ul_ok"] > 0
    assert rl["rate_limited_address"] > sent["junk"] * 0.3  # ~60 % of the junk is over the limit
    assert rl["rate_limited_sysid"] > sent["frames"] * 0.3 and list(rl["by_sysid"]) == [str(FLOOD_SYSID)]
    assert not set(rl["by_sysid"]) & {str(i) for i in range(1, N + 1)}  # no vehicle was ever limited
    adm = s["admission"]  # without --listen the cap is the swarm: the flooder's HEARTBEATs admit nobody
    assert adm["max_vehicles"] == N and adm["admitted"] == N and adm["dropped_frames"]["max_vehicles"] > 0
    assert str(FLOOD_SYSID) not in s["vehicles"]
    mec_log = "".join(p.read_text() for p in (tmp_path / "logs").glob("*/mec.log"))
    warnings = re.findall(r"MEC endpoint: rate limit 68/s: .* dropped \((\d+) so far\)", mec_log)
    assert warnings and all(int(n) & (int(n) - 1) == 0 for n in warnings)
