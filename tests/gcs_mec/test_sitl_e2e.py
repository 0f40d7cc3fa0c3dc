"""The whole SITL stack as real processes: MEC + link emulator + vehicle hosts over UDP/Zenoh.

One dt1 run of 10 vehicles on a small mission (the mission's PER map and latency model),
then its records are read back with their own readers: Rerun's RrdReader for run.rrd,
pymavlink's mavutil for the .tlog files, the WPL parser for the detours.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gcs_mec.recording.rerun_log import entity_paths
from gcs_mec.recording.wpl import read_wpl
from ci_helpers import skip_unless_ci
from sitl_helpers import run_swarm, swarm_cmd, write_easy_mission

SUMMARY_FIELDS = ("mode", "n_agents", "seed", "converged", "iterations", "conv_fraction", "moves", "ul_tx", "dl_tx",
                  "ul_ok", "dl_ok", "detours", "leak_estimate", "leak_error_m", "rrd", "wall_s", "msgs_by_type")


@pytest.fixture(scope="module")
def dt1_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sitl_e2e")
    mission = write_easy_mission(tmp / "mission")
    p, summary = run_swarm(tmp, "--swarm", "10", "--mode", "dt1", "--mission", str(mission), "--seed", "3",
                           "--speedup", "10", "--max-iterations", "150")
    assert p.returncode == 0, p.stderr[-2000:]
    run_dir = Path(summary["rrd"]).parent
    return p, summary, run_dir


def test_run_converges_and_summary_is_complete(dt1_run):
    p, s, run_dir = dt1_run
    for k in SUMMARY_FIELDS:
        assert k in s, k
    assert s["converged"] is True and s["conv_fraction"] >= 0.9
    assert 1 <= s["iterations"] <= 150
    assert s["n_agents"] == 10 and s["mode"] == "dt1"
    # every round each non-located agent uploads once; DL only to agents whose UL arrived
    assert 0 < s["ul_ok"] <= s["ul_tx"] <= 10 * s["iterations"]
    assert s["dl_tx"] <= s["ul_ok"] + s["msgs_by_type"].get("late_SWARM_STATE", 0)
    assert s["moves"] > 0 and s["truth_vehicles"] == 10
    assert s["leak_error_m"] < 10.0
    # the two streams a swarm vehicle keeps (1 Hz wall each), as the MEC heard them over the rounds
    hz, wall = s["telemetry_rx_hz"], s["rounds_wall_s"]
    # (1 Hz, less the PER; a loaded machine sends them late, so only a loose floor; the rounds
    # last a few s, so a frame each side of the window is up to 2 / wall Hz more)
    edge_hz = 2.0 / wall
    assert 0.2 <= hz["GLOBAL_POSITION_INT"] <= 1.0 + edge_hz and 0.2 <= hz["HEARTBEAT"] <= 2.5 + edge_hz, (hz, wall)
    assert json.loads((run_dir / "summary.json").read_text())["run_id"] == s["run_id"]
    assert "round" in p.stderr and "converged" in p.stdout  # status line and printed summary


def test_rrd_holds_the_expected_entities(dt1_run):
    _, s, run_dir = dt1_run
    ents = entity_paths(run_dir / "run.rrd")
    for e in ("/world/map", "/world/per", "/world/leak", "/world/vehicles", "/world/trails", "/world/gbest",
              "/link/packets", "/counters/ul_tx", "/counters/dl_ok", "/counters/conv_share", "/mec/events"):
        assert e in ents, (e, sorted(ents))
    if s["detours_planned"]:
        assert any(e.startswith("/world/detours/") for e in ents)


def test_tlogs_parse_with_pymavlink_and_hold_swarm_frames(dt1_run):
    from pymavlink import mavutil

    from uav_firmware_sim.dialect import dialect_name, mavlink_module

    mavlink_module()
    _, s, run_dir = dt1_run
    tlogs = sorted((run_dir / "tlog").glob("*.tlog"))
    assert len(tlogs) == 10
    per_file = []
    for tlog in tlogs:
        conn = mavutil.mavlink_connection(str(tlog), dialect=dialect_name())
        names = {}
        while (msg := conn.recv_match()) is not None:
            names[msg.get_type()] = names.get(msg.get_type(), 0) + 1
        conn.close()
        per_file.append(names)
    assert all(n.get("SYSTEM_TIME", 0) >= 1 and n.get("HEARTBEAT", 0) >= 1 for n in per_file)  # ticks to everyone
    # agents that spawn within the radius never upload (located); the others do and get DL
    assert sum(n.get("SWARM_STATE", 0) >= 1 and n.get("SWARM_GBEST", 0) >= 1 for n in per_file) >= 5


def test_tlogs_read_clean_with_mavlogdump_default_dialect(dt1_run):
    """mavlogdump.py (ardupilotmega, like MAVProxy and MAVExplorer) finds no BAD_DATA: our ids clash with nothing."""
    import shutil
    import subprocess

    _, _, run_dir = dt1_run
    tool = shutil.which("mavlogdump.py")
    if tool is None:
        pytest.skip("mavlogdump.py (pymavlink) not on PATH")
    joined = run_dir / "all_vehicles.tlog"  # a .tlog is timestamped frames back to back: one file, one tool run
    joined.write_bytes(b"".join(f.read_bytes() for f in sorted((run_dir / "tlog").glob("*.tlog"))))
    out = subprocess.run([sys.executable, tool, "--show-types", str(joined)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr[-500:]
    types = set(out.stdout.split())
    assert "BAD_DATA" not in types, sorted(types)
    assert {"HEARTBEAT", "UNKNOWN_64200", "UNKNOWN_64201"} <= types, sorted(types)  # SWARM_STATE / _GBEST


def test_detours_are_wpl_files(dt1_run):
    _, s, run_dir = dt1_run
    files = sorted((run_dir / "detours").glob("*.waypoints"))
    assert len(files) == s["detours_planned"]
    for f in files[:3]:
        rows = read_wpl(f)
        assert rows[0][0] == 0 and len(rows) >= 2
        assert all(r[1] == 3 and r[2] == 16 for r in rows[1:])  # GLOBAL_RELATIVE_ALT, NAV_WAYPOINT


def test_p2p_run_exchanges_peer_frames(tmp_path):
    mission = write_easy_mission(tmp_path / "mission")
    p, s = run_swarm(tmp_path, "--swarm", "4", "--mode", "p2p", "--mission", str(mission), "--seed", "1",
                     "--speedup", "20", "--max-iterations", "12", "--per", "0", "--no-latency", "--no-rerun",
                     "--threshold", "1")
    assert p.returncode == 0, p.stderr[-2000:]
    # --threshold 1: the rounds go on to --max-iterations unless every agent converged
    assert s["threshold"] == 1.0 and (s["iterations"] == 12 or s["conv_fraction"] == 1.0), s["conv_fraction"]
    # n(n-1) peer frames per round (p2p: every agent, located ones too), all delivered at PER 0
    assert s["ul_tx"] == s["dl_tx"] == s["ul_ok"]
    assert 0.8 * 12 * s["iterations"] <= s["ul_tx"] <= 12 * s["iterations"]
    assert s["msgs_by_type"].get("SWARM_GBEST", 0) == 0


def test_emulator_rt_priority_reaches_the_emulator(tmp_path):
    if os.geteuid() != 0:
        skip_unless_ci("real-time scheduling needs root here (CI runs as root)")
    mission = write_easy_mission(tmp_path / "mission")
    p, s = run_swarm(tmp_path, "--swarm", "3", "--mission", str(mission), "--lockstep", "--max-iterations", "3",
                     "--per", "0", "--no-latency", "--no-rerun", "--emulator-rt-priority", "2")
    assert p.returncode == 0, p.stderr[-2000:]
    assert s["emulator_rt_priority"] == 2 and s["iterations"] >= 1
    emu_log = (Path(s["link_stats_file"]).parent / "proc" / "link_emulator.log").read_text()
    assert "real-time priority 2" in emu_log, emu_log[-1000:]


def test_emulator_rt_priority_refused_up_front_is_one_line_exit_2(tmp_path):
    if os.geteuid() != 0:
        skip_unless_ci("dropping CAP_SYS_NICE with setpriv needs root")
    import resource

    cmd = ["setpriv", "--inh-caps=-sys_nice", "--bounding-set=-sys_nice", "--",
           *swarm_cmd("--swarm", "2", "--log-dir", str(tmp_path / "logs"), "--emulator-rt-priority", "1")]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=60,
                       preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0)))
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "Traceback" not in p.stderr, p.stderr
    assert "--emulator-rt-priority 1: real-time scheduling refused" in p.stderr
    assert not (tmp_path / "logs").exists()  # refused before any run folder or child


def test_bad_input_is_one_line_exit_2(tmp_path):
    p, _ = run_swarm(tmp_path, "--swarm", "0")
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "Traceback" not in p.stderr
    p, _ = run_swarm(tmp_path, "--swarm", "3", "--mission", str(tmp_path / "missing.toml"))
    assert p.returncode == 2 and "Traceback" not in p.stderr and "not found" in p.stderr


@pytest.mark.parametrize("args", [["--listen", "tcp:127.0.0.1:5760"], ["--listen", "udpin:127.0.0.1:notaport"],
                                  ["--require-signing"], ["--signing-key-file", "/nonexistent/key"],
                                  ["--profile", "literal"], ["--threshold", "0"], ["--threshold", "1.5"],
                                  ["--emulator-rt-priority", "100"]])
def test_bad_listen_and_signing_flags_are_one_line_exit_2(tmp_path, monkeypatch, args):
    monkeypatch.delenv("SWARM_SIGNING_KEY", raising=False)
    p, _ = run_swarm(tmp_path, "--swarm", "2", *args)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "Traceback" not in p.stderr, p.stderr
