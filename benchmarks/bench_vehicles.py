"""CPU cost of N simulated vehicles in one process (default telemetry, ~4 Hz position).

    python benchmarks/bench_vehicles.py --count 100 --seconds 10 [--gcs]
"""

from __future__ import annotations

import argparse
import resource
import socket
import time

from missions import builtin_mission, load_mission
from uav_firmware_sim.host import VehicleHost


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=100)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--gcs", action="store_true", help="also a GCS link per vehicle (double telemetry)")
    ap.add_argument("--airborne", action="store_true", help="arm + take off and fly (OFFBOARD targets)")
    a = ap.parse_args()
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    port = sink.getsockname()[1]
    mission = load_mission(builtin_mission("paper_plant"))
    host = VehicleHost(mission, a.count, connect=f"udpout:127.0.0.1:{port}", connect_port_step=0,
                       gcs_port_base=port + 1 if a.gcs else None, speedup=a.speedup, autostart=a.airborne)
    if a.airborne:
        for v in host.vehicles:
            v.set_mode("OFFBOARD")
            v.set_position_target_m(300.0, 300.0)
    host.start_thread()
    time.sleep(1.0)
    r0, t0, n = resource.getrusage(resource.RUSAGE_SELF), time.monotonic(), 0
    end = t0 + a.seconds
    while time.monotonic() < end:
        try:
            while True:
                sink.recv(4096)
                n += 1
        except BlockingIOError:
            time.sleep(0.01)
    r1, t1 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
    host.close()
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    print(f"{a.count} vehicles: {100 * cpu / (t1 - t0):.1f}% of one core, "
          f"{n / (t1 - t0):.0f} MAVLink frames/s received at the sink, RSS {r1.ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
