"""``serve`` killed with ``kill -9`` and continued with ``--resume RUN_DIR`` (docs/faults.md, "The MEC crashes").

A real ``serve`` guides a standard vehicle (an in-process VehicleHost over UDP) for a few PSO
iterations, each one committed to ``journal.sqlite``. After ``kill -9`` the same command with
``--resume`` re-admits the vehicle by its HEARTBEAT, gives its agent the journaled brain and
guides it on: its iteration count continues from the journal's, the tlog continues from the
committed bytes, and a finished run folder cannot be resumed (exit 2, one line).
"""

from __future__ import annotations

import json
import signal
import sqlite3
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from missions import builtin_mission, load_mission
from uav_firmware_sim.host import VehicleHost
from udp_helpers import free_udp_port, serve_cmd, stop, wait_bound


def _committed(run_dir: Path) -> tuple[int, dict]:
    try:
        db = sqlite3.connect(f"file:{run_dir / 'journal.sqlite'}?mode=ro", uri=True)
        row = db.execute("SELECT snapshot FROM state").fetchone()
        db.close()
    except sqlite3.Error:
        return -1, {}
    if row is None:
        return -1, {}
    snap = json.loads(row[0])
    return snap["round"], snap


def _wait(pred, timeout_s: float, what: str):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.mark.slow
def test_serve_killed_and_resumed_guides_on_from_the_journal(tmp_path):
    port = free_udp_port()
    cmd = serve_cmd("--listen", f"udpin:127.0.0.1:{port}", "--mission", str(builtin_mission("paper_plant")),
                    "--mode", "rw1", "--no-rerun", "--log-dir", str(tmp_path), "--run-id", "served")
    run_dir = tmp_path / "served"
    mission = load_mission(builtin_mission("paper_plant"))
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    host = None
    try:
        assert wait_bound(port, proc), proc.stderr.read() if proc.poll() is not None else "not listening"
        host = VehicleHost(mission, 1, sysid_base=41, connect=f"udpout:127.0.0.1:{port}", speedup=10.0, seed=5,
                           start_positions_m=np.array([[300.5, 330.5]]))
        host.start_thread()
        _wait(lambda: _committed(run_dir)[0] >= 3, 60, "3 committed iterations")
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        k, snap = _committed(run_dir)
        print(f"serve killed after {k} committed iterations")
        assert snap["agents"]["41"]["round"] >= 1 and snap["slots"] == {"41": 0}
        proc = subprocess.Popen(cmd + ["--resume", str(run_dir)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        _wait(lambda: _committed(run_dir)[0] >= k + 3, 60, "3 more iterations after the resume")
        out, err = stop(proc, 30)  # SIGTERM: the summary is written
    finally:
        if host is not None:
            host.close()
        if proc.poll() is None:
            stop(proc, 10)
    assert proc.returncode == 0 and "Traceback" not in err, err
    s = json.loads((run_dir / "summary.json").read_text())
    r = s["resumes"][0]
    print(f"resume: gap {r['gap_wall_s']} s, restored {r['restored']}, re-engaged {r['reengaged']}, "
          f"iterations now {s['reports']}")
    assert r["last_committed_iteration"] == k and r["restored"]["iterations"] == k and r["restored"]["agents"] == [41]
    assert [e["sysid"] for e in r["reengaged"]] == [41]
    assert s["reports"] >= k + 3 and s["external_vehicles"]["41"]["iterations"] > snap["agents"]["41"]["round"]
    assert "vehicle 41 (external) readmitted" in (run_dir / "mec.log").read_text()
    assert (run_dir / "tlog" / "41.tlog").stat().st_size > snap["tlog_bytes"]["41.tlog"]
    again = subprocess.run(cmd + ["--resume", str(run_dir)], capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "nothing to resume" in again.stderr and len(again.stderr.splitlines()) == 1
