"""Pieces of the MEC runtime that ``--swarm`` (gcs_mec.swarm.session) and ``serve``
(gcs_mec.external.server, gcs_mec.mec.standalone) share: the run folder (run id, ``mec.log``,
``summary.json``), the GCS heartbeat, the summary's endpoint, vehicle and process sections,
the detour planner wrapper and the detour (WPL) files.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np

from gcs_mec.recording.runlog import attach_run_log, detach_run_log, new_run_dir

from . import messages as m
from .flood import flood_summary

log = logging.getLogger(__name__)

__all__ = ["Heartbeat", "Planner", "PlannerUnavailable", "RunFolder", "endpoint_summary", "process_usage", "vehicles_summary",
           "warm_planner_kernels", "warm_segment_kernel", "write_detour_file", "write_json"]


class RunFolder:
    """A run's folder ``<log_dir>/<run_id>``: a new run id (``<label>_<UTC time>``, see
    ``gcs_mec.recording.runlog.new_run_dir``) unless ``run_id`` is given, the ``mec.log``
    handler from now on, and ``summary.json`` written at :meth:`finish`."""

    def __init__(self, log_dir: str | Path, run_id: str | None, label: str):
        if run_id:
            self.run_id, self.path = run_id, Path(log_dir) / run_id
        else:
            self.run_id, self.path = new_run_dir(log_dir, label)
        self._log = attach_run_log(self.path)

    def finish(self, summary: dict) -> None:
        """Write ``summary.json`` and stop logging into the folder."""
        try:
            write_json(self.path / "summary.json", summary)
        finally:
            detach_run_log(self._log)


class Heartbeat:
    """The GCS HEARTBEAT (MAVLink's ground-station presence), at most once per ``period_s`` of
    the caller's clock: sans-IO, ``beat(now_s, send, sysids)`` sends when it is due."""

    def __init__(self, period_s: float = 1.0):
        self.period_s = float(period_s)
        self.next_s = -float("inf")

    def due(self, now_s: float) -> bool:
        """True (and the next beat scheduled) when a heartbeat is due at ``now_s``."""
        if now_s < self.next_s:
            return False
        self.next_s = now_s + self.period_s
        return True

    def beat(self, now_s: float, send: Callable, sysids) -> bool:
        """Send a HEARTBEAT to every one of ``sysids`` when due; returns whether it was."""
        if not self.due(now_s):
            return False
        for s in sysids:
            send(s, m.to_heartbeat())
        return True


def _jsonable(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` (numpy scalars and arrays allowed) as indented JSON, atomically (tmp + rename)."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=_jsonable) + "\n")
    tmp.replace(path)


def endpoint_summary(endpoint) -> dict:
    """summary.json's ``mec_endpoint``: the MEC endpoint's frame counters and rate limiting."""
    st = endpoint.stats
    return {"rx_frames": st.rx_frames, "tx_frames": st.tx_frames, "bad_datagrams": st.bad_datagrams,
            "rejected_frames": st.rejected_frames, "rejected_by_reason": dict(sorted(st.rejected_by_reason.items())),
            "rx_by_type": dict(sorted(st.rx_by_type.items())), "tx_by_type": dict(sorted(st.tx_by_type.items())),
            "rate_limit": flood_summary(endpoint.flood)}


def vehicles_summary(registry) -> dict:
    """summary.json's ``vehicles``: every admitted system's kind, joins, time-outs and liveness."""
    return {str(r.sysid): {"kind": r.kind, "joins": r.joins, "timeouts": r.timeouts, "alive": r.alive}
            for r in registry.records.values()}


def write_detour_file(detour_dir: Path, mission, sysid: int, round_: int, items) -> None:
    """``<detour_dir>/<sysid>_<round>.waypoints`` (QGC WPL 110 through pymavlink's mavwp);
    ``items`` are (lat_deg, lon_deg, rel_alt_m). A write failure is logged, never raised."""
    from gcs_mec.recording.wpl import write_wpl

    o = mission.config.geodetic_origin
    try:
        write_wpl(Path(detour_dir) / f"{sysid}_{round_}.waypoints", (o.lat_deg, o.lon_deg, o.alt_m), list(items))
    except OSError as exc:
        log.warning("cannot write detour file: %s", exc)


def process_usage(pid: int | None = None) -> dict:
    """CPU seconds, CPU share of its lifetime and RSS of process ``pid`` (None: this one), by psutil."""
    import psutil

    p = psutil.Process(pid)
    t = p.cpu_times()
    cpu, age = t.user + t.system, max(time.time() - p.create_time(), 1e-9)
    return {"pid": p.pid, "cpu_s": round(cpu, 3), "cpu_percent": round(100.0 * cpu / age, 1),
            "rss_mb": round(p.memory_info().rss / 2**20, 1)}


def warm_segment_kernel(grid) -> None:
    """Load the compiled segment test (uav_firmware_sim.brain._jit) that a detour query's first
    start-link checks run: numba's import and kernel load cost about 0.3 s of CPU from numba's
    cache and 1.3 s without one, which the first query would otherwise pay in the MEC's round
    loop (seconds of wall time under load: rounds skipped). Pure call, result unused."""
    from uav_firmware_sim.brain import _jit
    from uav_firmware_sim.brain.validation import segment_blocked

    if _jit.enabled():
        a = np.zeros((_jit.MIN_SEGMENTS, 2))
        segment_blocked(grid, a, a + 1.0)


def warm_planner_kernels(planner, grid) -> None:
    """Load the planner's compiled kernels (gcs_mec._planner_jit / _incremental_jit) before the
    rounds. A lone query stays on the numpy reference until they are loaded, and the MEC plans
    one detour per SWARM_ASSIST_REQUEST: once loaded every query runs on them, about 3x less CPU
    per detour on the MEC's main thread, the same waypoints bit for bit
    (tests/gcs_mec/test_planner_jit.py). One batch of ``MIN_REQUESTS`` queries between far-apart
    free cells loads them; answers are pure functions of (start, goal), so the ones now in the
    planner's cache change no later answer."""
    from gcs_mec import _planner_jit as pj

    if not (getattr(planner, "compiled", False) and pj.AVAILABLE and hasattr(planner, "plan_many")):
        return
    cells = np.argwhere(~grid.occupied)[:, ::-1].astype(np.int64)
    if len(cells) >= 2 * pj.MIN_REQUESTS:
        planner.plan_many(cells[:pj.MIN_REQUESTS], cells[::-1][:pj.MIN_REQUESTS])


class PlannerUnavailable(RuntimeError):
    """The detour planner could not be built (the error is reported at the first query)."""


class Planner:
    """The planner the mission's ``planner.roadmap`` selects (``gcs_mec.planner.make_planner``),
    built once: in a background thread started now (``background=True``: ``--swarm`` builds the
    roadmap while its children start) or at the first query (``serve``: only if a vehicle ever
    asks for a detour). ``warm_kernels`` (background builds only): then load the planner's
    compiled kernels (:func:`warm_planner_kernels`): ``--swarm`` in real time, whose rounds never
    wait for the planner. Not in lockstep: there the first detour waits for the build, and the
    kernels' first compilation without numba's cache (~6 CPU-s) would stall the round while
    the vehicles' frames fill the socket."""

    def __init__(self, mission, *, background: bool, warm_kernels: bool = False):
        self.mission = mission
        self.warm_kernels = bool(warm_kernels and background)
        self._planner = None
        self._error: BaseException | None = None
        self._thread = None
        if background:
            self._thread = threading.Thread(target=self._build, name="roadmap", daemon=True)
            self._thread.start()

    def _build(self) -> None:
        try:
            from gcs_mec.planner import make_planner

            ms = self.mission
            planner = make_planner(ms.grid, ms.config.planner, v_max_cells=ms.v_max_cells)
            warm_segment_kernel(ms.grid)
            if self.warm_kernels:  # off the round loop, while the children start
                warm_planner_kernels(planner, ms.grid)
            self._planner = planner
        except Exception as exc:  # reported at the first query
            self._error = exc

    def ready(self) -> bool:
        """Whether a query answers without waiting for the background build (the real-time
        rounds of gcs_mec.mec.rounds never wait for it; a build on demand counts as ready)."""
        return self._thread is None or not self._thread.is_alive()

    def join(self, timeout_s: float | None) -> None:
        """Wait up to ``timeout_s`` (None: until done) for a background build (never leave OMPL
        running at exit)."""
        if self._thread is not None:
            self._thread.join(timeout_s)

    def plan(self, start_cell, goal_cell):
        if self._thread is not None:
            self._thread.join()
        elif self._planner is None and self._error is None:
            self._build()
        if self._planner is None:
            raise PlannerUnavailable(f"detour planner unavailable: {self._error}")
        return self._planner.plan(start_cell, goal_cell)
