"""Admission against a real ``python -m gcs_mec serve`` over UDP (docs/drop-in.md, "Admission").

One signed MEC with ``--max-vehicles 2``: frames from systems that never sent a HEARTBEAT are
counted and dropped; two signed heartbeats admit two vehicles (the MEC then talks to them);
a third is refused with a counted reason and never served; an unsigned heartbeat admits nobody.
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path

from missions import builtin_mission
from udp_helpers import MAV, Peer, free_udp_port, serve_cmd, stop, wait_bound
from uav_firmware_sim import signing as sg
from uav_firmware_sim.dialect import MEC_SYSID

PASSPHRASE = "admission test passphrase"
KEY = sg.key_from_passphrase(PASSPHRASE)


def _until(pred, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return False


def test_heartbeat_admits_cap_refuses_unsigned_admits_nobody(tmp_path):
    key_file = tmp_path / "k"
    key_file.write_text(PASSPHRASE)
    key_file.chmod(0o600)
    port = free_udp_port()
    env = {k: v for k, v in os.environ.items() if k != sg.KEY_ENV}
    proc = subprocess.Popen(serve_cmd("--listen", f"udpin:127.0.0.1:{port}", "--mission", str(builtin_mission("paper_plant")),
                                      "--mode", "rw1", "--no-takeoff", "--max-vehicles", "2", "--require-signing",
                                      "--signing-key-file", str(key_file), "--log-dir", str(tmp_path), "--run-id", "adm"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    dest = ("127.0.0.1", port)
    silent = [Peer(s, dest, KEY) for s in range(10, 15)]  # signed, but never a HEARTBEAT
    admitted = [Peer(21, dest, KEY), Peer(22, dest, KEY)]
    extra = Peer(23, dest, KEY)
    unsigned = Peer(30, dest, None)
    peers = [*silent, *admitted, extra, unsigned]
    try:
        assert wait_bound(port, proc), proc.stderr.read() if proc.poll() is not None else "not listening"
        for p in silent:
            for _ in range(4):
                p.send(MAV.MAVLink_global_position_int_message(0, 494269710, 77571420, 290000, 10000, 0, 0, 0, 0))
        for p in admitted:
            p.heartbeat()
        assert _until(lambda: all(any(m.get_srcSystem() == MEC_SYSID for m in p.poll()) for p in admitted), 10.0), \
            "the admitted vehicles never heard the MEC"
        for _ in range(3):  # the cap is full: these are refused, however often they knock
            extra.heartbeat()
            unsigned.heartbeat()
            time.sleep(0.4)  # knocks spread over a heartbeat period (pacing)
        for p in admitted:
            p.heartbeat()
        time.sleep(1.2)  # kept, a negative window: > one MEC heartbeat period, a refused system would have had one
        assert not extra.poll() and not unsigned.poll() and not any(p.poll() for p in silent)
        out, err = stop(proc)
    finally:
        for p in peers:
            p.close()
        if proc.poll() is None:
            stop(proc)
    assert proc.returncode == 0, err
    summary = json.loads((Path(tmp_path) / "adm" / "summary.json").read_text())
    adm = summary["admission"]
    assert sorted(summary["vehicles"]) == ["21", "22"] and adm["admitted"] == 2 and adm["max_vehicles"] == 2
    assert adm["dropped_frames"]["no_heartbeat"] == 20
    assert adm["dropped_frames"]["max_vehicles"] == 3 and adm["refused_systems"] == {"23": "max_vehicles"}
    assert summary["signing_gate"]["unsigned"] == 3  # the unsigned heartbeats never reached admission
    assert sorted(summary["external_vehicles"]) == ["21", "22"]
    log_text = (Path(tmp_path) / "adm" / "mec.log").read_text()
    assert "no_heartbeat" in log_text and "max_vehicles" in log_text and "Traceback" not in err
    assert "not admitted 23" in out
