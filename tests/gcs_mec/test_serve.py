"""``python -m gcs_mec serve`` as a real process: signed vehicles guided, bad frames rejected.

A VehicleHost (standard-only SimVehicle, signed) connects over UDP; a forger and an
unsigned sender hammer the same port; SIGTERM ends the MEC cleanly with logs flushed.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import time
from pathlib import Path

import numpy as np

from missions import builtin_mission, load_mission
from uav_firmware_sim import signing as sg
from uav_firmware_sim.dialect import mavlink_module
from udp_helpers import guided_targets, serve_cmd, served, standard_vehicle

PASSPHRASE = "serve test passphrase, mission paper_plant"
KEY = sg.key_from_passphrase(PASSPHRASE)


def test_serve_requires_a_key_when_signing_is_required(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != sg.KEY_ENV}
    p = subprocess.run(serve_cmd("--mission", str(builtin_mission("paper_plant")), "--require-signing",
                                 "--log-dir", str(tmp_path)), capture_output=True, text=True, timeout=30, env=env)
    assert p.returncode == 2
    assert len(p.stderr.strip().splitlines()) == 1 and "needs a key" in p.stderr


def test_serve_guides_signed_vehicle_rejects_the_rest_and_stops_cleanly(tmp_path):
    key_file = tmp_path / "swarm.key"
    key_file.write_text(PASSPHRASE + "\n")
    key_file.chmod(0o600)
    env = {k: v for k, v in os.environ.items() if k != sg.KEY_ENV}
    mission = load_mission(builtin_mission("paper_plant"))
    with served("--mission", str(builtin_mission("paper_plant")), "--mode", "rw1", "--require-signing",
                "--signing-key-file", str(key_file), "--log-dir", str(tmp_path), "--run-id", "served", env=env) as srv:
        port = srv.port
        with standard_vehicle(mission, port, signing=sg.SigningConfig(KEY, require=True)) as host:
            mav = mavlink_module()
            forger = mav.MAVLink(None, srcSystem=41, srcComponent=1)  # spoofs the real vehicle's id
            forger.signing.secret_key = sg.key_from_passphrase("wrong")
            forger.signing.sign_outgoing = True
            forger.signing.link_id = 1
            forger.signing.timestamp = sg.now_ticks() + 500 * sg.TICKS_PER_S
            plain = mav.MAVLink(None, srcSystem=42, srcComponent=1)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for _ in range(30):  # a small flood of forged and unsigned heartbeats
                    s.sendto(forger.heartbeat_encode(2, 12, 0, 0, 4).pack(forger), ("127.0.0.1", port))
                    s.sendto(plain.heartbeat_encode(2, 12, 0, 0, 4).pack(plain), ("127.0.0.1", port))
                    time.sleep(0.01)  # pacing the flood over ~0.3 s, not a wait before an assertion
            vehicle = host.vehicles[0]
            start_cell = vehicle.cell.copy()
            assert len(guided_targets(vehicle, 6, 25.0)) >= 6  # a few guided PSO iterations (engage sends some too)
            moved = bool(np.any(vehicle.cell != start_cell))
    out, err = srv.out, srv.err
    assert srv.proc.returncode == 0, err
    run_dir = Path(tmp_path) / "served"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "stopped"
    ext = summary["external_vehicles"]
    assert list(ext) == ["41"] and ext["41"]["phase"] == "guiding" and ext["41"]["iterations"] >= 3
    assert moved
    gate = summary["signing_gate"]
    assert gate["bad_signature"] == 30 and gate["unsigned"] == 30 and gate["accepted"] > 20
    assert "42" not in summary["vehicles"]  # never admitted: its frames were never acted on
    assert (run_dir / "tlog" / "41.tlog").stat().st_size > 0
    log_text = (run_dir / "mec.log").read_text()
    assert "rejected frame" in log_text and sg.fingerprint(KEY) in log_text
    assert KEY.hex() not in log_text + out + err and PASSPHRASE not in log_text + out + err
    assert "Traceback" not in err
