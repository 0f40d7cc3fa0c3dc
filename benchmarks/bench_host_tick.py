"""CPU of one vehicle host's tick per vehicle (``VehicleHost.tick``), in process, on a manual clock.

    python benchmarks/bench_host_tick.py [--vehicles 100] [--ticks 500]

The host runs the swarm agent (dt1) on every vehicle, at 50 Hz, its frames going to a local
sink. After take-off, half the vehicles cruise in OFFBOARD to a far target and half fly a
far one-waypoint mission (MISSION), then all hold at their position. Prints the thread CPU
time per vehicle and tick of each phase (independent of the machine's load, up to its caches).
"""

from __future__ import annotations

import argparse
import functools
import socket
import time

from missions import builtin_mission, load_mission
from uav_firmware_sim.host import VehicleHost
from uav_firmware_sim.swarm_agent import brain_app
from uav_firmware_sim.vehicle import ManualClock


def _drain(sink: socket.socket) -> None:
    while True:
        try:
            sink.recv(65535)
        except BlockingIOError:
            return


def _ticks(host, clock, sink, n: int) -> float:
    """Thread CPU seconds of ``n`` host ticks 20 ms apart."""
    cpu = 0.0
    for _ in range(n):
        clock.advance(0.02)
        t0 = time.thread_time()
        host.tick()
        cpu += time.thread_time() - t0
        _drain(sink)
    return cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=100)
    ap.add_argument("--ticks", type=int, default=500)
    a = ap.parse_args()
    mission = load_mission(builtin_mission("paper_plant"))
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    clock = ManualClock(1.0)
    app = functools.partial(brain_app, mode="dt1", n_agents=a.vehicles, sysid_base=1, lockstep=False)
    host = VehicleHost(mission, a.vehicles, connect=f"udpout:127.0.0.1:{sink.getsockname()[1]}", connect_port_step=0,
                       clock=clock, app_factory=app, spawn_key=(0, a.vehicles, 0, 0), run_id="bench", tick_hz=50,
                       truth_hz=0, leak_broadcast=False)
    try:
        _ticks(host, clock, sink, 400)  # take-off and join
        for i, v in enumerate(host.vehicles):
            p = v.position3_m
            if i % 2:
                v.upload_mission_local([(p[0] + 200, p[1] + 100, 10.0)])
            else:
                v.set_mode("GUIDED")
                v.set_position_target_m(p[0] - 200, p[1] + 150)
        cruise = _ticks(host, clock, sink, a.ticks)
        for v in host.vehicles:
            v.set_mode("GUIDED")
            v.set_position_target_m(*v.position3_m[:2])
        _ticks(host, clock, sink, 5)
        hold = _ticks(host, clock, sink, a.ticks)
    finally:
        host.close()
        sink.close()
    per = 1e6 / (a.ticks * a.vehicles)
    print(f"{a.vehicles} vehicles, {a.ticks} ticks: {cruise * per:.2f} us per vehicle-tick cruising "
          f"(half OFFBOARD, half MISSION), {hold * per:.2f} us holding")


if __name__ == "__main__":
    main()
