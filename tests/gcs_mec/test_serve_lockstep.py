"""``python -m gcs_mec serve --lockstep``: the swarm MEC alone, the link emulator and a vehicle host
started on their own and found only through the UDP addresses and Zenoh endpoints on their
command lines (as on split hosts, docs/distributed.md), equal to the batch row.

Three processes on loopback (real UDP, MAVLink and Zenoh): the MEC first (``udpin:127.0.0.1:0``
and ``tcp/127.0.0.1:0``: ports from the OS, read back from its ``--ports-json``), then the
emulator (``--mec`` the MEC's UDP port, connecting to the MEC's Zenoh listener, listening for
the vehicles), then one ``uav_firmware_sim --brain --lockstep`` host with the 5 vehicles. Before
the vehicles start, two standard autopilots knock (ArduPilot HEARTBEATs, one with a swarm
vehicle's sysid): both are refused and counted. Mission, roadmap and round cap as in
``test_sitl_lockstep.py``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil

from gcs_mec.__main__ import main as gcs_main
from gcs_mec.batch.engine import run_batch
from gcs_mec.mec.registry import SWARM
from gcs_mec.mec.standalone import MAV_AUTOPILOT_PX4, SwarmOnlyAdmission
from missions import load_mission
from sitl_helpers import stop_tree, until, write_easy_mission
from uav_firmware_sim.brain.modes import get_mode

KEYS = ("iterations", "moves", "ul_tx", "dl_tx", "ul_ok", "dl_ok", "detours", "conv_fraction")
N, SEED, RUN, PER, MODE = 5, 7, 2, 0.3, "dt1"
ROADMAP_VERTICES, MAX_ITERATIONS = 400, 80  # as test_sitl_lockstep.py
RUN_ID = "split_lockstep"


def _start(argv: list[str], log: Path, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", *argv], stdout=open(log, "wb"), stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, env=dict(os.environ, PYTHONUNBUFFERED="1", **(env or {})))


def _ports(path: Path, proc: subprocess.Popen, log: Path) -> dict:
    """The ports file ``proc`` writes once bound (written atomically); fails at once if it died."""
    def ready():
        assert proc.poll() is None, f"{proc.args[2]} exited {proc.returncode}: {log.read_text()[-1500:]}"
        return path.is_file()

    until(ready, 60.0, f"{path.name}")
    return json.loads(path.read_text())


def _knock(udp_port: int, sysid: int) -> None:
    """One ArduPilot HEARTBEAT from ``sysid`` to the MEC (a standard autopilot that found it)."""
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{udp_port}", source_system=sysid)
    conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)
    conn.close()


def _commands(tmp: Path, mission: Path, mec: dict, em: dict | None) -> list[list[str]]:
    """The MEC's, the emulator's (once the MEC's ports are known) and the vehicle host's command lines."""
    serve = ["gcs_mec", "serve", "--lockstep", "--vehicles", str(N), "--mission", str(mission), "--mode", MODE,
             "--listen", "udpin:127.0.0.1:0", "--zenoh-listen", "tcp/127.0.0.1:0", "--ports-json", str(tmp / "mec.json"),
             "--run-id", RUN_ID, "--seed", str(SEED), "--run", str(RUN), "--per", str(PER), "--no-latency",
             "--no-rerun", "--no-report", "--log-dir", str(tmp / "logs")]
    if not mec:
        return [serve]
    emulator = ["link_emulator", "--mission", str(mission), "--run-id", RUN_ID, "--vehicles", str(N),
                "--vehicle-port-base", "0", "--ports-json", str(tmp / "em.json"), "--mec", f"127.0.0.1:{mec['udp']}",
                "--zenoh-listen", "tcp/127.0.0.1:0", "--zenoh-connect", mec["zenoh"][0], "--seed", str(SEED),
                "--run", str(RUN), "--per", str(PER), "--no-latency", "--speedup", "1000", "--rate-limit-hz", "0",
                "--reliable-control", "--packet-batch-ms", "2", "--stats-json", str(tmp / "link_stats.json")]
    if not em:
        return [serve, emulator]
    ports = [em[str(s)] for s in range(1, N + 1)]
    em_zenoh = next(x for x in em["zenoh"] if "127.0.0.1" in x)
    vehicles = ["uav_firmware_sim", "--mission", str(mission), "--count", str(N), "--connect",
                f"udpout:127.0.0.1:{ports[0]}", "--connect-ports", ",".join(map(str, ports)), "--speedup", "10",
                "--seed", str(SEED), "--spawn-key", f"{get_mode(MODE).index},{N},0,{RUN}", "--no-leak-broadcast",
                "--run-id", RUN_ID, "--zenoh-connect", em_zenoh, "--zenoh-connect", mec["zenoh"][0],
                "--tick-hz", "200", "--truth-hz", "10", "--brain", "--brain-mode", MODE, "--swarm-agents", str(N),
                "--lockstep"]
    return [serve, emulator, vehicles]


@pytest.mark.slow
def test_serve_lockstep_with_a_separate_emulator_and_vehicle_host_equals_the_batch_row(tmp_path):
    mission = write_easy_mission(tmp_path / "mission", ROADMAP_VERTICES, MAX_ITERATIONS)
    procs: list[subprocess.Popen] = []
    try:
        procs.append(_start(_commands(tmp_path, mission, {}, None)[0], tmp_path / "mec.log"))
        mec = _ports(tmp_path / "mec.json", procs[0], tmp_path / "mec.log")
        procs.append(_start(_commands(tmp_path, mission, mec, None)[1], tmp_path / "em.log"))
        em = _ports(tmp_path / "em.json", procs[1], tmp_path / "em.log")
        _knock(mec["udp"], 42)  # not one of the swarm's sysids
        _knock(mec["udp"], 3)  # a swarm sysid, but not a swarm-dialect vehicle (queued before vehicle 3 exists)
        procs.append(_start(_commands(tmp_path, mission, mec, em)[2], tmp_path / "vehicles.log", {}))
        assert procs[0].wait(timeout=150) == 0, (tmp_path / "mec.log").read_text()[-2000:]
    finally:
        for p in procs:
            stop_tree(p)
    s = json.loads((tmp_path / "logs" / RUN_ID / "summary.json").read_text())
    row = run_batch(load_mission(mission), MODE, N, 0, [RUN], seed=SEED, per=PER)[0]
    assert s["lockstep"] and s["status"] == "completed" and s["kind"] == "serve_lockstep"
    diff = {k: (row[k], s[k]) for k in KEYS if row[k] != s[k]}
    assert not diff, f"serve --lockstep {MODE} PER {PER}: (batch, SITL) {diff}"
    assert row["ul_ok"] < row["ul_tx"] and s["dropped"] > 0  # losses happened
    assert s["link_config"]["emulator"]["seed"] == SEED and s["link_config"]["mismatch"] == {}
    adm = s["admission"]
    assert adm["refused_systems"] == {"3": "refused", "42": "refused"} and adm["dropped_frames"]["refused"] == 2
    assert "autopilot 3" in adm["refused_reasons"]["3"] and "not one of" in adm["refused_reasons"]["42"]
    assert sorted(s["vehicles"]) == [str(i) for i in range(1, N + 1)]
    assert all(v["kind"] == SWARM for v in s["vehicles"].values())


def test_swarm_only_admission():
    class Hb:
        def __init__(self, autopilot):
            self.autopilot = autopilot

    admit = SwarmOnlyAdmission(range(1, 4))
    assert admit(2, Hb(MAV_AUTOPILOT_PX4)) == SWARM
    assert admit(2, Hb(mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)) is None
    assert admit(9, Hb(MAV_AUTOPILOT_PX4)) is None
    assert set(admit.reasons) == {2, 9} and "sysids 1..3" in admit.reasons[9]


@pytest.mark.parametrize("flags, message", [
    (["--lockstep"], "--lockstep needs --vehicles N"),
    (["--lockstep", "--vehicles", "5"], "--lockstep needs --run-id R"),
    (["--lockstep", "--vehicles", "5", "--run-id", "r"], "--lockstep needs --zenoh-connect EP or --zenoh-listen EP"),
    (["--lockstep", "--vehicles", "5", "--listen", "udpin:nohost"], "--listen: bad UDP address"),
    (["--vehicles", "5"], "--vehicles needs --lockstep"),
    (["--max-iterations", "9"], "--max-iterations needs --lockstep"),
    (["--lockstep", "--vehicles", "5", "--run-id", "r", "--zenoh-listen", "tcp/127.0.0.1:0", "--gcs-out", "udp:127.0.0.1:14551"],
     "--gcs-out is for standard autopilots"),
    (["--lockstep", "--vehicles", "5", "--mode", "p2p"], "invalid choice: 'p2p'"),
])
def test_bad_combinations_are_one_line_usage_errors(tmp_path, capsys, flags, message):
    mission = write_easy_mission(tmp_path, ROADMAP_VERTICES, MAX_ITERATIONS)
    try:
        code = gcs_main(["serve", "--mission", str(mission), "--log-dir", str(tmp_path / "logs"), *flags])
    except SystemExit as exc:  # argparse's own errors (one line too: missions.cli.OneLineParser)
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and message in err and err.count("\n") == 1, err
    assert not (tmp_path / "logs").exists()  # nothing started
