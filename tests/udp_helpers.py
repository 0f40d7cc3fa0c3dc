"""Shared by the tests that run ``python -m gcs_mec serve`` / ``python -m uav_firmware_sim`` as real
processes over loopback UDP: free ports, waiting for a bind, a fake MAVLink peer."""

from __future__ import annotations

import socket
from contextlib import contextmanager
import subprocess
import sys
import time

from uav_firmware_sim import signing as sg
from uav_firmware_sim.dialect import mavlink_module

MAV = mavlink_module()


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_bound(port: int, proc, timeout_s: float = 20.0) -> bool:
    """True once another process holds UDP ``port`` (the endpoint is listening)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and proc.poll() is None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return True
        time.sleep(0.05)
    return False


def serve_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "gcs_mec", "serve", *args]


def stop(proc: subprocess.Popen, timeout_s: float = 20.0) -> tuple[str, str]:
    """SIGTERM, wait, SIGKILL if it hangs; returns (stdout, stderr)."""
    if proc.poll() is None:
        proc.terminate()
    try:
        return proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate(timeout=10)


class Served:
    """A running ``gcs_mec serve`` on a free port; ``out``/``err`` are set once it has stopped."""

    def __init__(self, proc: subprocess.Popen, port: int) -> None:
        self.proc, self.port = proc, port
        self.out = self.err = ""


@contextmanager
def served(*args: str, env: dict | None = None):
    """Start ``serve --listen udpin:127.0.0.1:<free port> *args``, wait until it listens, and
    stop it (SIGTERM, then SIGKILL) on exit, keeping its output."""
    port = free_udp_port()
    proc = subprocess.Popen(serve_cmd("--listen", f"udpin:127.0.0.1:{port}", *args),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    srv = Served(proc, port)
    try:
        assert wait_bound(port, proc), proc.stderr.read() if proc.poll() is not None else "not listening"
        yield srv
    finally:
        srv.out, srv.err = stop(proc)


@contextmanager
def standard_vehicle(mission, port: int, sysid: int = 41, **kwargs):
    """One simulated PX4-like vehicle (a VehicleHost thread) sending to ``port``; closed on exit."""
    import numpy as np

    from uav_firmware_sim.host import VehicleHost

    host = VehicleHost(mission, 1, sysid_base=sysid, connect=f"udpout:127.0.0.1:{port}", speedup=10.0, seed=5,
                       start_positions_m=np.array([[300.5, 330.5]]), **kwargs)
    host.start_thread()
    try:
        yield host
    finally:
        host.close()


def until(pred, timeout_s: float, poll_s: float = 0.05) -> bool:
    """Poll ``pred`` until it is true (True) or ``timeout_s`` passes (False): wait for an event, not a time."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll_s)
    return bool(pred())


def guided_targets(vehicle, count: int, timeout_s: float) -> list:
    """Wait until ``vehicle`` flies OFFBOARD and has been given ``count`` distinct position
    setpoints since (one per guided PSO iteration: the MEC repeats each at 4 Hz); returns them."""
    assert until(lambda: vehicle.mode == "OFFBOARD" and vehicle.airborne, timeout_s), "never guided"
    seen: list = []

    def new_target() -> bool:
        tgt = getattr(vehicle, "target3_m", None)
        if tgt is not None and (not seen or tuple(tgt[:2]) != seen[-1]):
            seen.append(tuple(tgt[:2]))
        return len(seen) >= count

    until(new_target, timeout_s, 0.02)
    return seen


class Peer:
    """A fake MAVLink system on its own UDP socket: sends frames, collects what comes back."""

    def __init__(self, sysid: int, dest: tuple[str, int], key: bytes | None = None, compid: int = 1):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.dest = dest
        self.mav = MAV.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if key is not None:
            self.mav.signing.secret_key, self.mav.signing.link_id, self.mav.signing.sign_outgoing = key, 1, True
            self.mav.signing.timestamp = sg.now_ticks()
        self.parser = MAV.MAVLink(None)
        self.parser.robust_parsing = True
        self.received: list = []

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.dest)

    def heartbeat(self, mav_type: int = 2, autopilot: int = 12) -> None:
        self.send(MAV.MAVLink_heartbeat_message(mav_type, autopilot, 0, 0, 4, 3))

    def poll(self) -> list:
        while True:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                break
            self.received += [m for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
        return self.received

    def close(self) -> None:
        self.sock.close()
