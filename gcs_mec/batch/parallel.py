"""Run chunks of Monte Carlo runs on worker processes or a Dask cluster; rows come back as chunks finish.

Workers load the mission (and build the detour roadmap) once per process. Results do not
depend on the number of workers, the chunking or the engine (see ``rng.py``). With
``cluster=ADDRESS`` the chunks go to an existing Dask distributed scheduler (the
``cluster`` extra); its workers need this package and the mission file at the same path
(a shared file system, as on SLURM; see docs/distributed.md).
"""

from __future__ import annotations

import signal
from collections.abc import Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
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


class ClusterError(RuntimeError):
    """The Dask scheduler cannot be reached (or ``distributed`` is not installed)."""


def run_parallel(mission_path: str, tasks: list[tuple], seed: int, workers: int = 1, profile: str | None = None,
                 overrides: tuple = (), cluster: str | None = None, **options) -> Iterator[list[dict]]:
    """Yield the rows of each task (mode, n_agents, tau, runs) as it finishes.

    ``workers == 1`` runs in this process; ``cluster`` (a Dask scheduler address) runs on
    that cluster's workers instead. Closing the generator (or Ctrl-C) cancels the tasks not
    started yet.
    """
    if cluster is not None:
        yield from _run_on_cluster(mission_path, tasks, seed, cluster, profile, overrides, options)
        return
    if workers <= 1 or len(tasks) <= 1:
        for mode, n, tau, runs in tasks:
            yield run_task(mission_path, mode, n, tau, runs, seed, profile, overrides, **options)
        return
    shared = _SHARED.get(workers)
    pool = shared if shared is not None else ProcessPoolExecutor(max_workers=workers, initializer=_ignore_sigint)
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
            if shared is not None:
                _SHARED.pop(workers, None)
            _stop(pool)
        elif shared is None:
            pool.shutdown(wait=True)


_SHARED: dict = {}  # workers -> the pool of an open ``shared_workers`` block


@contextmanager
def shared_workers(workers: int) -> Iterator[None]:
    """Inside the block, every local ``run_parallel`` with ``workers`` processes uses one pool:
    the workers start once (imports, compiled kernels, the mission and its roadmap) and keep
    their caches of pure functions (planner links, Trap memo) from one grid to the next (the
    study's three sweeps). Results do not change; the pool stops when the block ends."""
    if workers <= 1 or workers in _SHARED:
        yield
        return
    pool = ProcessPoolExecutor(max_workers=workers, initializer=_ignore_sigint)
    _SHARED[workers] = pool
    try:
        yield
    finally:
        if _SHARED.get(workers) is pool:
            del _SHARED[workers]
            pool.shutdown(wait=True)


def _stop(pool: ProcessPoolExecutor) -> None:
    """Drop queued chunks and terminate the pool's processes.

    The pool's manager thread reaps the workers too (``waitpid``); joining it before our own
    joins keeps a worker it has just reaped, but not yet marked, from reading as alive."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    manager = getattr(pool, "_executor_manager_thread", None)
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        proc.terminate()
    if manager is not None:
        manager.join(timeout=5)
    for proc in procs:
        proc.join(timeout=5)


def connect_cluster(address: str, timeout_s: float = 10.0):
    """A ``distributed.Client`` on ``address``; ``ClusterError`` (one line) when it fails."""
    try:
        from distributed import Client
    except ImportError:
        raise ClusterError("--cluster needs Dask distributed: pip install 'swarm-dt-sitl[cluster]'") from None
    try:
        return Client(address, timeout=f"{timeout_s}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ClusterError(f"cannot reach the Dask scheduler at {address}: {str(exc).splitlines()[0]}") from None


def _run_on_cluster(mission_path: str, tasks: list[tuple], seed: int, address: str, profile: str | None,
                    overrides: tuple, options: dict) -> Iterator[list[dict]]:
    """One Dask task per chunk (``pure=False``: a resumed sweep recomputes nothing it skipped)."""
    from distributed import as_completed

    client = connect_cluster(address)
    futures = []
    try:
        futures = [client.submit(run_task, mission_path, m, n, tau, r, seed, profile, overrides, pure=False, **options)
                   for m, n, tau, r in tasks]
        for fut in as_completed(futures, loop=client.loop):
            yield fut.result()
    finally:
        pending = [f for f in futures if not f.done()]
        if pending:
            client.cancel(pending)
        client.close()
