"""``python -m uav_firmware_sim``: bad flags (one line, exit 2) and a clean SIGTERM shutdown."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest
from vehicle_ground_helpers import Ground

from missions import builtin_mission

pytestmark = pytest.mark.timeout(30)
MISSION = str(builtin_mission("paper_plant"))


@pytest.mark.parametrize("args", [
    ["--count", "two", "--mission", MISSION, "--connect", "udpout:127.0.0.1:1"],
    ["--mission", MISSION],  # no link at all
    ["--mission", MISSION, "--connect", "tcp:127.0.0.1:5760"],
    ["--mission", MISSION, "--connect", "udpout:127.0.0.1:99999"],
    ["--mission", "/nonexistent/mission.toml", "--connect", "udpout:127.0.0.1:14600"],
    ["--mission", MISSION, "--connect", "udpout:127.0.0.1:14600", "--count", "300"],
    ["--mission", MISSION, "--connect", "udpout:127.0.0.1:14600", "--speedup", "-1"],
    ["--mission", MISSION, "--connect", "udpout:127.0.0.1:14600", "--app", "nomodule:factory"],
    ["--mission", MISSION, "--connect", "udpout:127.0.0.1:14600", "--brain-mode", "dt2"],  # needs --brain
    ["--mission", MISSION, "--connect", "udpout:127.0.0.1:14600", "--brain", "--brain-mode", "pso"],
    ["--mission", MISSION, "--connect", "udpout:127.0.0.1:14600", "--brain", "--app", "a:b"],
    ["--mission", MISSION, "--connect", "udpout:127.0.0.1:14600", "--compiled-brain", "on"],  # needs --brain
    ["--mission", MISSION, "--connect", "udpout:127.0.0.1:14600", "--brain", "--compiled-brain", "yes"],
    ["--bogus-flag"],
])
def test_bad_flags_one_line_exit_2(args, capsys):
    from uav_firmware_sim.cli import main

    try:
        rc = main(args)
    except SystemExit as exc:  # argparse errors
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("uav_firmware_sim: error:"), err


def test_bad_compiled_brain_environment_one_line_exit_2(capsys, monkeypatch):
    from uav_firmware_sim.cli import main

    monkeypatch.setenv("SWARM_BRAIN_COMPILED", "sometimes")
    assert main(["--mission", MISSION, "--connect", "udpout:127.0.0.1:14600", "--brain"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "SWARM_BRAIN_COMPILED" in lines[0], lines


def test_bad_flag_in_a_real_process():
    r = subprocess.run([sys.executable, "-m", "uav_firmware_sim", "--mission", MISSION, "--connect", "udp:x:y"],
                       capture_output=True, text=True, timeout=20)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_run_three_vehicles_autostart_then_sigterm(tmp_path):
    stats = tmp_path / "stats.json"
    g = Ground()
    proc = subprocess.Popen([sys.executable, "-m", "uav_firmware_sim", "--mission", MISSION, "--count", "3",
                             "--sysid-base", "40", "--connect", g.url, "--connect-port-step", "0", "--speedup", "10",
                             "--autostart", "--stats-json", str(stats)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        seen = set()
        deadline = time.monotonic() + 10
        while seen != {40, 41, 42} and time.monotonic() < deadline:
            m = g.recv("GLOBAL_POSITION_INT", 2, cond=lambda m: m.relative_alt > 9_900)
            if m is not None:
                seen.add(m.get_srcSystem())
        assert seen == {40, 41, 42}  # all three took off to motion.altitude_m
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
        assert "stopped; counters" in err and "Traceback" not in err
        data = json.loads(stats.read_text())
        assert set(data["vehicles"]) == {"40", "41", "42"} and data["totals"]["tx_frames"] > 0
    finally:
        if proc.poll() is None:
            proc.kill()
        g.close()


def test_links_file_then_flies(tmp_path):
    """``--links-file``: the host loads its modules, then waits for the file and takes --connect
    and --connect-ports from it (how the swarm's orchestrator starts hosts before the emulator's
    ports are known); the vehicles then fly on those links."""
    g = Ground()
    links = tmp_path / "links.json"
    proc = subprocess.Popen([sys.executable, "-m", "uav_firmware_sim", "--mission", MISSION, "--count", "2",
                             "--sysid-base", "50", "--speedup", "10", "--autostart", "--links-file", str(links)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert g.recv("HEARTBEAT", 1.0) is None and proc.poll() is None  # waiting: nothing sent before the file
        staged = tmp_path / "links.tmp"
        staged.write_text(json.dumps({"connect": g.url, "connect_ports": f"{g.port},{g.port}"}))
        staged.replace(links)
        seen = set()
        deadline = time.monotonic() + 10
        while seen != {50, 51} and time.monotonic() < deadline:
            m = g.recv("HEARTBEAT", 2)
            if m is not None:
                seen.add(m.get_srcSystem())
        assert seen == {50, 51}
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
        assert proc.returncode == 0 and "Traceback" not in err, err
    finally:
        if proc.poll() is None:
            proc.kill()
        g.close()


@pytest.mark.parametrize("text", [None, "not json", '{"connect": "udpout:127.0.0.1:99999"}', "[1, 2]"])
def test_links_file_bad_or_missing_is_one_line_exit_2(tmp_path, text):
    links = tmp_path / "links.json"
    if text is not None:
        links.write_text(text)
    r = subprocess.run([sys.executable, "-m", "uav_firmware_sim", "--mission", MISSION, "--links-file", str(links),
                        "--orphan-timeout", "0.5"], capture_output=True, text=True, timeout=20)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("uav_firmware_sim: error:"), r.stderr


def test_spawn_key_seeds_follow_the_seed_sequence_contract():
    """Vehicle i of a host = SeedSequence(seed, spawn_key=(mode, n, tau, run)).spawn(n)[base + i]."""
    import numpy as np

    from uav_firmware_sim.host import vehicle_seed_sequences

    key = (1, 5, 0, 0)
    ref = np.random.SeedSequence(7, spawn_key=key).spawn(5)
    two_hosts = vehicle_seed_sequences(3, 7, spawn_key=key) + vehicle_seed_sequences(2, 7, spawn_key=key, index_base=3)
    for a, b in zip(two_hosts, ref):
        assert np.array_equal(a.generate_state(4), b.generate_state(4))
    plain = vehicle_seed_sequences(2, 7)  # without a key: SeedSequence(seed).spawn(count)
    assert not np.array_equal(plain[0].generate_state(4), ref[0].generate_state(4))
    with pytest.raises(ValueError):
        vehicle_seed_sequences(3, 7, spawn_key=key, index_base=3)  # agents 3..5 do not fit in n = 5


@pytest.mark.parametrize("args", [
    ["--spawn-key", "1,2,3"], ["--spawn-key", "a,b,c,d"], ["--spawn-key", "1,2,0,0", "--count", "3"],
])
def test_bad_spawn_key_is_one_line_exit_2(args, capsys):
    from uav_firmware_sim.cli import main

    rc = main(["--mission", MISSION, "--connect", "udpout:127.0.0.1:14600", *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--spawn" in err[0]


@pytest.mark.parametrize("broadcast", [True, False])
def test_leak_d_broadcast_flag(broadcast):
    """--no-leak-broadcast (dialect swarm vehicles) silences the per-iteration LEAK_D; default on."""
    from missions import load_mission
    from uav_firmware_sim.host import VehicleHost

    g = Ground()
    host = VehicleHost(load_mission(MISSION), 1, 60, g.url, speedup=10.0, leak_broadcast=broadcast)
    host.start_thread()
    try:
        seen = g.recv("NAMED_VALUE_FLOAT", 2.0, sysid=60, cond=lambda m: m.name == "LEAK_D")
        assert (seen is not None) == broadcast
        assert g.recv("HEARTBEAT", 3.0, sysid=60) is not None  # the vehicle itself is alive either way
    finally:
        host.close()
        g.close()
