"""SIGINT / SIGTERM to ``python -m gcs_mec --swarm 5``: no child survives, summary.json is written."""

from __future__ import annotations

import json
import os
import pty
import signal
import subprocess

import psutil
import pytest

from sitl_helpers import StatusReader, swarm_cmd, until, write_easy_mission


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_every_child_and_writes_summary(tmp_path, sig):
    mission = write_easy_mission(tmp_path / "mission", roadmap_vertices=400)  # no detours needed: a quick roadmap
    log_dir = tmp_path / "logs"
    master, slave = pty.openpty()  # the MEC redraws its status line (the round) on a terminal
    p = subprocess.Popen(swarm_cmd("--swarm", "5", "--mission", str(mission), "--speedup", "5", "--log-dir", str(log_dir),
                                   "--max-iterations", "1000", "--no-rerun"),
                         stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL, text=True)
    os.close(slave)
    status = StatusReader(master)
    try:
        me = psutil.Process(p.pid)
        kids = until(lambda: (k := me.children(recursive=True)) and len(k) >= 2 and k, 60.0,
                     "the link emulator and a vehicle host")
        until(lambda: status.round >= 2, 60.0, "round 2")  # rounds have been scored: the signal lands mid-run
        p.send_signal(sig)
        out, _ = p.communicate(timeout=25)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        status.thread.join(timeout=5)
        os.close(master)
    err = status.text
    assert p.returncode == 130, err[-1500:]
    assert "Traceback" not in err
    gone, alive = psutil.wait_procs(kids, timeout=5)
    assert not alive, [k.pid for k in alive]
    summaries = list(log_dir.glob("*/summary.json"))
    assert len(summaries) == 1
    s = json.loads(summaries[0].read_text())
    assert s["status"] == "interrupted" and s["iterations"] >= 1 and "processes" in s
    assert "interrupted" in out
