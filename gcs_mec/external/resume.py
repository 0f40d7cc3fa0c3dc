"""``serve`` crash journal and ``serve --resume RUN_DIR`` (docs/faults.md, "The MEC crashes").

``<run>/journal.sqlite`` (``gcs_mec.mec.journal``: SQLite, WAL) gets one commit per external
iteration (a loop pass that produced observations): the shared twin, every agent's brain
state and generator, the observations, the registry and the endpoint's counters, after the
tlogs are flushed. On resume the tlogs are cut back to the last commit, the state is put
back, and each vehicle's agent gets its journaled brain when the vehicle's HEARTBEAT
re-creates it: the vehicle is re-engaged from where it is now and guided on.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from gcs_mec.mec.journal import (JournalError, JournalStore, cut_tlogs, serve_restore, serve_restore_agent,
                                 serve_snapshot, tlog_sizes)

log = logging.getLogger(__name__)


class ServeJournal:
    def __init__(self, run_dir: Path, resume: bool) -> None:
        run_dir = Path(run_dir)
        if resume and (run_dir / "summary.json").exists():
            raise JournalError(f"{run_dir} has a summary.json: that serve run ended, there is nothing to resume")
        self.store = JournalStore(run_dir / "journal.sqlite", create=not resume)
        self.last = self.store.last() if resume else None
        self.n = len(self.store.resumes()) + 1 if resume else 0
        self.pending: dict[int, dict] = {}
        self.record: dict | None = None
        if self.last is not None:
            cut_tlogs(run_dir / "tlog", self.last.get("tlog_bytes", {}), self.n)

    def restore(self, fleet, registry, endpoint, now_s: float) -> None:
        """After the fleet is built: the journaled state back (registry clock ``now_s``)."""
        if self.last is None:
            return
        self.pending = serve_restore(fleet, registry, endpoint, self.last, now_s)
        t = time.time()
        self.record = {"n": self.n, "last_committed_iteration": self.last["round"],
                       "gap_wall_s": round(t - self.last["t_wall_s"], 3), "t_wall_s": round(t, 3),
                       "restored": {"iterations": len(fleet.reports), "agents": sorted(self.pending),
                                    "twin_slots": len(fleet.twin.slots), "vehicles": len(registry.records)},
                       "reengaged": []}
        self.store.add_resume(self.record)
        log.info("serve resumed after iteration %d (%.1f s gap): %s", self.last["round"], self.record["gap_wall_s"],
                 self.record["restored"])

    def step(self, fleet, registry, endpoint, tlog, new_reports) -> None:
        """Every loop pass: journaled brains to re-created agents; a commit after new observations."""
        for s in [s for s in self.pending if s in fleet.agents]:
            serve_restore_agent(fleet.agents[s], self.pending.pop(s))
            self.record["reengaged"].append({"sysid": s, "after_s": round(time.time() - self.record["t_wall_s"], 3)})
            log.info("vehicle %d: journaled brain restored (iteration %d)", s, fleet.agents[s].round)
        if new_reports:
            tlog.flush()
            snap = serve_snapshot(fleet, registry, endpoint, time.time())
            snap["tlog_bytes"] = tlog_sizes(tlog)
            self.store.commit(snap, None, [])

    def summary(self) -> list[dict]:
        if self.record is not None:
            self.store.update_resume(self.n, self.record)
        return self.store.resumes()

    def close(self) -> None:
        self.store.close()


__all__ = ["JournalError", "ServeJournal"]
