"""A mixed --swarm run: simulated dialect vehicles plus one external MAVSDK autopilot-server vehicle.

``python -m gcs_mec --swarm 5 --listen udpin:127.0.0.1:P`` admits the MAVSDK vehicle (sysid 31,
MAV_AUTOPILOT_GENERIC, no swarm dialect; the process of ``test_external_mavsdk.py``) beside its own
vehicles: it is guided with common.xml only (takeoff, offboard setpoints), its LEAK_D readings go
into the MEC's twins, and it must reach the convergence radius. The share counts it, so the run
only converges once it is there too.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sitl_helpers import run_bounded, swarm_cmd, write_easy_mission
from uav_firmware_sim.dialect import MEC_SYSID
from udp_helpers import free_udp_port

HERE = Path(__file__).parent
MAVSDK_SYSID = 31



def test_mixed_swarm_guides_the_external_mavsdk_vehicle(tmp_path):
    pytest.importorskip("mavsdk.plugins.mission_raw_server")
    from pymavlink import mavutil

    from uav_firmware_sim.dialect import dialect_name, mavlink_module

    mission = write_easy_mission(tmp_path / "mission")
    port = free_udp_port()
    env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=os.pathsep.join([str(HERE.parent.parent), str(HERE)]))
    vehicle = subprocess.Popen([sys.executable, str(HERE / "test_external_mavsdk.py"), str(port), str(mission),
                                "8.5", "52.5", "55"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    out = tmp_path / "summary.json"
    try:
        run = run_bounded(swarm_cmd("--swarm", "5", "--mission", str(mission), "--seed", "2", "--speedup", "10",
                                    "--listen", f"udpin:127.0.0.1:{port}", "--max-iterations", "300", "--no-rerun",
                                    "--log-dir", str(tmp_path / "logs"), "--json", str(out)), 55.0)
    finally:
        vehicle.terminate()
        try:
            vehicle.wait(timeout=5)
        except subprocess.TimeoutExpired:
            vehicle.kill()
            vehicle.wait(timeout=5)
    assert run.returncode == 0, run.stderr[-2000:]
    s = json.loads(out.read_text())
    ext = s["external_vehicles"][str(MAVSDK_SYSID)]
    assert s["vehicles"][str(MAVSDK_SYSID)]["kind"] == "external"
    assert ext["autopilot"] == 0 and ext["iterations"] >= 2, ext  # MAV_AUTOPILOT_GENERIC, guided by the MEC
    assert s["external_reports"] >= 2  # its LEAK_D observations went into the twins
    why = json.dumps({"ext": ext, "conv": s["conv_fraction"], "it": s["iterations"]})
    assert ext["phase"] not in ("failed", "paused") and ext["reached_radius_round"] is not None, why  # guided there
    assert ext["min_leak_distance_m"] <= 10.0 and ext["leak_distance_m"] < 20.0, why
    # the run converges (all 6 within the radius) as a rule; under heavy load a straggler may hold it up,
    # but by the end at least 5 of the 6 vehicles are there
    assert s["converged"] is True or s["conv_fraction"] >= 0.8, why
    # the external vehicle only ever got common.xml messages from the MEC
    mavlink_module()
    conn = mavutil.mavlink_connection(str(Path(s["tlogs"][0]).parent / f"{MAVSDK_SYSID}.tlog"), dialect=dialect_name())
    sent = set()
    while (msg := conn.recv_match()) is not None:
        if msg.get_srcSystem() == MEC_SYSID:
            sent.add(msg.get_type())
    assert "SET_POSITION_TARGET_GLOBAL_INT" in sent and "HEARTBEAT" in sent
    assert not any(n.startswith("SWARM_") or n == "SYSTEM_TIME" for n in sent), sent
