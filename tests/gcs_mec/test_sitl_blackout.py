"""Blackouts in a real ``python -m gcs_mec --swarm`` run (docs/faults.md, "Radio blackout").

Four vehicles, dt1, the small easy mission at speed-up 10. ``--blackout 0:60`` cuts every link
(PER 1) for the first 60 sim seconds (6 s wall: the vehicles boot through it). At round 3 the
test asks, on the Zenoh fault interface (``swarm/<run>/link/fault``), for PER 1 for everyone
for 30 sim seconds and, right after that, for one vehicle's link only for 10 sim seconds. Nothing may crash, the run must converge, the emulator's stats
and the summary must list both outages with what they dropped, and every affected vehicle's
frames must reach the MEC again after each outage (the recovery time is printed).
"""

from __future__ import annotations

import json
import os
import pty
import subprocess
import time
from pathlib import Path

import pytest
import zenoh

from sitl_helpers import child_cmdline, stop_tree, swarm_cmd, write_easy_mission
from sitl_helpers import StatusReader, until as _until
from gcs_mec.swarm.orchestrator import read_ports_file
from uav_firmware_sim.dialect import dialect_name

N, VICTIM = 4, 2


def _rx_times(tlog: Path) -> list[float]:
    """Wall times at which the MEC received a frame from this vehicle (its tlog's rx frames)."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(tlog), dialect=dialect_name())
    out = []
    while (msg := conn.recv_match()) is not None:
        if msg.get_srcSystem() != 254:  # the tlog holds the MEC's own frames too
            out.append(msg._timestamp)
    conn.close()
    return out


def _publish_fault(endpoint: str, run_id: str, requests: list[dict]) -> None:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(cfg) as session:
        for request in requests:
            session.put(f"swarm/{run_id}/link/fault", json.dumps(request).encode())
        time.sleep(0.3)  # kept: let the puts leave before the session closes (no flush call to wait on)


@pytest.mark.slow
def test_blackout_for_all_then_one_vehicle_nothing_crashes_and_the_run_recovers(tmp_path):
    mission = write_easy_mission(tmp_path / "mission")
    master, slave = pty.openpty()
    proc = subprocess.Popen(swarm_cmd("--swarm", str(N), "--mode", "dt1", "--mission", str(mission), "--seed", "3",
                                      "--speedup", "10", "--max-iterations", "250", "--blackout", "0:60",
                                      "--no-rerun", "--log-dir", str(tmp_path / "logs"), "--json", str(tmp_path / "s.json")),
                            stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL, text=True)
    os.close(slave)
    status = StatusReader(master)
    try:
        cmd = _until(lambda: child_cmdline(proc.pid, "link_emulator", "--zenoh-listen"), 30, "the link emulator")
        run_id = cmd[cmd.index("--run-id") + 1]
        ports = tmp_path / "logs" / run_id / "proc" / "emulator_ports.json"  # its Zenoh port is the OS's
        endpoint = _until(lambda: ports.is_file() and read_ports_file(ports)[1][:1], 30, "the emulator's ports")[0]
        _until(lambda: status.round >= 3, 60, "round 3")
        fault_round = status.round
        _publish_fault(endpoint, run_id, [{"per": 1.0, "duration_s": 30, "sysids": "all"},
                                          {"per": 1.0, "duration_s": 10, "sysids": [VICTIM], "start_in_s": 30}])
        print(f"faults requested at round {fault_round}")
        proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            stop_tree(proc)
        status.thread.join(timeout=5)
        os.close(master)
    assert proc.returncode == 0, status.text[-2000:]
    assert "Traceback" not in status.text
    s = json.loads((tmp_path / "s.json").read_text())
    link = json.loads(Path(s["link_stats_file"]).read_text())
    outages = s["link_faults"]["outages"]
    print(json.dumps(outages), "converged", s["converged"], "iterations", s["iterations"], s["conv_fraction"])
    assert [o["source"] for o in outages] == ["schedule", "link/fault", "link/fault"]
    assert [o["sysids"] for o in outages] == ["all", "all", [VICTIM]]
    assert all(o["dropped"] > 0 for o in outages) and s["link_faults"]["fault_requests"] == 2
    assert link["events"].get("decide_errors", 0) == 0 and link["events"].get("discarded_at_stop", 0) < 50
    assert s["converged"] is True and s["conv_fraction"] >= 0.75
    run_dir = Path(s["link_stats_file"]).parent
    for outage, victims in ((outages[1], range(1, N + 1)), (outages[2], [VICTIM])):
        for v in victims:
            rx = _rx_times(run_dir / "tlog" / f"{v}.tlog")
            # the MEC stamps a frame when it polls it: allow for a busy MEC at the start
            during = [t - outage["start_t_s"] for t in rx if outage["start_t_s"] + 0.3 < t < outage["end_t_s"]]
            after = [t for t in rx if t >= outage["end_t_s"]]
            assert not during, (v, during, outage)  # nothing got through the outage
            ran_on = any(t >= outage["end_t_s"] + 0.5 for u in range(1, N + 1) if u != v
                         for t in _rx_times(run_dir / "tlog" / f"{u}.tlog"))
            assert after or not ran_on, (v, outage)  # the link came back (when the run outlived the outage)
            if after:
                print(f"{outage['source']}: vehicle {v} heard again {after[0] - outage['end_t_s']:.3f} s after the end")
