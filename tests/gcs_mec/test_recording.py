"""Run records read back with their own readers: .tlog (pymavlink), WPL 110, .rrd (Rerun)."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_mec.mec import messages as m
from gcs_mec.recording.rerun_log import ENTITY_PATHS, RunRecorder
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


def test_tlog_sizes_are_the_flushed_lengths_on_disk(tmp_path):
    """The journal's committed tlog lengths come from the writer's count (no stat per file):
    after each flush they equal the files' lengths, a file reopened by a resumed run included,
    and a flush writes out the files written since the last one."""
    from gcs_mec.mec.journal import tlog_sizes

    packer = mav.MAVLink(None, srcSystem=3, srcComponent=1)
    frame = mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(packer)
    (tmp_path / "tlog").mkdir()
    (tmp_path / "tlog" / "5.tlog").write_bytes(b"x" * 13)  # an earlier run's
    w = TlogWriter(tmp_path / "tlog", flush_every=10_000)
    for k in range(7):
        w.tap("rx", 3 + (k % 3), frame, 1_700_000_000.0 + k)
        w.flush()
        on_disk = {p.name: p.stat().st_size for p in w.files()}
        assert tlog_sizes(w) == on_disk and on_disk["3.tlog"] > 0
    assert tlog_sizes(w)["5.tlog"] == 13 + 2 * (8 + len(frame))
    w.close()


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


STATIC = {"world/map", "world/per", "world/obstacles", "world/scale", "world/leak", "world/base_station", "legend"}


def _documented(ents: set[str]) -> dict[str, str]:
    """ENTITY_PATHS with the <sysid>/<name> patterns matched against the entities present."""
    out = {}
    for key in ENTITY_PATHS:
        if "<" in key:
            stem = "/" + key.split("<")[0]
            out[key] = next((e for e in sorted(ents) if e.startswith(stem)), "/" + key)
        else:
            out[key] = "/" + key
    return out


def test_recorder_writes_the_documented_entities_on_one_sim_clock(tmp_path):
    from gcs_mec.recording.rerun_read import entity_rows, timelines

    mission = load_mission(builtin_mission("paper_plant"))
    per = np.random.default_rng(0).random(mission.grid.shape)
    wall = {"t": 1_797_000_000.0}  # the emulator stamps datagrams in UNIX seconds; rounds are sim seconds
    rec = RunRecorder(tmp_path / "run.rrd", mission, "test_run", per, wall=lambda: wall["t"])
    rec.log_event(0, 0.0, "vehicle 1 joined")
    for k in range(6):
        wall["t"] += 0.1  # speedup 10: one round of sim time per 0.1 s of wall time
        rec.add_packet({"t_s": wall["t"] - 0.05, "dir": "up", "sysid": 1, "peer": 250, "msg": "SWARM_STATE",
                        "delivered": k != 1, "latency_s": 0.005, "bytes": 42}, k)  # no sender position given
        rec.log_round(k, float(k), [1, 2], np.array([[10.0 + k, 20.0], [30.0, 40.0 - k]]), [False, True],
                      np.array([300.0, 300.0]), np.array([338.0, 271.0]),
                      {"ul_tx": 2 * k, "ul_ok": k, "dl_tx": k, "dl_ok": k, "conv_share": 0.5})
        rec.flush_packets()
        if k == 2:
            rec.log_detour(1, 2, 2.0, np.array([[12.0, 20.0], [16.0, 20.0]]))  # flown at round 5 (x = 15)
    rec.log_event(5, 5.0, "vehicle 1 timed out")
    rec.close()
    rows = entity_rows(tmp_path / "run.rrd")
    for key, ent in _documented(set(rows)).items():
        assert ent in rows, (key, sorted(rows))
    tl = timelines(tmp_path / "run.rrd")
    assert all(not tl[e] for e in ("/" + s for s in STATIC)), {e: tl[e] for e in STATIC if tl.get("/" + e)}
    assert all(t == {"round", "sim_time"} for e, t in tl.items() if t), tl  # no log_time / log_tick
    pk = rows["/link/packets"]
    assert [round(r["sim_time"], 6) for r in pk] == [0.0, 0.5, 1.5, 2.5, 3.5, 4.5]  # UNIX stamps -> sim seconds
    assert sum("DROPPED" in r["TextLog:text"][0] for r in pk) == 1
    drops = rows["/world/drops"]  # the drop is placed where the recorder last saw vehicle 1 (round 1)
    assert len(drops) == 1 and drops[0]["round"] == 1 and drops[0]["Points2D:positions"][0][0] == 11.0
    det = rows["/world/detours/1"]
    assert det[0]["round"] == 2 and len(det[0]["LineStrips2D:strips"][0]) == 2
    assert det[-1]["round"] == 5 and not det[-1].get("LineStrips2D:strips")  # cleared once flown
    ul = [(r["round"], r["Scalars:scalars"][0]) for r in rows["/plots/delivery/ul_pct"] if "round" in r]
    assert ul == [(k, 50.0) for k in range(1, 6)]
    assert rows["/plots/converged/share_pct"][-1]["Scalars:scalars"] == [50.0]
    assert rows["/plots/leak_error/estimate_m"][-1]["Scalars:scalars"][0] == pytest.approx(0.707, abs=1e-3)
    # 5 ms of wall-clock delay at speedup 10 is 50 ms of sim time, like every other stamp
    assert rows["/plots/latency/ul_ms"][-1]["Scalars:scalars"][0] == pytest.approx(50.0)
    assert all(k.split("/")[0] in ("world", "link", "plots", "counters", "mec", "legend") for k in ENTITY_PATHS)


def test_trails_are_rerun_s_own_strips_of_each_vehicle_s_last_points():
    """The recorder's one-array trails give the Arrow array Rerun builds from per-vehicle lists
    of the last ``_TRAIL`` points (first-seen order), past the buffer's wrap, with vehicles
    missing from rounds and a sysid twice in one round."""
    from rerun.components import LineStrip2DBatch

    from gcs_mec.recording.rerun_log import _TRAIL, _Trails

    rng = np.random.default_rng(3)
    trails, ref = _Trails(), {}
    for k in range(2 * _TRAIL + 9):
        ids = np.array([4, 4, 9]) if k == 5 else rng.choice(np.arange(1, 30), size=rng.integers(1, 20), replace=False)
        uv = rng.uniform(0.0, 100.0, (len(ids), 2))
        trails.add(ids, uv)
        for s, q in zip(ids.tolist(), uv):
            ref.setdefault(s, []).append(q)
            del ref[s][:-_TRAIL]
        assert trails.strips().equals(LineStrip2DBatch([np.asarray(t) for t in ref.values()]).as_arrow_array()), k


def test_blueprint_read_back_has_the_views_and_their_entities(tmp_path):
    from gcs_mec.recording.rerun_read import blueprint_views

    rec = RunRecorder(tmp_path / "run.rrd", load_mission(builtin_mission("paper_plant")), "bp_run", compact=False)
    rec.close()
    views = {v["origin"]: v for v in blueprint_views(tmp_path / "run.rrd")}
    want = {"/world": "2D", "/legend": "TextDocument", "/plots/converged": "TimeSeries", "/plots/leak_error": "TimeSeries",
            "/plots/delivery": "TimeSeries", "/plots/latency": "TimeSeries", "/link/packets": "TextLog",
            "/mec/events": "TextLog", "/counters": "TimeSeries"}
    assert {o: v["class"] for o, v in views.items()} == want
    assert all(v["contents"] == ["$origin/**"] for v in views.values())
    for key in ENTITY_PATHS:  # every documented entity is shown by some view
        assert any(("/" + key).startswith(o) for o in views), key
    assert views["/world"]["name"] == "map (metres)"


def test_emulator_packet_batches_reach_the_rrd_row_for_row(tmp_path):
    """Real UDP + Zenoh: LinkEmulator -> link/packets batches -> MecBus -> RunRecorder -> .rrd."""
    import socket
    import time

    from rerun.chunk import RrdReader
    from udp_helpers import until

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
                         latency=Latency(uplink=zero, downlink=zero), zenoh_listen=(ep,), packet_batch_s=0.02,
                         stats_period_s=0.05)
    mission = load_mission(builtin_mission("paper_plant"))
    em = LinkEmulator(cfg).start()
    bus = MecBus("rec", connect=[ep])
    rec = RunRecorder(tmp_path / "run.rrd", mission, "rec_run")
    try:
        # the emulator publishes link/stats and link/packets from one session: once its stats reach
        # the bus, the bus's subscriptions (declared together) are visible to it (an event, not a time)
        assert until(lambda: bus.stats, 10.0), "no link/stats from the emulator"
        packer = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        n = 400
        for k in range(n):
            veh.sendto(packer.heartbeat_encode(2, 3, 0, k, 0).pack(packer), ("127.0.0.1", em.vehicle_ports[1]))
            if k % 50 == 49:
                time.sleep(0.005)  # pacing, not a wait: bursts of 50 fit the emulator's socket buffer
        rows: list = []

        def all_in() -> bool:
            rows.extend(bus.drain_packets())
            return len(rows) >= n

        until(all_in, 5.0, 0.02)
        final = em.stop()  # flushes the last batch, then publishes the final stats on the same session
        until(lambda: bus.stats.get("final"), 5.0)  # so every batch is in (an excess row would be too)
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


@pytest.fixture()
def rerun_server(tmp_path):
    """A Rerun gRPC server (the ``rerun`` CLI of rerun-sdk) that saves what it receives; yields (url, path)."""
    import socket
    import subprocess
    import sys
    import time

    out = tmp_path / "server.rrd"
    for _ in range(3):  # a port another process takes between probe and bind: try another
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        log = open(tmp_path / "server.log", "w")
        proc = subprocess.Popen([sys.executable, "-m", "rerun_cli", "--bind", "127.0.0.1", "--port", str(port),
                                 "--save", str(out)], stdout=log, stderr=subprocess.STDOUT,
                                env={**__import__("os").environ, "RERUN_ANALYTICS": "0"})
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and proc.poll() is None:
            if "Listening for gRPC" in (tmp_path / "server.log").read_text():
                break
            time.sleep(0.1)
        if proc.poll() is None:
            break
    try:
        yield f"rerun+http://127.0.0.1:{port}/proxy", out
    finally:
        from sitl_helpers import stop_tree

        stop_tree(proc)  # ``python -m rerun_cli`` runs the ``rerun`` binary as a child: terminate() alone orphaned it
        log.close()


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the server's copy ends when we stop it
def test_real_swarm_run_streams_to_a_rerun_server_and_records_every_entity(tmp_path, rerun_server):
    """``python -m gcs_mec --swarm 5 --connect URL``: run.rrd and the server's copy hold every documented
    entity; the time-varying ones are on the shared round / sim_time timeline; the folder has its report."""
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from sitl_helpers import run_swarm, write_easy_mission

    from gcs_mec.recording.rerun_read import entity_rows, timelines

    url, server_rrd = rerun_server
    mission = write_easy_mission(tmp_path / "mission", roadmap_vertices=400)  # a quick roadmap: detours are optional here
    p, s = run_swarm(tmp_path, "--swarm", "5", "--mission", str(mission), "--seed", "3", "--speedup", "20",
                     "--max-iterations", "30", "--per", "0.2", "--connect", url, timeout_s=120, report=True)
    assert p.returncode == 0, p.stderr[-2000:]
    run_dir = Path(s["rrd"]).parent
    rows = entity_rows(run_dir / "run.rrd")
    tl = timelines(run_dir / "run.rrd")
    documented = _documented(set(rows))
    if not s["detours_planned"]:
        documented.pop("world/detours/<sysid>")
    for key, ent in documented.items():
        assert ent in rows, (key, sorted(rows))
        if key in STATIC:
            continue
        assert tl[ent] == {"round", "sim_time"}, (ent, tl[ent])
    rounds = [r["sim_time"] for r in rows["/world/vehicles"]]  # one row per round scored
    assert s["iterations"] == 30 and 1 <= len(rounds) <= 30 - s["rounds_skipped"]
    t_lo, t_hi = min(r["sim_time"] for e in rows for r in rows[e] if r.get("sim_time") is not None), max(rounds) + 2.0
    for ent in ("/link/packets", "/world/drops"):  # one clock: no UNIX wall seconds anywhere
        ts = [r["sim_time"] for r in rows[ent]]
        assert t_lo <= min(ts) and max(ts) <= t_hi, (ent, min(ts), max(ts), t_hi)
    ev = [r["sim_time"] for r in rows["/mec/events"]]  # shutdown events come after the last round
    assert t_lo <= min(ev) and max(ev) < t_hi + 120.0, ev
    # the summary counts to the end of the last round; the recording also keeps the shutdown traffic
    n_pk, n_drop = len(rows["/link/packets"]), len(rows["/world/drops"])
    # nothing the MEC counted is missing from the recording (it may hold more: see the issue note on
    # the packet rows' excess over summary.json's count, under investigation)
    assert s["datagrams"] <= n_pk and s["dropped"] <= n_drop and n_drop > 0
    server = entity_rows(server_rrd)  # the live stream carried the same recording
    assert len(server["/world/vehicles"]) == len(rounds) and len(server["/link/packets"]) == n_pk
    assert (run_dir / "report.png").stat().st_size > 50_000 and (run_dir / "report.pdf").exists()
    assert json.loads((run_dir / "summary.json").read_text())["run_id"] == s["run_id"]
