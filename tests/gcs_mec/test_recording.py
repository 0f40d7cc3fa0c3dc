"""Run records read back with their own readers: .tlog (pymavlink), WPL 110, .rrd (Rerun)."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_mec.mec import messages as m
from gcs_mec.recording.rerun_log import ENTITY_PATHS, RunRecorder, entity_paths
from gcs_mec.recording.tlog import TlogWriter
from gcs_mec.recording.wpl import read_wpl, write_wpl
from missions import builtin_mission, load_mission
from uav_firmware_sim.dialect import dialect_name, mavlink_module

mav = mavlink_module()


def test_tlog_is_readable_by_mavutil(tmp_path):
    from pymavlink import mavutil

    w = TlogWriter(tmp_path / "tlog")
    packer = mav.MAVLink(None, srcSystem=3, srcComponent=1)
    mec = mav.MAVLink(None, srcSystem=250, srcComponent=191)
    for k in range(5):
        w.tap("rx", 3, mav.MAVLink_swarm_state_message(250, 191, k, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 0).pack(packer),
              1_700_000_000.0 + k)
        w.tap("tx", 3, m.to_gbest(3, k, 1.5, 2.5, 3.0, 49.0, 7.0).pack(mec), 1_700_000_000.5 + k)
    w.close()
    conn = mavutil.mavlink_connection(str(w.path(3)), dialect=dialect_name())
    seen = []
    while (msg := conn.recv_match()) is not None:
        seen.append((msg.get_type(), msg.round, round(msg._timestamp, 1)))
    assert [s[0] for s in seen] == ["SWARM_STATE", "SWARM_GBEST"] * 5
    assert seen[2] == ("SWARM_STATE", 1, 1_700_000_001.0)  # the 8-byte timestamps are read back


def test_wpl_round_trip_and_malformed(tmp_path):
    p = write_wpl(tmp_path / "d" / "4_17.waypoints", (49.0, 7.0, 280.0), [(49.0001, 7.0002, 10.0), (49.0003, 7.0001, 10.0)])
    rows = read_wpl(p)
    assert rows[0][:3] == (0, 0, 16) and rows[1][1:3] == (3, 16) and rows[2][3] == pytest.approx(49.0003)
    assert p.read_text().startswith("QGC WPL 110\n")
    from pymavlink import mavwp

    wp = mavwp.MAVWPLoader()
    assert wp.load(str(p)) == 3  # QGC's own reader (pymavlink) takes the file
    bad = tmp_path / "bad.waypoints"
    bad.write_text("QGC WPL 110\n0\t1\t0\n")
    with pytest.raises(ValueError, match="not a readable QGC WPL file"):
        read_wpl(bad)


def test_recorder_writes_the_documented_entities(tmp_path):
    mission = load_mission(builtin_mission("paper_plant"))
    per = np.random.default_rng(0).random(mission.grid.shape)
    rec = RunRecorder(tmp_path / "run.rrd", mission, "test_run", per)
    for k in range(3):
        rec.add_packet({"t_s": k + 0.1, "dir": "up", "sysid": 1, "peer": 250, "msg": "SWARM_STATE", "delivered": k != 1,
                        "latency_s": 0.005, "bytes": 42}, k, sender_xy_m=np.array([10.0, 20.0]))
        rec.log_round(k, float(k), [1, 2], np.array([[10.0 + k, 20.0], [30.0, 40.0 - k]]), [False, True],
                      np.array([300.0, 300.0]), np.array([338.0, 271.0]), {"ul_tx": k, "conv_share": 0.5})
    rec.log_detour(1, 2, 2.0, np.array([[10.0, 20.0], [15.0, 22.0]]))
    rec.log_event(2, 2.0, "vehicle 1 joined")
    rec.close()
    ents = entity_paths(tmp_path / "run.rrd")
    for e in ("/world/map", "/world/per", "/world/leak", "/world/base_station", "/world/vehicles", "/world/trails",
              "/world/gbest", "/world/leak_estimate", "/world/detours/1_2", "/world/drops", "/link/packets",
              "/counters/ul_tx", "/counters/conv_share", "/mec/events"):
        assert e in ents, (e, sorted(ents))
    assert all(k.split("/<")[0].startswith(("world", "link", "counters", "mec")) for k in ENTITY_PATHS)
    from rerun.chunk import RrdReader

    reader = RrdReader(str(tmp_path / "run.rrd"))
    assert len(reader.blueprints()) == 1  # the default layout travels with the recording
    packets = [c for c in reader.stream() if c.entity_path == "/link/packets"]
    texts = [t for c in packets for t in c.to_record_batch().column("TextLog:text").to_pylist()]
    assert sum("DROPPED" in str(t) for t in texts) == 1 and len(texts) == 3


def test_emulator_packet_batches_reach_the_rrd_row_for_row(tmp_path):
    """Real UDP + Zenoh: LinkEmulator -> link/packets batches -> MecBus -> RunRecorder -> .rrd."""
    import socket
    import time

    from rerun.chunk import RrdReader

    from gcs_mec.mec.zenoh_bus import MecBus
    from link_emulator.emulator import EmulatorConfig, LinkEmulator
    from missions.schema import Latency, LatencyDirection

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    mec = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mec.bind(("127.0.0.1", 0))
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    veh.bind(("127.0.0.1", 0))
    zero = LatencyDirection(fixed_s=0.0, jitter_s=0.0)
    cfg = EmulatorConfig(run_id="rec", n_vehicles=2, vehicle_port_base=0, mec_port=mec.getsockname()[1], per_override=0.5,
                         latency=Latency(uplink=zero, downlink=zero), zenoh_listen=(ep,), packet_batch_s=0.02)
    mission = load_mission(builtin_mission("paper_plant"))
    em = LinkEmulator(cfg).start()
    bus = MecBus("rec", connect=[ep])
    rec = RunRecorder(tmp_path / "run.rrd", mission, "rec_run")
    try:
        time.sleep(0.5)  # subscription visible to the emulator's session
        packer = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        n = 400
        for k in range(n):
            veh.sendto(packer.heartbeat_encode(2, 3, 0, k, 0).pack(packer), ("127.0.0.1", em.vehicle_ports[1]))
            if k % 50 == 49:
                time.sleep(0.005)
        rows, deadline = [], time.monotonic() + 5.0
        while len(rows) < n and time.monotonic() < deadline:
            rows += bus.drain_packets()
            time.sleep(0.02)
        final = em.stop()
        time.sleep(0.2)
        rows += bus.drain_packets()
    finally:
        em.stop()
        bus.close()
        mec.close()
        veh.close()
    assert len(rows) == final["totals"]["up"]["attempts"] == n and bus.missed_batches == 0 and bus.packet_batches > 1
    assert [r["msg"] for r in rows] == ["HEARTBEAT"] * n and [r["t_s"] for r in rows] == sorted(r["t_s"] for r in rows)
    dropped = sum(not r["delivered"] for r in rows)
    assert dropped == n - final["totals"]["up"]["delivered"] and 100 < dropped < 300
    for k, r in enumerate(rows):
        rec.add_packet(r, k // 100, None if r["delivered"] else np.array([10.0, 20.0]))
        if k % 100 == 99:
            rec.flush_packets()
    rec.close()
    chunks = list(RrdReader(str(tmp_path / "run.rrd")).stream())
    texts = [t for c in chunks if c.entity_path == "/link/packets" for t in c.to_record_batch().column("TextLog:text").to_pylist()]
    assert len(texts) == n and sum("DROPPED" in str(t) for t in texts) == dropped
    drops = sum(c.to_record_batch().num_rows for c in chunks if c.entity_path == "/world/drops")
    assert drops == dropped  # one point row per dropped datagram
