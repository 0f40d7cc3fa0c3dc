"""Worker pools of the batch engine: a shared pool (the study's sweeps) gives the rows of one
process, starts its workers once and is stopped when its block ends or a sweep is interrupted."""

from gcs_mec.batch import parallel
from mission_helpers import write_tiny_mission


def _rows(chunks):
    rows = [r for chunk in chunks for r in chunk]
    for r in rows:
        r.pop("wall_s")
    return sorted(rows, key=lambda r: (r["mode"], r["n_agents"], r["run"]))


def test_shared_pool_same_rows_one_pool(tmp_path):
    mission = str(write_tiny_mission(tmp_path, max_it=30))
    tasks = parallel.chunk_tasks([("dt1", 5, 0, range(4)), ("rw1", 3, 0, range(4))], 2)
    alone = _rows(parallel.run_parallel(mission, tasks, 7, workers=1))
    with parallel.shared_workers(2):
        pool = parallel._SHARED[2]
        first = _rows(parallel.run_parallel(mission, tasks, 7, workers=2))
        procs = dict(pool._processes)
        second = _rows(parallel.run_parallel(mission, tasks, 7, workers=2))
        assert parallel._SHARED[2] is pool and dict(pool._processes) == procs  # the same workers ran both
    assert first == alone and second == alone and len(alone) == 8
    assert 2 not in parallel._SHARED and procs and not any(p.is_alive() for p in procs.values())


def test_interrupted_sweep_stops_the_shared_pool(tmp_path):
    mission = str(write_tiny_mission(tmp_path, max_it=30))
    tasks = parallel.chunk_tasks([("dt1", 5, 0, range(6))], 1)
    with parallel.shared_workers(2):
        pool = parallel._SHARED[2]
        gen = parallel.run_parallel(mission, tasks, 7, workers=2)
        next(gen)
        procs = dict(pool._processes)
        gen.close()  # closed early: queued chunks dropped, the pool's workers stopped, the pool forgotten
        assert 2 not in parallel._SHARED and not any(p.is_alive() for p in procs.values())
        again = _rows(parallel.run_parallel(mission, tasks, 7, workers=2))  # a pool of its own
    assert len(again) == 6
