"""``--swarm`` crash journal and ``--resume RUN_DIR``: the session's glue to ``gcs_mec.mec.journal``.

:class:`SwarmJournal` opens ``<run>/journal.sqlite`` (new run) or re-opens it (resume: the
same command line, checked against the journaled options). It commits the coordinator's
state after every round (``on_status`` hook, the tlogs flushed first), and on resume:

- cuts each tlog back to its committed length (the uncommitted tail, possibly a torn frame,
  is kept beside it as ``<sysid>.tlog.uncommitted-<n>``);
- re-attaches the link emulator and the vehicle hosts the dead MEC left running (same
  ports, same Zenoh endpoints; they are adopted by pid, see :class:`AdoptedChild`);
- restores the coordinator and continues at the round slot the vehicles are in now.
"""

from __future__ import annotations

import logging
import math
import signal
import subprocess
import time
from dataclasses import asdict
from pathlib import Path

from gcs_mec.mec.journal import (FrameLedger, JournalError, JournalStore, SnapshotEncoder, cut_tlogs, restart_detour,
                                 restore, tlog_sizes)

log = logging.getLogger(__name__)

JOURNAL_NAME = "journal.sqlite"
# the options a resumed run must share with the original (the same command line)
SAME_OPTIONS = ("mode", "n_agents", "seed", "run", "speedup", "tau", "per", "no_latency", "vehicles_per_host",
                "max_iterations", "listen", "threshold")


class AdoptedChild:
    """A child of an earlier MEC of this run, driven like a ``subprocess.Popen`` (psutil)."""

    def __init__(self, pid: int, create_time: float) -> None:
        import psutil

        self.pid = int(pid)
        self.returncode: int | None = None
        try:
            self._p = psutil.Process(self.pid)
            if abs(self._p.create_time() - create_time) > 0.01:
                self._p = None  # the pid was reused
        except psutil.Error:
            self._p = None

    def poll(self) -> int | None:
        import psutil

        try:
            alive = self._p is not None and self._p.is_running() and self._p.status() != psutil.STATUS_ZOMBIE
        except psutil.Error:
            alive = False
        if not alive and self.returncode is None:
            self.returncode = -1  # not our child: its exit status is not ours to read
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                self._p.send_signal(sig)
            except Exception:  # noqa: BLE001 - gone meanwhile
                raise ProcessLookupError(self.pid) from None

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def wait(self, timeout: float | None = None) -> int:
        import psutil

        if self.poll() is None:
            try:
                self._p.wait(timeout)
            except psutil.TimeoutExpired:
                raise subprocess.TimeoutExpired(str(self.pid), timeout) from None
            except psutil.Error:
                pass
        return self.poll() if self.poll() is not None else -1


class SwarmJournal:
    """The journal of one ``--swarm`` run folder (see module docstring)."""

    def __init__(self, run_dir: Path, options: dict, resume: bool, cut: bool = True) -> None:
        self.run_dir = Path(run_dir)
        self.resuming = bool(resume)
        self.store = JournalStore(self.run_dir / JOURNAL_NAME, create=not resume)
        self.last = self.store.last() if resume else None
        self.resume_n = len(self.store.resumes()) + 1 if resume else 0
        self.record: dict | None = None
        self.coord = self.tlog = self.ledger = None
        self._user_status = None
        self._pending_detours: list[dict] = []
        self._encoder = SnapshotEncoder()  # the per-round snapshot's JSON, unchanged parts encoded once
        if resume:
            saved = self.store.meta("options")
            if saved is None:
                raise JournalError(f"{self.store.path} has no run options: not a --swarm journal")
            diff = [k for k in SAME_OPTIONS if saved.get(k) != options.get(k)]
            if diff:
                k = diff[0]
                raise JournalError(f"--resume needs the run's own command line: {k} was {saved.get(k)!r}, "
                                   f"now {options.get(k)!r}")
            if cut:
                self._cut_tlogs()
        else:
            self.store.put_meta("options", options)

    # ------------------------------------------------------------------ children
    def stack(self) -> dict | None:
        """The journaled StackConfig fields (ports, folders) of the run being resumed."""
        return self.store.meta("stack") if self.resuming else None

    def save_stack(self, stack) -> None:
        d = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(stack).items() if k != "secret_env"}
        self.store.put_meta("stack", d)  # never the signing key

    def save_children(self, orch) -> None:
        import psutil

        kids = []
        for name, proc, _ in orch.children:
            try:
                kids.append([name, proc.pid, psutil.Process(proc.pid).create_time()])
            except psutil.Error:
                pass
        self.store.put_meta("children", {"pgid": orch.pgid, "procs": kids})

    def adopt(self, orch) -> None:
        """Re-attach the emulator and hosts the dead MEC left (JournalError if they have gone)."""
        kids = self.store.meta("children") or {"procs": []}
        for name, pid, created in kids["procs"]:
            child = AdoptedChild(pid, created)
            if child.poll() is not None and not name.startswith("vehicles_"):
                raise JournalError(f"{name} (pid {pid}) of this run has exited (orphan time-out?); "
                                   "the run cannot be resumed")
            orch.children.append((name, child, open(orch.cfg.proc_dir / f"{name}.log", "ab")))
        orch.pgid = kids.get("pgid")
        orch.read_ports()
        log.info("re-attached %d processes of run %s", len(kids["procs"]), self.run_dir.name)

    def rrd_path(self) -> Path:
        return self.run_dir / ("run.rrd" if not self.resuming else f"run.resume-{self.resume_n}.rrd")

    # ------------------------------------------------------------------ tlogs
    def _cut_tlogs(self) -> None:
        cut_tlogs(self.run_dir / "tlog", (self.last or {}).get("tlog_bytes", {}), self.resume_n)

    # ------------------------------------------------------------------ rounds
    def wrap_endpoint(self, endpoint) -> FrameLedger:
        self.ledger = FrameLedger(endpoint)
        return self.ledger

    def attach(self, coord, tlog) -> int:
        """Hook the per-round commit into ``coord``; on resume restore it. Returns the first round to run."""
        self.coord, self.tlog = coord, tlog
        self._user_status, coord.on_status = coord.on_status, self._on_round
        if self.last is None:
            return 0
        now = time.time()
        restored = restore(coord, self.last, now)
        coord.history = self.store.history()
        self._pending_detours = list(self.last["detours_in_flight"])
        T = coord.cfg.iteration_s
        nxt = self.last["round"] + 1
        slot = nxt
        if self.last["t_first_wall_s"] is not None:
            slot = max(nxt, int(math.floor((now - self.last["t_first_wall_s"]) * coord.clock.speedup / T)))
        self.record = {"n": self.resume_n, "last_committed_round": self.last["round"], "resumed_at_round": slot,
                       "rounds_missed": slot - nxt, "gap_wall_s": round(now - self.last["t_wall_s"], 3),
                       "t_wall_s": round(now, 3), "restored": restored, "readmitted": []}
        self.store.add_resume(self.record)
        log.info("resumed after round %d at round %d: %d rounds missed, %.1f s (restored %s)", self.last["round"], slot,
                 slot - nxt, now - self.last["t_wall_s"], restored)
        return slot

    def _on_round(self, status: dict) -> None:
        coord = self.coord
        for d in [d for d in self._pending_detours if d["sysid"] in coord.endpoint.addr_of]:
            self._pending_detours.remove(d)  # heard again: fly it (if it still fits, the brain decides)
            restart_detour(coord, d)
        self.tlog.flush()  # every frame the journal notes is in the tlogs first
        snap, text = self._encoder.encode(coord, time.time(), {"tlog_bytes": tlog_sizes(self.tlog)})
        self.store.commit(snap, status, self.ledger.take() if self.ledger is not None else [], text)
        if self._user_status is not None:
            self._user_status(status)

    def summary(self) -> list[dict]:
        """Every resume of this run folder, with the vehicles re-admitted after it."""
        out = self.store.resumes()
        events = self.coord.vehicle_events if self.coord is not None else []
        for r in out:
            if r is not None and r.get("n") == self.resume_n:
                r["readmitted"] = [{"sysid": e["sysid"], "round": e["round"],
                                    "after_s": round(e["t_wall_s"] - r["t_wall_s"], 3)}
                                   for e in events if e["event"] == "readmitted" and e["t_wall_s"] >= r["t_wall_s"]]
                self.store.update_resume(r["n"], r)
        return out

    def close(self) -> None:
        self.store.close()


def check_resumable(run_dir: Path, options: dict) -> None:
    """Before anything starts: JournalError unless ``run_dir`` holds a journal of this command
    line, its run never ended (no summary.json) and its emulator is still running."""
    run_dir = Path(run_dir)
    if (run_dir / "summary.json").exists():
        raise JournalError(f"{run_dir} has a summary.json: that run ended, there is nothing to resume")
    if not (run_dir / JOURNAL_NAME).is_file():
        raise JournalError(f"no {JOURNAL_NAME} in {run_dir}: not a run folder of this MEC")
    j = SwarmJournal(run_dir, options, resume=True, cut=False)
    try:
        kids = j.store.meta("children") or {"procs": []}
        for name, pid, created in kids["procs"]:
            if not name.startswith("vehicles_") and AdoptedChild(pid, created).poll() is not None:
                raise JournalError(f"the {name} of {run_dir.name} (pid {pid}) has exited, after its orphan time-out; "
                                   "the run cannot be resumed")
    finally:
        j.close()


def options_of(opts) -> dict:
    """The journaled form of SessionOptions (plain values, no mission object, no key)."""
    return {"mode": opts.mode, "n_agents": opts.n_agents, "seed": opts.seed, "run": opts.run, "speedup": opts.speedup,
            "tau": opts.tau, "per": opts.per, "no_latency": opts.no_latency, "vehicles_per_host": opts.vehicles_per_host,
            "max_iterations": opts.max_iterations, "listen": opts.listen, "mission": str(opts.mission.path),
            "profile": opts.profile, "threshold": opts.threshold}


__all__ = ["AdoptedChild", "JournalError", "SwarmJournal", "check_resumable", "options_of"]
