"""Blackouts in a real ``python -m gcs_mec --swarm`` run (docs/faults.md, "Radio blackout").

Eight vehicles, dt1, at speed-up 10 on the easy mission's 60 m x 60 m without its wall (below).
``--blackout 0:60`` cuts every link (PER 1) for the first 60 sim seconds (6 s wall: the vehicles
boot through it, or, on a loaded machine, after it). At round 3 the test asks, on the Zenoh fault interface
(``swarm/<run>/link/fault``), for PER 1 for everyone for 30 sim seconds and, from its end on (the
two overlap by 0.1 sim s, so that no datagram slips between them), for one vehicle's link only
for 10 sim seconds. Nothing may crash, the run must converge, the emulator's stats and the
summary must list both outages with what they dropped, nothing of a covered vehicle may get
through an outage, and every affected vehicle's frames must reach the MEC again after each
outage (the recovery time is printed).

Why eight vehicles and no wall: a real-time run's course depends on timing (local rounds while
the MEC is not yet heard, rounds the MEC is late for), so each run is a fresh draw of the
algorithm's random course (benchmarks/bench_blackout_tail.py, 600 batch courses from this spawn
with the outage). Behind the easy mission's wall that course has a long tail: with four vehicles
75 of 600 had not converged after 250 iterations, most at share 0.5 (two agents behind the
wall), as in the CI failure this test once had; eight: 42. Without the wall none, but four
vehicles often converge (holding where they located the leak) during the outage itself (59 by
round 33), before the one-vehicle outage; eight: 3 (the checks of an outage the run did not live
to see are skipped).
"""

from __future__ import annotations

import json
import os
import pty
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from mission_helpers import EASY_TOML, write_mission
from sitl_helpers import child_cmdline, stop_tree, swarm_cmd
from sitl_helpers import StatusReader, until as _until
from gcs_mec.swarm.orchestrator import read_ports_file
from uav_firmware_sim.dialect import dialect_name

N, VICTIM = 8, 2


MAX_CHANNEL_LOSS = 3  # frames in a row the channel itself may drop (PER); an outage swallows ~12 per wall second


def _open_mission(folder: Path) -> Path:
    """The easy mission (leak, base station, spawn box) on an open map: no wall, hence no long
    tail of courses that never converge (module docstring); a small roadmap (few detours here)."""
    return write_mission(folder, "easy", EASY_TOML + "[planner]\nroadmap_vertices = 400\n", np.zeros((60, 60), bool))


def _rx_frames(tlog: Path) -> list[tuple[float, int]]:
    """(wall time the MEC received it, MAVLink sequence number) of this vehicle's frames (its tlog's rx frames)."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(tlog), dialect=dialect_name())
    out = []
    while (msg := conn.recv_match()) is not None:
        if msg.get_srcSystem() != 254:  # the tlog holds the MEC's own frames too
            out.append((msg._timestamp, msg.get_seq()))
    conn.close()
    return out


def _sent_during(frames: list[tuple[float, int]], start_s: float, end_s: float) -> list[float]:
    """Times (from the start) of frames stamped inside the outage that were also sent inside it.

    The MEC stamps a frame when it polls it, so a busy MEC stamps frames sent before an outage
    inside it (any fixed allowance fails under enough load). The sender's sequence number tells
    them apart: the frames an outage swallows leave a jump in it, so a frame sent during the
    outage does not follow the last frame heard before the start closely; one sent before does."""
    prev, leaked = None, []
    for t, seq in frames:
        if t < start_s:
            prev = seq
            continue
        if t >= end_s:
            break
        if prev is None or (seq - prev) % 256 > MAX_CHANNEL_LOSS:
            leaked.append(round(t - start_s, 3))
        prev = seq
    return leaked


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
    mission = _open_mission(tmp_path / "mission")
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
                                          {"per": 1.0, "duration_s": 10, "sysids": [VICTIM], "start_in_s": 29.9}])
        print(f"faults requested at round {fault_round}")
        proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            stop_tree(proc)
        status.thread.join(timeout=5)
        os.close(master)
    assert proc.returncode == 0, status.text[-2000:]
    assert "Traceback" not in status.text
    check_run(json.loads((tmp_path / "s.json").read_text()))


def check_run(s: dict) -> None:
    """The test's checks on a finished run's summary.json (``s``), its link stats and tlogs."""
    link = json.loads(Path(s["link_stats_file"]).read_text())
    outages = s["link_faults"]["outages"]
    print(json.dumps(outages), "converged", s["converged"], "iterations", s["iterations"], s["conv_fraction"])
    assert [o["source"] for o in outages] == ["schedule", "link/fault", "link/fault"]
    assert [o["sysids"] for o in outages] == ["all", "all", [VICTIM]]
    assert s["link_faults"]["fault_requests"] == 2
    run_dir = Path(s["link_stats_file"]).parent
    rx = {v: _rx_frames(run_dir / "tlog" / f"{v}.tlog") for v in range(1, N + 1)}

    def outlived(t_s: float, but: int = 0) -> bool:  # the run went on for 0.5 s after t_s (frames of others)
        return any(t >= t_s + 0.5 for u in range(1, N + 1) if u != but for t, _ in rx[u])

    # each requested outage dropped the traffic of its vehicles (if the run was still going when it began)
    assert all(o["dropped"] > 0 or not outlived(o["start_t_s"]) for o in outages[1:]), outages
    # the boot-time outage drops what the vehicles sent into it: their first frames heard have those
    # sequence numbers (a loaded machine may boot them only after it: nothing to drop then)
    sent_into = sum(frames[0][1] for frames in rx.values())
    assert outages[0]["dropped"] <= sent_into and (outages[0]["dropped"] > 0 or sent_into <= MAX_CHANNEL_LOSS * N)
    assert link["events"].get("decide_errors", 0) == 0 and link["events"].get("discarded_at_stop", 0) < 50
    assert s["converged"] is True and s["conv_fraction"] >= 0.75
    for outage, victims in ((outages[1], range(1, N + 1)), (outages[2], [VICTIM])):
        for v in victims:
            assert not _sent_during(rx[v], outage["start_t_s"], outage["end_t_s"]), (v, outage)  # nothing got through
            after = [t for t, _ in rx[v] if t >= outage["end_t_s"]]
            assert after or not outlived(outage["end_t_s"], but=v), (v, outage)  # the link came back (if the run went on)
            if after:
                print(f"{outage['source']}: vehicle {v} heard again {after[0] - outage['end_t_s']:.3f} s after the end")
