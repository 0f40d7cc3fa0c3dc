"""CPU of the MEC's per-round work besides the endpoint, in process, at a swarm's size.

    python benchmarks/bench_mec_round.py [--vehicles 1000] [--rounds 60] [--records 10000] [--queries 300]

Three pieces of a ``--swarm`` round (thread CPU time; the machine is shared, CPU time is what
a free core would take):

- ``log_round``: the recorder's vehicles, trails, gbest and plots of one round, ``--vehicles``
  moving vehicles, at the first and at the last of ``--rounds`` rounds (the trails grow to 200
  points);
- the emulator's packet records: ``--records`` a round in batches of 500 (columns, as
  ``link/packets`` brings them), counted (``RunTotals.count_records``) and buffered for Rerun
  (``RunRecorder.add_packets``), then written (``flush_packets``); us per record;
- the detour planner on the paper plant: ``--queries`` lone ``plan`` calls between free cells
  (empty result cache), as the MEC plans one SWARM_ASSIST_REQUEST at a time, on the numpy
  reference and with the compiled kernels loaded (``warm_planner_kernels``, as ``--swarm``
  does while its children start); ms per query, the waypoints compared.

The journal's round commit is ``benchmarks/bench_journal.py --agents 1000 --detours 300``, the
endpoint's receive path ``benchmarks/bench_mec_ingest.py``. Asserts nothing.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from gcs_mec.mec.support import RunTotals
from gcs_mec.recording.rerun_log import RunRecorder
from link_emulator.emulator.packets import FIELDS, rows_of
from missions import builtin_mission, load_mission

MSGS = (("SWARM_STATE", "up"), ("SWARM_GBEST", "down"), ("HEARTBEAT", "up"), ("GLOBAL_POSITION_INT", "up"))


def _log_rounds(a, mission, tmp: Path) -> tuple[float, float]:
    rec = RunRecorder(tmp / "rounds.rrd", mission, "bench", compact=False)
    rng = np.random.default_rng(0)
    sysids, ext = list(range(1, a.vehicles + 1)), np.asarray(mission.grid.extent_m, float)
    pos = rng.uniform(0.0, 1.0, (a.vehicles, 2)) * ext
    ms = []
    for k in range(a.rounds):
        pos = np.clip(pos + rng.normal(0.0, 2.0, pos.shape), 0.0, ext)
        counters = {"ul_tx": k, "ul_ok": k, "dl_tx": k, "dl_ok": k, "conv_share": 0.5}
        t0 = time.thread_time()
        rec.log_round(k, float(k), sysids, pos, rng.random(a.vehicles) < 0.5, pos[0], pos[1], counters)
        ms.append(1e3 * (time.thread_time() - t0))
    rec.close()
    return float(np.mean(ms[:5])), float(np.mean(ms[-5:]))


def _records(a, mission, tmp: Path) -> float:
    rec = RunRecorder(tmp / "packets.rrd", mission, "bench", compact=False)
    rng = np.random.default_rng(1)
    t_wall = 1.7e9
    rec.clock.anchor(0.0, t_wall)
    rec.clock.anchor(1.0, t_wall + 1.0)
    totals, cpu, n = RunTotals(), 0.0, 0
    for k in range(5):
        for j in range(0, a.records, 500):
            rows = []
            for i in range(j, min(j + 500, a.records)):
                msg, direction = MSGS[i % 4]
                ok = bool(rng.random() > 0.1)
                rows.append((t_wall + k + i * 1e-5, direction, i % a.vehicles + 1, None, msg, ok, 0.01 if ok else None,
                             60, 0.1, None))
            cols = {**{name: list(c) for name, c in zip(FIELDS, zip(*rows))}, "n": len(rows)}
            t0 = time.thread_time()
            if hasattr(totals, "count_records"):
                totals.count_records(cols)
                rec.add_packets(cols, k)
            else:  # a tree before the columns (row dicts, as its coordinator drained them), for comparison
                for r in rows_of(cols):
                    totals.count_record(r)
                    rec.add_packet(r, k, None)
            cpu += time.thread_time() - t0
            n += len(rows)
        t0 = time.thread_time()
        rec.flush_packets()
        cpu += time.thread_time() - t0
    rec.close()
    return 1e6 * cpu / n


def _planner(a, mission) -> tuple[float, float, bool]:
    from gcs_mec import _planner_jit as pj
    from gcs_mec.planner import make_planner
    from gcs_mec.planner_cache import ResultCache

    planner = make_planner(mission.grid, mission.config.planner, v_max_cells=mission.v_max_cells)
    free = np.argwhere(~mission.grid.occupied)[:, ::-1]
    rng = np.random.default_rng(2)
    queries = [(free[rng.integers(len(free))], free[rng.integers(len(free))]) for _ in range(a.queries)]

    def lone() -> tuple[float, list]:
        planner._cache = ResultCache(4096)  # every query a miss, as new requests are
        t0 = time.thread_time()
        out = [planner.plan(s, g) for s, g in queries]
        return 1e3 * (time.thread_time() - t0) / len(queries), out

    numpy_ms, ref = (lone() if not pj.loaded() else (float("nan"), None))
    try:
        from gcs_mec.mec.runtime import warm_planner_kernels
    except ImportError:  # a tree before it: the batch that loads the kernels
        def warm_planner_kernels(p, grid):
            p.plan_many(free[: pj.MIN_REQUESTS], free[::-1][: pj.MIN_REQUESTS])
    warm_planner_kernels(planner, mission.grid)
    kernel_ms, got = lone()
    same = ref is None or all((x is None and y is None) or (x is not None and y is not None and np.array_equal(x, y))
                              for x, y in zip(ref, got))
    return numpy_ms, kernel_ms, same


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=1000)
    ap.add_argument("--rounds", type=int, default=60)
    ap.add_argument("--records", type=int, default=10000, help="packet records a round")
    ap.add_argument("--queries", type=int, default=300, help="lone detour queries")
    a = ap.parse_args()
    mission = load_mission(builtin_mission("paper_plant"))
    with tempfile.TemporaryDirectory() as d:
        first, last = _log_rounds(a, mission, Path(d))
        print(f"log_round, {a.vehicles} vehicles: {first:.1f} ms a round at rounds 0-4, {last:.1f} ms at rounds "
              f"{a.rounds - 5}-{a.rounds - 1}")
        print(f"packet records: {_records(a, mission, Path(d)):.2f} us CPU a record (counted, buffered, written)")
    numpy_ms, kernel_ms, same = _planner(a, mission)
    print(f"detour planner, lone queries: numpy {numpy_ms:.3f} ms, kernels loaded {kernel_ms:.3f} ms a query "
          f"(waypoints {'the same' if same else 'DIFFER'})")


if __name__ == "__main__":
    main()
