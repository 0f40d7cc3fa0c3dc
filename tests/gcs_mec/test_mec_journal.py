"""The MEC's crash journal (gcs_mec.mec.journal): snapshot/restore round trip, the SQLite store,
and that a commit survives ``kill -9`` of the writer at any moment."""

from __future__ import annotations

import json
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from gcs_mec.mec import messages as m
from gcs_mec.mec.coordinator import Coordinator, CoordinatorConfig, MecClock
from gcs_mec.mec.endpoint import MavEndpoint
from gcs_mec.mec.journal import FrameLedger, JournalStore, SnapshotEncoder, restore, snapshot
from missions import load_mission
from mission_helpers import write_easy_mission


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    return load_mission(write_easy_mission(tmp_path_factory.mktemp("journal_mission")))


def _coord(mission, ep):
    cfg = CoordinatorConfig(mode="dt1", sysids=(1, 2, 3), iteration_s=1.0, max_iterations=50, threshold=0.9,
                            radius_m=10.0, altitude_m=10.0, tau=2)
    return Coordinator(mission, cfg, ep, MecClock(4.0))


def _played(mission, ep):
    """A coordinator after a few rounds' worth of state (twins, gbest, totals, registry, detour)."""
    c = _coord(mission, ep)
    core = c.core
    hb = m.mav.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3)
    for s in (1, 2, 3):
        core.registry.seen(s, ("127.0.0.1", 9000 + s), time.time(), hb)
    core.progress.t_first_s = core.clock.sim_s() - 7.0
    for k in range(3):
        core.rnd.k = k
        core.fusion.fold({s: m.StateReport(s, k, 10.0 + 3 * s + k, 20.0 - k, 30.0 - 4 * s - k, 10.0, 20.0, 25.0, 0)
                          for s in (1, 2, 3)}, k)
    core.totals.ul_ok, core.totals.moves = 9, 5
    core.totals.msgs_by_type["late_SWARM_STATE"] += 2
    core.totals.drops_by[("up", "SWARM_STATE")] += 1
    c.endpoint.stats.rx_by_type["SWARM_STATE"] += 9
    core.roster.located.add(3)
    core.evaluator.last_cell[1] = (4, 5)
    core.registry.sweep(time.time() + 10)  # all three time out...
    core.registry.seen(2, ("127.0.0.1", 9002), time.time() + 10, hb)  # ...and vehicle 2 rejoins
    core.uploader.start(1, [(50.0, 8.0, 10.0), (50.0001, 8.0, 10.0)], tag=(2, np.array([[1, 2], [3, 4]])))
    return c


def test_snapshot_restore_round_trip(mission):
    ep = MavEndpoint(("127.0.0.1", 0))
    try:
        c = _played(mission, ep)
        snap = json.loads(json.dumps(snapshot(c, 1000.0)))  # plain JSON data
        fresh = _coord(mission, ep)
        restored = restore(fresh, snap, 1000.0)
        again = snapshot(fresh, 1000.0)
        again["detours_in_flight"] = snap["detours_in_flight"]  # restarted later, once the vehicle is heard
        # the schedule continues on the wall clock: round k at the same wall time as before the crash
        assert abs(again.pop("t_first_wall_s") - snap.pop("t_first_wall_s")) < 0.05
        assert again == snap
        assert restored["round"] == 2 and restored["twin_slots_synced"] == 3 and restored["detours_in_flight"] == 1
        assert np.array_equal(fresh.core.fusion.twin.ring_pos, c.core.fusion.twin.ring_pos)
        assert fresh.core.fusion.gbest_d == c.core.fusion.gbest_d
        assert fresh.totals.msgs_by_type["late_SWARM_STATE"] == 2 and fresh.totals.drops_by[("up", "SWARM_STATE")] == 1
        # live vehicle 2 is confirmed by its next HEARTBEAT; lost 1 and 3 rejoin as after any loss
        hb = m.mav.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3)
        assert fresh.registry.seen(2, ("127.0.0.1", 9002), 1001.0, hb).kind == "readmitted"
        assert fresh.registry.seen(2, ("127.0.0.1", 9002), 1002.0, hb) is None
        assert fresh.registry.seen(1, ("127.0.0.1", 9001), 1001.0, hb).kind == "rejoined"
        assert fresh.lost_sysids() == {3}
    finally:
        ep.close()


def test_snapshot_encoder_text_is_the_snapshot_round_after_round(mission):
    """The journal's cached encoding (detours and events encoded once) reads back as ``snapshot``
    while detours start, end and are replaced, events are added and a restore swaps the list."""
    ep = MavEndpoint(("127.0.0.1", 0))
    try:
        c = _played(mission, ep)
        core, enc = c.core, SnapshotEncoder()

        def same(extra=None):
            snap, text = enc.encode(c, 1000.0, extra)
            want = {**snapshot(c, 1000.0), **(extra or {})}
            got, want = json.loads(text), json.loads(json.dumps(want))
            assert abs(got.pop("t_first_wall_s") - want.pop("t_first_wall_s")) < 0.05  # read off the live clock
            assert got == want
            assert {k: snap[k] for k in ("round", "t_wall_s")} == {"round": want["round"], "t_wall_s": 1000.0}

        same({"tlog_bytes": {"1.tlog": 12}})
        core.uploader.start(2, [(50.0, 8.5, 10.0)], tag=(3, np.array([[5, 6]])))  # a second detour
        core.registry.sweep(time.time() + 30)  # new vehicle events
        same()
        core.uploader.start(1, [(51.0, 8.0, 12.0)], tag=(4, np.array([[7, 8]])))  # replaces vehicle 1's
        core.uploader.cancel(2)
        same()
        core.roster.events = core.roster.events[:1]  # a restored (shorter, new) list
        same()
        core.uploader.cancel(1)
        same()
    finally:
        ep.close()


def test_store_commits_rounds_frames_and_resumes(tmp_path, mission):
    ep = MavEndpoint(("127.0.0.1", 0))
    store = JournalStore(tmp_path / "journal.sqlite", create=True)
    try:
        ledger = FrameLedger(ep)
        c = _played(mission, ledger)
        assert ledger.stats is ep.stats and ledger.address == ep.address  # the rest is the endpoint's
        ledger.send(1, m.to_gbest(1, 2, 1.0, 2.0, 3.0, 50.0, 8.0, np.array([1.0, 2.0])))  # unroutable: not noted
        assert ledger.take() == []
        store.put_meta("options", {"mode": "dt1"})
        for k in range(3):
            c.core.rnd.k = k
            store.commit(snapshot(c, 100.0 + k), {"round": k}, [("rx", 1, "SWARM_STATE", k, 100.0 + k)])
        store.add_resume({"n": 1})
        store.close()
        again = JournalStore(tmp_path / "journal.sqlite", create=False)
        assert again.last()["round"] == 2 and [h["round"] for h in again.history()] == [0, 1, 2]
        assert [f[3] for f in again.frames()] == [0, 1, 2] and again.meta("options") == {"mode": "dt1"}
        assert again.resumes() == [{"n": 1}]
        assert again.db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        again.close()
    finally:
        ep.close()


WRITER = textwrap.dedent("""
    import sys
    from gcs_mec.mec.journal import JournalStore
    store = JournalStore(sys.argv[1], create=True)
    k = 0
    while True:
        snap = {"schema": 1, "round": k, "t_wall_s": float(k), "pad": "x" * 4000}
        store.commit(snap, {"round": k}, [("rx", s, "SWARM_STATE", k, float(k)) for s in range(20)])
        if k == 5:  # the parent kills mid-commit once a few rounds are in
            print("go", flush=True)
        k += 1
""")


def test_a_commit_survives_kill_9_of_the_writer(tmp_path):
    path = tmp_path / "journal.sqlite"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "go"  # 6 rounds committed; the writer is in the 7th
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    db = sqlite3.connect(str(path))
    assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    k = json.loads(db.execute("SELECT snapshot FROM state").fetchone()[0])["round"]
    rounds = [r[0] for r in db.execute("SELECT round FROM rounds ORDER BY round")]
    per_round = {r: n for r, n in db.execute("SELECT committed, COUNT(*) FROM frames GROUP BY committed")}
    db.close()
    print(f"{k + 1} rounds committed before kill -9")
    assert k >= 5 and rounds == list(range(k + 1))  # every round up to the last commit, nothing torn
    assert per_round == {r: 20 for r in range(k + 1)}


def test_swarm_resume_refuses_another_command_line_and_a_finished_run(tmp_path):
    from gcs_mec.swarm.resume import SwarmJournal

    run_dir = tmp_path / "logs" / "r1"
    options = {"mode": "dt1", "n_agents": 5, "seed": 11, "run": 0, "speedup": 5.0, "tau": 0, "per": None,
               "no_latency": False, "vehicles_per_host": 25, "max_iterations": None, "listen": None}
    SwarmJournal(run_dir, options, resume=False).close()

    def resume(*args):
        cmd = [sys.executable, "-m", "gcs_mec", "--swarm", "5", "--speedup", "5", *args, "--resume", str(run_dir)]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=60)

    p = resume("--seed", "12")
    assert p.returncode == 2 and p.stderr.strip().endswith("seed was 11, now 12"), p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    (run_dir / "summary.json").write_text("{}")
    p = resume("--seed", "11")
    assert p.returncode == 2 and "that run ended, there is nothing to resume" in p.stderr, p.stderr
