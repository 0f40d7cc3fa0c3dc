"""CPU of the MEC endpoint per datagram received (``MavEndpoint.poll``), in process.

    python benchmarks/bench_mec_ingest.py [--vehicles 250] [--rounds 40]

Each round, every vehicle (its own UDP socket, system id 1..250) sends a SWARM_STATE, a
HEARTBEAT, a GLOBAL_POSITION_INT and a MISSION_REQUEST_INT, 200 datagrams at a time; the
endpoint (frame gate on, flood guard off so every frame takes the same path) parses them
with the .tlog tap on, and once a round the journal's commit flushes the tlogs and reads
their lengths (``tlog_sizes``). Prints the thread CPU time per datagram.
"""

from __future__ import annotations

import argparse
import socket
import tempfile
import time
from pathlib import Path

from gcs_mec.mec.endpoint import MavEndpoint
from gcs_mec.mec.journal import tlog_sizes
from gcs_mec.recording.tlog import TlogWriter
from uav_firmware_sim.dialect import mavlink_module
from uav_firmware_sim.signing import FrameGate, SigningConfig

mav = mavlink_module()


def _frames(packers, k: int) -> list[tuple[int, bytes]]:
    out = []
    for i, p in enumerate(packers):
        out.append((i, mav.MAVLink_swarm_state_message(254, 191, k, 1.0 * i, 2.0, 3.0, 1.0, 2.0, 3.0, 0).pack(p)))
        out.append((i, mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(p)))
        out.append((i, mav.MAVLink_global_position_int_message(k, 490000000 + i, 70000000, 300000, 10000, 0, 0, 0,
                                                               0).pack(p)))
        out.append((i, mav.MAVLink_mission_request_int_message(254, 191, k % 20, 0).pack(p)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=250)
    ap.add_argument("--rounds", type=int, default=40)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tlog = TlogWriter(Path(tmp) / "tlog")
        ep = MavEndpoint(("127.0.0.1", 0), tap=tlog.tap, gate=FrameGate(SigningConfig(), name="mec"))
        socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(a.vehicles)]
        packers = [mav.MAVLink(None, srcSystem=i + 1, srcComponent=1) for i in range(a.vehicles)]
        cpu, sent, got = 0.0, 0, 0
        for k in range(a.rounds):
            batch = _frames(packers, k)
            for j in range(0, len(batch), 200):  # within the socket buffer
                for i, raw in batch[j:j + 200]:
                    socks[i].sendto(raw, ep.address)
                time.sleep(0.002)
                t0 = time.thread_time()
                while out := ep.poll(0.0):
                    got += len(out)
                cpu += time.thread_time() - t0
            sent += len(batch)
            t0 = time.thread_time()
            tlog.flush()
            tlog_sizes(tlog)
            cpu += time.thread_time() - t0
        tlog.close()
        ep.close()
        for s in socks:
            s.close()
    print(f"{1e6 * cpu / sent:.2f} us CPU per datagram ({got} of {sent} frames accepted, {a.vehicles} tlogs)")


if __name__ == "__main__":
    main()
