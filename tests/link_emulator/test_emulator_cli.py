"""``python -m link_emulator``: signals flush --stats-json, bad input is one line and exit 2."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys

import pytest

from ci_helpers import skip_unless_ci
from emu_helpers import free_udp_run
from link_emulator.__main__ import main
from missions import builtin_mission
from uav_firmware_sim.dialect import mavlink_module

MAV = mavlink_module()
MISSION = str(builtin_mission("paper_plant"))


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def heartbeat(sysid: int) -> bytes:
    mav = MAV.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return mav.heartbeat_encode(2, 3, 0, 0, 0).pack(mav)


def _start_ready(cmd: list[str]) -> tuple[subprocess.Popen, str]:
    """Start the emulator; its stderr up to the line ending in ``; ready`` (warnings may come
    first), or all it wrote before it exited."""
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    lines: list[str] = []
    while not (lines and lines[-1].rstrip().endswith("; ready")):
        line = proc.stderr.readline()
        if not line:
            proc.wait(timeout=10)
            break
        lines.append(line)
    return proc, "".join(lines)


def _emulator_cmd(base: int, mec_port: int, *extra: str) -> list[str]:
    """Two vehicles at PER 0 without latency; ``extra`` comes last, so it may set another --run-id."""
    return [sys.executable, "-m", "link_emulator", "--mission", MISSION, "--vehicles", "2", "--per", "0",
            "--no-latency", "--vehicle-port-base", str(base), "--mec", f"127.0.0.1:{mec_port}",
            "--zenoh-listen", f"tcp/127.0.0.1:{free_tcp_port()}", "--run-id", "emu", *extra]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_exit_flushes_stats_json(tmp_path, sig):
    mec = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mec.bind(("127.0.0.1", 0))
    mec.settimeout(5.0)
    base, out = free_udp_run(2), tmp_path / "stats.json"
    proc, head = _start_ready(_emulator_cmd(base, mec.getsockname()[1], "--run-id", "cli", "--stats-json", str(out)))
    try:
        assert head.rstrip().endswith("; ready"), f"emulator exited before ready: {head}"
        v = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        v.sendto(heartbeat(2), ("127.0.0.1", base + 1))
        assert mec.recvfrom(1000)[0] == heartbeat(2)
        proc.send_signal(sig)
        assert proc.wait(timeout=10) == 0
        rest = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
        mec.close()
    assert "Traceback" not in rest
    stats = json.loads(out.read_text())
    assert stats["final"] is True and stats["exit_signal"] == sig.name
    assert stats["vehicles"]["2"]["up"]["delivered"] == 1 and stats["run"] == "cli"


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--vehicles", "0", "--mission", MISSION], "--vehicles"),
        (["--vehicles", "20", "--shard", "3/2", "--mission", MISSION], "--shard"),
        (["--per", "1.5", "--mission", MISSION], "--per"),
        (["--mec", "nohostport", "--mission", MISSION], "--mec"),
        (["--speedup", "-1", "--mission", MISSION], "--speedup"),
        (["--blackout", "5", "--mission", MISSION], "--blackout"),
        (["--blackout", "1:0", "--mission", MISSION], "--blackout"),
        (["--rate-limit-hz", "-1", "--mission", MISSION], "--rate-limit-hz"),
        (["--rate-burst", "0", "--mission", MISSION], "--rate-burst"),
        (["--role", "router", "--mission", MISSION], "--role"),
        (["--per", "0"], "--mission is required"),
        (["router", "--listen", "tcp/not-an-address"], "zenoh router:"),
        (["--mission", "/nonexistent/m.toml"], "mission file not found"),
        (["--mission", MISSION, "--per", "0", "--stats-json", "/nonexistent/dir/s.json"], "does not exist"),
    ],
)
def test_bad_input_is_one_line_exit_2(capsys, argv, needle):
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse errors
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2
    assert needle in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_busy_port_is_one_line_exit_2(capsys):
    base = free_udp_run(1)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", base))
        rc = main(["--mission", MISSION, "--per", "0", "--vehicle-port-base", str(base),
                   "--zenoh-listen", f"tcp/127.0.0.1:{free_tcp_port()}"])
    err = capsys.readouterr().err
    assert rc == 2 and f"cannot bind UDP 127.0.0.1:{base}" in err and len(err.strip().splitlines()) == 1


def test_rt_priority_puts_every_thread_under_sched_rr_and_still_forwards():
    if os.geteuid() != 0:
        skip_unless_ci("real-time scheduling needs root here (CI runs as root)")
    mec = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mec.bind(("127.0.0.1", 0))
    mec.settimeout(5.0)
    base = free_udp_run(2)
    proc, head = _start_ready(_emulator_cmd(base, mec.getsockname()[1], "--rt-priority", "3"))
    try:
        assert "real-time priority 3" in head, head
        v = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        v.sendto(heartbeat(1), ("127.0.0.1", base))
        assert mec.recvfrom(1000)[0] == heartbeat(1)  # the link loop runs: its thread exists by now
        tids = [int(t) for t in os.listdir(f"/proc/{proc.pid}/task")]
        policies = {tid: (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority) for tid in tids}
        assert len(tids) > 3 and set(policies.values()) == {(os.SCHED_RR, 3)}, policies  # Zenoh's threads too
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        mec.close()


def test_rt_priority_refused_is_one_line_and_exit_2():
    if os.geteuid() != 0:
        skip_unless_ci("dropping CAP_SYS_NICE with setpriv needs root")
    base = free_udp_run(2)
    cmd = ["setpriv", "--inh-caps=-sys_nice", "--bounding-set=-sys_nice", "--"] + _emulator_cmd(base, 9, "--rt-priority", "1")
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60,
                         preexec_fn=lambda: __import__("resource").setrlimit(__import__("resource").RLIMIT_RTPRIO, (0, 0)))
    assert out.returncode == 2, out.stderr
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--rt-priority 1: real-time scheduling at priority 1 refused" in lines[0], lines
    assert "CAP_SYS_NICE" in lines[0] and "Traceback" not in out.stderr
