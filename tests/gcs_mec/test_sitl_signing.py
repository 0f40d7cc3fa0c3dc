"""A signed --swarm run under attack: the MEC rejects, counts by reason, never acts; the swarm flies on.

``python -m gcs_mec --swarm 4 --require-signing --signing-key-file F``: the MEC's endpoint runs
every frame through ``uav_firmware_sim.signing.FrameGate``, the vehicle hosts get the key in their
environment (never argv) and sign everything, the link emulator forwards the signed frames. An
attacker on loopback then sends to the MEC's port: (a) unsigned frames, (b) frames signed with
another key, (c) replays of a captured legitimate frame, (d) a forged far-future frame (wrong key)
and one correctly signed by a key holder, plus junk. All carry a poisoned SWARM_STATE (distance 0
far from the leak): acted on, it would become the gbest.
"""

from __future__ import annotations

import json
import socket
import subprocess
import time
from pathlib import Path

import psutil

from sitl_helpers import stop_tree, swarm_cmd, write_easy_mission
from uav_firmware_sim import signing as sg
from uav_firmware_sim.dialect import MEC_SYSID, dialect_name, mavlink_module
from udp_helpers import free_udp_port

mav = mavlink_module()
PASSPHRASE = "correct horse battery staple, plant 7"
FAKE = (5.5, 55.5)  # far from the leak (30.5, 32.5)



def _poison(sysid: int, key: bytes | None, ticks: int | None = None) -> bytes:
    """A SWARM_STATE claiming distance 0 at FAKE, unsigned or signed with ``key``."""
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        m.signing.secret_key, m.signing.link_id, m.signing.sign_outgoing = key, 1, True
        m.signing.timestamp = ticks if ticks is not None else sg.now_ticks()
    return mav.MAVLink_swarm_state_message(MEC_SYSID, 1, 0, FAKE[0], FAKE[1], 0.0, FAKE[0], FAKE[1], 0.0, 0).pack(m)


def _captured_frame(tlog_dir: Path, deadline: float) -> tuple[bytes, int]:
    """A legitimate signed SWARM_STATE of any vehicle from the MEC's tlogs (raw bytes, its round).

    Any vehicle: one that spawned within the convergence radius never uploads (it sends the
    located beacon instead)."""
    from pymavlink import mavutil

    while time.monotonic() < deadline:
        for tlog in sorted(tlog_dir.glob("*.tlog")):
            conn = mavutil.mavlink_connection(str(tlog), dialect=dialect_name())
            msg = conn.recv_match(type="SWARM_STATE")
            conn.close()
            if msg is not None:
                return bytes(msg.get_msgbuf()), int(msg.round)
        time.sleep(0.2)
    raise AssertionError("no SWARM_STATE in the tlogs")


def test_signed_swarm_rejects_attacks_and_keeps_flying(tmp_path):
    mission = write_easy_mission(tmp_path / "mission")
    key_file = tmp_path / "swarm.key"
    key_file.write_text(PASSPHRASE + "\n")
    key_file.chmod(0o600)
    key = sg.key_from_passphrase(PASSPHRASE)
    port = free_udp_port()
    log_dir = tmp_path / "logs"
    out = tmp_path / "summary.json"
    proc = subprocess.Popen(swarm_cmd("--swarm", "4", "--mission", str(mission), "--seed", "1", "--speedup", "10",
                                      "--require-signing", "--signing-key-file", str(key_file),
                                      "--listen", f"udpin:127.0.0.1:{port}", "--max-iterations", "400", "--no-rerun",
                                      "--log-dir", str(log_dir), "--json", str(out)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not list(log_dir.glob("*/tlog/1.tlog")):
            time.sleep(0.1)
        argv = [" ".join(p.cmdline()) for p in psutil.Process(proc.pid).children(recursive=True)]
        raw, captured_round = _captured_frame(next(log_dir.glob("*/tlog/1.tlog")).parent, deadline)
        dest = ("127.0.0.1", port)
        for _ in range(5):
            attacker.sendto(_poison(1, None), dest)  # (a) unsigned, as vehicle 1
            attacker.sendto(_poison(77, None), dest)  # (a) unsigned, an unknown system
            attacker.sendto(_poison(1, b"\x01" * 32), dest)  # (b) another key
        for _ in range(3):
            attacker.sendto(raw, dest)  # (c) replay of a captured legitimate frame
        far = sg.now_ticks() + 86_400 * sg.TICKS_PER_S
        attacker.sendto(_poison(1, b"\x02" * 32, far), dest)  # (d) forged, far future, wrong key
        attacker.sendto(_poison(2, key, far), dest)  # (d') a key holder's far-future frame
        attacker.sendto(b"\xfd\x09junk" * 3, dest)  # junk
        bad_crc = bytearray(_poison(3, None))
        bad_crc[-1] ^= 0xFF
        attacker.sendto(bytes(bad_crc), dest)  # a frame with a bad CRC (pymavlink BAD_DATA -> the gate)
        stdout, stderr = proc.communicate(timeout=50)
    finally:
        attacker.close()
        if proc.poll() is None:
            stop_tree(proc)
    assert proc.returncode == 0, stderr[-2000:]
    s = json.loads(out.read_text())
    rej = s["mec_endpoint"]["rejected_by_reason"]
    assert rej.get("unsigned") == 10, rej
    assert rej.get("bad_signature") == 6, rej
    assert rej.get("replay", 0) >= 3 and rej.get("future_timestamp") == 1, rej
    assert rej.get("malformed", 0) >= 2 and s["signing_gate"]["malformed"] >= 1, (rej, s["signing_gate"])
    assert s["signing_gate"]["accepted"] > 100 and "required" in s["signing"]
    # never acted on: no unknown system admitted, the poisoned gbest never won, the swarm flew on
    assert "77" not in s["vehicles"]
    assert s["iterations"] > captured_round + 3, (s["iterations"], captured_round)  # rounds went on after the attack
    uploads = s["mec_endpoint"]["rx_by_type"].get("SWARM_STATE", 0)
    assert s["converged"] is True or (s["iterations"] == 400 and uploads > 200), (s["conv_fraction"], uploads)
    run_dir = Path(s["tlogs"][0]).parent.parent
    from pymavlink import mavutil

    gbests = []
    for t in sorted((run_dir / "tlog").glob("*.tlog")):
        conn = mavutil.mavlink_connection(str(t), dialect=dialect_name())
        while (msg := conn.recv_match(type="SWARM_GBEST")) is not None:
            gbests.append((round(msg.x, 1), round(msg.y, 1), msg.distance))
        conn.close()
    assert len(gbests) > 20 and all((x, y) != FAKE and d > 0.0 for x, y, d in gbests)
    # the key never on a command line or in a log
    texts = [stdout, stderr, *argv] + [p.read_text(errors="replace") for p in run_dir.rglob("*.log")]
    texts.append((run_dir / "summary.json").read_text())
    assert argv and all(PASSPHRASE not in t and key.hex() not in t for t in texts)
    assert any("--require-signing" in a for a in argv)
    # the rejection log is rate-limited (1st, 2nd, 4th, ... per reason at WARNING)
    mec_log = (run_dir / "mec.log").read_text()
    assert mec_log.count("WARNING") < 40
