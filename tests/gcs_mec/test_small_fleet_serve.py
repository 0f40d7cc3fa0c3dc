"""A lone MAVSDK-server autopilot against ``python -m gcs_mec serve`` finds the leak.

The vehicle (``test_external_mavsdk.vehicle_main``: MAVSDK autopilot server plugins, a
point mass, LEAK_D over MAVLink) starts 85 m from the leak behind the courtyard's west
wall. ``serve`` runs with its defaults (dt1, ``--small-fleet auto``): the MEC flies the
well-posing pattern, then the vehicle to its multilateration estimate, around the walls.
The vehicle reports (event) when it is within the convergence radius.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import test_external_mavsdk as vehicle
from missions import builtin_mission, load_mission
from sitl_helpers import stop_tree
from udp_helpers import free_udp_port, serve_cmd, wait_bound

START_CELL = (258, 242)  # 85.1 m from the leak, bearing 200 degrees; the straight line crosses a wall


def _wait_event(events: list, name: str, proc, timeout_s: float) -> dict | None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        hit = next((e for e in events if e["event"] == name), None)
        if hit is not None or proc.poll() is not None:
            return hit
        time.sleep(0.05)
    return None


@pytest.mark.slow
def test_lone_mavsdk_autopilot_reaches_the_leak_through_serve(tmp_path):
    pytest.importorskip("mavsdk.plugins.mission_raw_server")
    mission = load_mission(builtin_mission("paper_plant"))
    leak = np.asarray(mission.config.leak.position_m)
    radius = mission.config.convergence.radius_m
    start = mission.grid.center_m(np.array(START_CELL))
    assert abs(float(np.hypot(*(start - leak))) - 85.0) < 0.5
    port = free_udp_port()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    mec = subprocess.Popen(serve_cmd("--listen", f"udpin:127.0.0.1:{port}", "--mission", str(mission.path),
                                     "--log-dir", str(tmp_path), "--run-id", "lone"),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    proc = None
    events: list[dict] = []
    try:
        assert wait_bound(port, mec), mec.stderr.read() if mec.poll() is not None else "serve is not listening"
        proc = subprocess.Popen([sys.executable, vehicle.__file__, str(port), str(mission.path), str(start[0]),
                                 str(start[1]), "90", str(radius)], stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True, env=env)
        threading.Thread(target=vehicle._events, args=(proc, events), daemon=True).start()
        within = _wait_event(events, "within", proc, 80.0)
    finally:
        if proc is not None:
            stop_tree(proc, grace_s=5.0)
        _, err = stop_tree(mec, grace_s=20.0)  # SIGTERM: serve writes summary.json and exits 0
    summary = json.loads((Path(tmp_path) / "lone" / "summary.json").read_text())
    ext = summary["external_vehicles"][str(vehicle.MAVSDK_SYSID)]
    small = summary["small_fleet"]
    print(json.dumps({"within": within, "iterations": ext["iterations"], "detours": ext["detours_uploaded"],
                      "small_fleet": small}))
    assert within is not None, (ext, small, events[-5:])
    assert within["d"] <= radius
    assert ext["iterations"] <= 120  # one iteration per arrival and reading: 120 s at the plant's 1 s per iteration
    assert small["trusted"] and np.hypot(*(np.asarray(small["estimate_m"]) - leak)) < 2.0
    assert {"event": "mode", "value": "OFFBOARD"} in events
    assert mec.returncode == 0 and "Traceback" not in err
