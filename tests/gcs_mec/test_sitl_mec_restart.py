"""MEC crash and restart in a real ``python -m gcs_mec --swarm`` run (docs/faults.md, "The MEC crashes").

The MEC is ``kill -9``-ed at a round drawn from the test's seed (printed). Its link emulator
and vehicle hosts must survive and go on alone (dt1: local PSO with the cached gbest, then
the random walk). The same command with ``--resume RUN_DIR`` re-attaches them, restores the
journal's last committed round and continues; the vehicles are re-admitted by HEARTBEAT and
the run converges. Nothing committed is lost: the journal's frames equal the tlogs' frames up
to the last commit, across the crash. Afterwards no process of the run is left.
"""

from __future__ import annotations

import json
import os
import pty
import signal
import sqlite3
import subprocess
import time
from collections import Counter
from pathlib import Path

import numpy as np
import psutil
import pytest

from sitl_helpers import StatusReader, stop_tree, swarm_cmd, until, write_easy_mission
from uav_firmware_sim.dialect import dialect_name

SEED = 20261215
N = 4


def _start(args: list[str]):
    master, slave = pty.openpty()
    proc = subprocess.Popen(swarm_cmd(*args), stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL, text=True)
    os.close(slave)
    return proc, StatusReader(master), master


def _journal(run_dir: Path):
    db = sqlite3.connect(f"file:{run_dir / 'journal.sqlite'}?mode=ro", uri=True)
    try:
        row = db.execute("SELECT round, t_wall_s FROM state").fetchone()
        frames = db.execute("SELECT dir, sysid, msg, round FROM frames").fetchall()
        kids = json.loads(db.execute("SELECT value FROM meta WHERE key = 'children'").fetchone()[0])
    finally:
        db.close()
    return row, frames, kids


def _tlog_frames(run_dir: Path, t_max_s: float) -> Counter:
    """(dir, sysid, msg, round) of the SWARM_STATE received / SWARM_GBEST sent in the tlogs, up to t_max_s."""
    from pymavlink import mavutil

    out: Counter = Counter()
    for path in sorted((run_dir / "tlog").glob("*.tlog")):
        sysid = int(path.stem)
        conn = mavutil.mavlink_connection(str(path), dialect=dialect_name())
        while (msg := conn.recv_match(type=["SWARM_STATE", "SWARM_GBEST"])) is not None:
            if msg._timestamp <= t_max_s + 1e-6:
                rx = msg.get_type() == "SWARM_STATE"
                out[("rx" if rx else "tx", sysid, msg.get_type(), int(msg.round))] += 1
        conn.close()
    return out


def _alive(kids: dict) -> list[int]:
    out = []
    for _, pid, created in kids["procs"]:
        try:
            p = psutil.Process(pid)
            if abs(p.create_time() - created) < 0.01 and p.status() != psutil.STATUS_ZOMBIE:
                out.append(pid)
        except psutil.Error:
            pass
    return out


@pytest.mark.slow
def test_mec_killed_and_resumed_keeps_what_was_committed_and_converges(tmp_path):
    kill_round = int(np.random.default_rng(SEED).integers(8, 20))
    print(f"seed {SEED}: kill -9 the MEC at round {kill_round}")
    mission = write_easy_mission(tmp_path / "mission")
    log_dir = tmp_path / "logs"
    args = ["--swarm", str(N), "--vehicles-per-host", "4", "--mode", "dt1", "--mission", str(mission), "--seed", "11",
            "--speedup", "10", "--max-iterations", "800", "--no-rerun", "--log-dir", str(log_dir)]
    proc, status, master = _start(args)
    kids = None
    try:
        until(lambda: status.round >= kill_round, 120, f"round {kill_round}")
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        killed_at = status.round
        run_dir = next(log_dir.iterdir())
        (k_commit, t_commit), frames_1, kids = _journal(run_dir)
        print(f"killed at round {killed_at}; last committed round {k_commit}")
        assert killed_at - 1 <= k_commit <= killed_at + 1
        time.sleep(2.0)  # kept, the outage under test: the vehicles run >= 20 rounds alone (speed-up 10)
        assert len(_alive(kids)) == len(kids["procs"]) == 2, "the emulator and the hosts must survive the MEC"
        os.close(master)
        proc, status, master = _start(args + ["--resume", str(run_dir), "--json", str(tmp_path / "s.json")])
        proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            stop_tree(proc)
        os.close(master)
        if kids is not None:
            for pid in _alive(kids):  # never leave the run's children behind, even on failure
                os.kill(pid, signal.SIGKILL)
    assert proc.returncode == 0, status.text[-2000:]
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["status"] == "completed" and s["converged"] and "Traceback" not in status.text
    r = s["resumes"][0]
    print(f"resume: committed round {r['last_committed_round']}, resumed at {r['resumed_at_round']}, "
          f"{r['rounds_missed']} rounds missed, gap {r['gap_wall_s']} s; restored {r['restored']}; "
          f"readmitted {[(e['sysid'], e['after_s']) for e in r['readmitted']]}; converged in {s['iterations']}")
    assert r["last_committed_round"] == k_commit and r["rounds_missed"] >= 20 and r["gap_wall_s"] >= 2.0
    assert r["restored"]["ul_ok"] > 0 and r["restored"]["gbest_cell"] is not None
    assert s["ul_ok"] >= r["restored"]["ul_ok"]  # the totals went on from the journal's
    assert sorted(e["sysid"] for e in r["readmitted"]) == list(range(1, N + 1))  # re-admitted, not restarted
    rounds = [json.loads(line)["round"] for line in (run_dir / "rounds.jsonl").read_text().splitlines()]
    assert k_commit in rounds and not [k for k in rounds if k_commit < k < r["resumed_at_round"]]
    # nothing committed is lost: the journal's frames are the tlogs' frames up to the last commit
    (k_end, t_end), frames, _ = _journal(run_dir)
    assert Counter(frames_1) <= Counter(frames)
    assert Counter((d, s_, m, k) for d, s_, m, k in frames) == _tlog_frames(run_dir, t_end)
    assert any(k <= k_commit for _, _, m, k in frames if m == "SWARM_STATE")
    # dt1 vehicles went on alone while the MEC was dead, and none is left running now
    host_logs = " ".join(p.read_text() for p in (run_dir / "proc").glob("vehicles_*.log"))
    assert "swarm_lost_ticks" in host_logs and "swarm_outage_holds" not in host_logs
    until(lambda: not _alive(kids), 10, "the run's children to exit")
