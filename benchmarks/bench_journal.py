"""Cost of the MEC's crash journal: one snapshot + SQLite (WAL) commit per round.

    python benchmarks/bench_journal.py [--agents 20] [--rounds 500] [--mission missions/paper_plant.toml]

Builds a real Coordinator (twins of ``--agents`` vehicles, tau 0), then times
``snapshot`` + ``JournalStore.commit`` with one SWARM_STATE note per agent, as the MEC does
after every round. Prints the median, p99 and max commit time and the snapshot size.
Asserts nothing (the tests are tests/gcs_mec/test_mec_journal.py).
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
from gcs_mec.mec.journal import JournalStore, snapshot
from missions import builtin_mission, load_mission


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=500)
    ap.add_argument("--mission", default=str(builtin_mission("paper_plant")))
    a = ap.parse_args()
    mission = load_mission(a.mission)
    ep = MavEndpoint(("127.0.0.1", 0))
    cfg = CoordinatorConfig(mode="dt1", sysids=tuple(range(1, a.agents + 1)), iteration_s=1.0, max_iterations=a.rounds,
                            threshold=0.9, radius_m=10.0, altitude_m=10.0)
    coord = Coordinator(mission, cfg, ep, MecClock(5.0))
    coord.core.progress.t_first_s = 0.0
    with tempfile.TemporaryDirectory() as d:
        store = JournalStore(Path(d) / "journal.sqlite", create=True)
        times = []
        for k in range(a.rounds):
            coord.core.rnd.k = k
            t0 = time.perf_counter()
            snap = snapshot(coord, time.time())
            store.commit(snap, {"round": k}, [("rx", s, "SWARM_STATE", k, 0.0) for s in cfg.sysids])
            times.append(time.perf_counter() - t0)
        store.close()
    ms = 1e3 * np.asarray(times)
    print(f"{a.agents} agents, {a.rounds} rounds: commit median {np.median(ms):.2f} ms, p99 {np.quantile(ms, 0.99):.2f} ms, "
          f"max {ms.max():.1f} ms; snapshot {len(json.dumps(snap)) / 1024:.1f} KiB")
    ep.close()


if __name__ == "__main__":
    main()
