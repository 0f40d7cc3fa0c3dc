"""MAVProxy (headless, driven through stdin) as a ground station of a simulated vehicle."""

from __future__ import annotations

import os
import queue
import re
import shutil
import subprocess
import threading
import time

import pytest

from missions import builtin_mission, load_mission
from uav_firmware_sim.host import VehicleHost
from udp_helpers import free_udp_port

pytestmark = pytest.mark.timeout(40)
MAVPROXY = shutil.which("mavproxy.py")


class Proxy:
    def __init__(self, port: int, sysid: int, cwd) -> None:
        self.proc = subprocess.Popen(
            [MAVPROXY, f"--master=udpin:127.0.0.1:{port}", f"--target-system={sysid}", "--no-state",
             "--default-modules=param,mode,cmdlong,arm"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=cwd,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line)

    def send(self, cmd: str) -> None:
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout: float = 8.0) -> re.Match:
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                break
            self.seen.append(line)
            m = rx.search(line)
            if m:
                return m
        raise AssertionError(f"MAVProxy never printed /{pattern}/; output:\n{''.join(self.seen[-40:])}")

    def close(self) -> None:
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        self.proc.terminate()
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()


@pytest.mark.skipif(MAVPROXY is None, reason="mavproxy.py not installed")
def test_mavproxy_mode_and_params(tmp_path):
    mission = load_mission(builtin_mission("paper_plant"))
    port = free_udp_port()
    host = VehicleHost(mission, 1, sysid_base=9, gcs_port_base=port, speedup=10.0)
    host.start_thread()
    proxy = Proxy(port, 9, tmp_path)
    try:
        proxy.expect(r"Detected vehicle 9:1")
        proxy.expect(r"Mode LOITER")  # MAVProxy decodes our PX4 custom mode
        proxy.expect(r"Received 17 parameters", 10)
        proxy.send("param show PSO_*")
        m = proxy.expect(r"PSO_W\s+([-\d.]+)")
        assert float(m.group(1)) == pytest.approx(mission.config.pso.w, rel=1e-6)
        proxy.send("param set PSO_C2 1.25")
        deadline = time.monotonic() + 5
        while host.vehicles[0].params["PSO_C2"] != pytest.approx(1.25) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert host.vehicles[0].params["PSO_C2"] == pytest.approx(1.25)
        for attempt in range(20):  # until MAVProxy has the PARAM_VALUE echo (asked again, no fixed wait)
            proxy.send("param show PSO_C2")
            try:
                proxy.expect(r"PSO_C2\s+1\.25", 0.5)
                break
            except AssertionError:
                if attempt == 19:
                    raise
        # mode changes: MAVProxy 1.8.75 'mode NAME' is broken for PX4 (passes a tuple),
        # so use its arm/takeoff commands and a raw DO_SET_MODE
        proxy.send("arm throttle")
        proxy.expect(r"ARMED")
        proxy.send("takeoff 8")
        proxy.expect(r"NAV_TAKEOFF: ACCEPTED")
        deadline = time.monotonic() + 5
        while host.vehicles[0].altitude_m < 7.99 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert host.vehicles[0].altitude_m == pytest.approx(8.0, abs=0.01)
        proxy.send("long DO_SET_MODE 1 6 0")  # custom-mode flag, PX4 main mode OFFBOARD
        proxy.expect(r"Mode OFFBOARD")
        assert host.vehicles[0].mode == "OFFBOARD"
        proxy.send("long NAV_RETURN_TO_LAUNCH")
        proxy.expect(r"Mode RTL")
    finally:
        proxy.close()
        host.close()
