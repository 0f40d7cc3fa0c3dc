"""Run chunks of Monte Carlo runs on worker processes; rows come back as chunks finish.

Workers load the mission (and build the detour roadmap) once per process. Results do not
depend on the number of workers or the chunking (see ``rng.py``).
"""

from __future__ import annotations

import signal
from collections.abc import Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from functools import lru_cache


@lru_cache(maxsize=4)
def _mission(path: str, profile: str | None = None, overrides: tuple = ()):
    from missions import load_mission
    from missions.profiles import apply_profile, with_overrides

    m = apply_profile(load_mission(path), profile)
    return with_overrides(m, dict(overrides)) if overrides else m


def run_task(mission_path: str, mode: str, n_agents: int, tau: int, runs: list[int], seed: int,
             profile: str | None = None, overrides: tuple = (), **options) -> list[dict]:
    """One chunk: ``run_batch`` on the (cached) mission at ``mission_path`` with ``profile``
    (missions.profiles) and ``overrides`` ((dotted key, value) pairs) applied; ``options`` are
    ``run_batch``'s keyword options (``per``, ``small_fleet``)."""
    from gcs_mec.batch.engine import run_batch

    return run_batch(_mission(str(mission_path), profile, tuple(overrides)), mode, n_agents, tau, runs, seed, **options)


def chunk_tasks(configs: Iterable[tuple[str, int, int, list[int]]], chunk: int) -> list[tuple]:
    """Split (mode, n_agents, tau, runs) configurations into tasks of <= ``chunk`` runs,
    longest first (p2p cost grows with n^2) for a better load balance."""
    tasks = []
    for mode, n, tau, runs in configs:
        runs = list(runs)
        for i in range(0, len(runs), chunk):
            tasks.append((mode, n, tau, runs[i : i + chunk]))
    tasks.sort(key=lambda t: -(t[1] ** 2 if t[0] == "p2p" else 3 * t[1]) * len(t[3]))
    return tasks


def _ignore_sigint() -> None:
    """Worker initializer: Ctrl-C is handled by the parent, which stops the workers."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_parallel(mission_path: str, tasks: list[tuple], seed: int, workers: int = 1, profile: str | None = None,
                 overrides: tuple = (), **options) -> Iterator[list[dict]]:
    """Yield the rows of each task (mode, n_agents, tau, runs) as it finishes.

    ``workers == 1`` runs in this process. Closing the generator (or Ctrl-C) cancels the
    tasks not started yet.
    """
    if workers <= 1 or len(tasks) <= 1:
        for mode, n, tau, runs in tasks:
            yield run_task(mission_path, mode, n, tau, runs, seed, profile, overrides, **options)
        return
    pool = ProcessPoolExecutor(max_workers=workers, initializer=_ignore_sigint)
    pending: set = set()
    try:
        pending = {pool.submit(run_task, mission_path, m, n, tau, r, seed, profile, overrides, **options)
                   for m, n, tau, r in tasks}
        while pending:
            ready, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in ready:
                yield f.result()
    finally:
        if pending:  # interrupted or closed early: drop queued chunks, stop our workers
            for f in pending:
                f.cancel()
            procs = list(getattr(pool, "_processes", {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for proc in procs:
                proc.terminate()
            for proc in procs:
                proc.join(timeout=5)
        else:
            pool.shutdown(wait=True)
