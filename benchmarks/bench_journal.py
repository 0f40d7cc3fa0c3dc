"""Cost of the MEC's crash journal: one snapshot + SQLite (WAL) commit per round.

    python benchmarks/bench_journal.py [--agents 20] [--rounds 500] [--detours 0] [--waypoints 30]
        [--mission missions/paper_plant.toml]

Builds a real Coordinator (twins of ``--agents`` vehicles, tau 0, every vehicle admitted and
one vehicle event each, ``--detours`` uploads of ``--waypoints`` items in flight), then times
the commit as the MEC does after every round: ``SnapshotEncoder.encode`` +
``JournalStore.commit`` with one SWARM_STATE note per agent, and beside it the plain path
(``snapshot`` + ``json.dumps`` in the commit). Prints the median, p99 and max commit time (CPU
of the thread) of each and the snapshot size. ``--agents 1000 --detours 300`` is a
1,000-vehicle run's state. Asserts nothing (the tests are tests/gcs_mec/test_mec_journal.py).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from gcs_mec.mec.coordinator import Coordinator, CoordinatorConfig, MecClock
from gcs_mec.mec.endpoint import MavEndpoint
from gcs_mec.mec import messages as m
from gcs_mec.mec.journal import JournalStore, snapshot
from missions import builtin_mission, load_mission


def _coordinator(a, mission) -> tuple:
    ep = MavEndpoint(("127.0.0.1", 0))
    cfg = CoordinatorConfig(mode="dt1", sysids=tuple(range(1, a.agents + 1)), iteration_s=1.0, max_iterations=a.rounds,
                            threshold=0.9, radius_m=10.0, altitude_m=10.0)
    coord = Coordinator(mission, cfg, ep, MecClock(5.0))
    core = coord.core
    core.progress.t_first_s = 0.0
    hb = m.mav.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3)
    for s in cfg.sysids:
        if (ev := core.registry.seen(s, ("127.0.0.1", 9000 + s % 50000), time.time(), hb)) is not None:
            core.roster.events.append({"sysid": s, "event": ev.kind, "round": 0, "t_wall_s": round(ev.t_s, 3)})
    rng = np.random.default_rng(0)
    ext = np.asarray(mission.grid.extent_m, float)
    core.fusion.fold({s: m.StateReport(s, 0, *(rng.uniform(0, 1, 2) * ext), 10.0, 20.0, 25.0, 30.0, 0) for s in cfg.sysids}, 0)
    for s in cfg.sysids:
        core.roster.reported_cell[s] = core.evaluator.last_cell[s] = (int(rng.integers(100)), int(rng.integers(100)))
    for s in cfg.sysids[: a.detours]:
        items = [(49.0 + rng.uniform(0, 1e-3), 7.0 + rng.uniform(0, 1e-3), 10.0) for _ in range(a.waypoints)]
        core.uploader.start(s, items, tag=(0, rng.integers(0, 100, (a.waypoints, 2))))
    return ep, coord, cfg


def _time_commits(a, coord, cfg, store, encoder) -> tuple:
    times = []
    for k in range(a.rounds):
        coord.core.rnd.k = k
        t0 = time.thread_time()
        if encoder is None:
            snap, text = snapshot(coord, time.time()), None
        else:
            snap, text = encoder.encode(coord, time.time())
        store.commit(snap, {"round": k}, [("rx", s, "SWARM_STATE", k, 0.0) for s in cfg.sysids], *([text] if text else []))
        times.append(time.thread_time() - t0)
    return 1e3 * np.asarray(times), text or json.dumps(snap)


def _paths() -> list[tuple]:
    """The journal's encoder and the plain path (only the plain one in a tree before the encoder)."""
    try:
        from gcs_mec.mec.journal import SnapshotEncoder
    except ImportError:
        return [("snapshot + json.dumps", None)]
    return [("SnapshotEncoder", SnapshotEncoder()), ("snapshot + json.dumps", None)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=500)
    ap.add_argument("--detours", type=int, default=0, help="detour uploads in flight (at most --agents)")
    ap.add_argument("--waypoints", type=int, default=30, help="mission items per detour")
    ap.add_argument("--mission", default=str(builtin_mission("paper_plant")))
    a = ap.parse_args()
    ep, coord, cfg = _coordinator(a, load_mission(a.mission))
    with tempfile.TemporaryDirectory() as d:
        for name, encoder in _paths():
            store = JournalStore(Path(d) / f"journal_{encoder is None}.sqlite", create=True)
            ms, text = _time_commits(a, coord, cfg, store, encoder)
            store.close()
            print(f"{a.agents} agents, {a.detours} detours in flight, {a.rounds} rounds, {name}: commit median "
                  f"{np.median(ms):.2f} ms, p99 {np.quantile(ms, 0.99):.2f} ms, max {ms.max():.1f} ms CPU; "
                  f"snapshot {len(text) / 1024:.1f} KiB")
    ep.close()


if __name__ == "__main__":
    main()
