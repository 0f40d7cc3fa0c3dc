"""SIGINT / SIGTERM to ``python -m gcs_mec --swarm 5``: no child survives, summary.json is written."""

from __future__ import annotations

import json
import signal
import subprocess
import time

import psutil
import pytest

from sitl_helpers import swarm_cmd, write_easy_mission


def _wait_children(proc: psutil.Process, n_min: int, timeout_s: float) -> list[psutil.Process]:
    deadline = time.monotonic() + timeout_s
    kids: list[psutil.Process] = []
    while time.monotonic() < deadline:
        kids = proc.children(recursive=True)
        if len(kids) >= n_min:
            return kids
        time.sleep(0.1)
    return kids


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_every_child_and_writes_summary(tmp_path, sig):
    mission = write_easy_mission(tmp_path / "mission")
    log_dir = tmp_path / "logs"
    p = subprocess.Popen(swarm_cmd("--swarm", "5", "--mission", str(mission), "--speedup", "5", "--log-dir", str(log_dir),
                                   "--max-iterations", "1000", "--no-rerun"),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        me = psutil.Process(p.pid)
        kids = _wait_children(me, 2, 20.0)  # link emulator + one vehicle host
        assert len(kids) >= 2
        deadline = time.monotonic() + 30.0  # until the rounds run: the MEC logs the vehicles ready
        while time.monotonic() < deadline and not any("ready in GUIDED" in f.read_text()
                                                      for f in log_dir.glob("*/mec.log")):
            time.sleep(0.1)
        time.sleep(1.0)
        p.send_signal(sig)
        out, err = p.communicate(timeout=25)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, err[-1500:]
    assert "Traceback" not in err
    gone, alive = psutil.wait_procs(kids, timeout=5)
    assert not alive, [k.pid for k in alive]
    summaries = list(log_dir.glob("*/summary.json"))
    assert len(summaries) == 1
    s = json.loads(summaries[0].read_text())
    assert s["status"] == "interrupted" and s["iterations"] >= 1 and "processes" in s
    assert "interrupted" in out
