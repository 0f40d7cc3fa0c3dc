"""The MEC's crash journal: a pure snapshot/restore of the round state as plain data, and a
small SQLite store for it in the run folder (docs/faults.md, "The MEC crashes").

- :func:`snapshot` / :func:`restore`: the coordinator's state after a round as JSON-ready
  data (twins, best-so-far gbest, leak estimate, round counter, totals and the endpoint's
  counters, detours in flight, registry, evaluator memory). No I/O.
- :class:`JournalStore`: ``<run>/journal.sqlite``, SQLite in WAL mode (stdlib ``sqlite3``).
  One transaction per round: the snapshot, the round's status row and the frames received
  and sent since the last commit. A commit is atomic and survives ``kill -9`` of the MEC
  (``synchronous=NORMAL``: what is in the WAL is in the OS page cache; a power cut may lose
  the last rounds, never corrupt the file).
- :class:`FrameLedger`: wraps the MEC endpoint and notes every SWARM_STATE it accepted and
  every SWARM_GBEST it sent, so the journal can be checked against the tlogs.
"""

from __future__ import annotations

import json
import logging
import math
import sqlite3
import time
from collections import Counter
from dataclasses import fields
from pathlib import Path

import numpy as np

from gcs_mec.twin.agent_twins import TwinState

log = logging.getLogger(__name__)

SCHEMA = 1
_STATS_COUNTERS = ("rejected_by_reason", "rx_by_type", "tx_by_type")


class JournalError(Exception):
    """The journal cannot be opened or does not belong to this run."""


# ------------------------------------------------------------------ plain data


def _num(x: float):
    """JSON has no inf/nan: keep them as strings."""
    x = float(x)
    return x if math.isfinite(x) else repr(x)


def _array_plain(a) -> dict:
    """One array as plain data: dtype, shape and its values as floats (inf/nan as strings, as
    ``_num``); ``tolist`` converts them in C, not one Python call per value (a 1,000-vehicle twin
    holds thousands)."""
    a = np.asarray(a)
    flat = np.asarray(a, float).ravel()
    data = flat.tolist()
    bad = ~np.isfinite(flat)
    if bad.any():
        for i in np.flatnonzero(bad).tolist():
            data[i] = repr(data[i])
    return {"dtype": str(a.dtype), "shape": list(a.shape), "data": data}


def arrays_to_plain(obj) -> dict:
    """A frozen dataclass of numpy arrays (TwinState, AgentState) as plain data."""
    return {f.name: _array_plain(getattr(obj, f.name)) for f in fields(obj)}


def arrays_from_plain(cls, d: dict):
    return cls(**{k: np.asarray([float(v) for v in a["data"]], float).astype(a["dtype"]).reshape(a["shape"])
                  for k, a in d.items()})


def twin_to_plain(twin: TwinState) -> dict:
    return arrays_to_plain(twin)


def twin_from_plain(d: dict) -> TwinState:
    return arrays_from_plain(TwinState, d)


def _cell(c):
    return None if c is None else [int(v) for v in np.asarray(c).ravel()]


def _plain_fields(obj) -> dict:
    """A dataclass of numbers and Counters as a dict (``asdict`` would mangle the Counters)."""
    return {f.name: (dict(v) if isinstance(v := getattr(obj, f.name), dict) else v) for f in fields(obj)}


def registry_to_plain(reg) -> dict:
    return {"records": [{"sysid": r.sysid, "kind": r.kind, "alive": r.alive, "joins": r.joins,
                         "timeouts": r.timeouts, "mode": r.mode} for r in reg.records.values()],
            "dropped": dict(reg.dropped), "refused": {str(s): w for s, w in reg.refused.items()},
            "first_dropped_s": dict(reg.first_dropped_s)}


def registry_restore(reg, d: dict, t_wall_s: float) -> None:
    """Records as they were; a live one times out as usual unless heard again (``t_wall_s``: the
    caller's registry clock now), and its next HEARTBEAT is a re-admission (``readmitted``)."""
    from .registry import VehicleRecord

    for r in d["records"]:
        rec = reg.records[r["sysid"]] = VehicleRecord(r["sysid"], r["kind"], alive=r["alive"], joins=r["joins"],
                                                      timeouts=r["timeouts"], mode=r["mode"], last_seen_s=t_wall_s)
        if r["alive"]:
            rec.extra["resumed"] = True
    reg.dropped.update(d["dropped"])
    reg.refused.update({int(s): w for s, w in d["refused"].items()})
    reg.first_dropped_s.update(d["first_dropped_s"])
    reg.reset_sweep()


def snapshot(coord, t_wall_s: float) -> dict:
    """The coordinator's state after its current round, as plain data (see module docstring)."""
    snap = _snapshot_base(coord, t_wall_s)
    snap["vehicle_events"] = list(coord.core.roster.events)
    snap["detours_in_flight"] = [_detour_plain(u) for u in coord.core.uploader.active.values()]
    return snap


def _detour_plain(u) -> dict:
    """A detour upload in flight (``MissionUploader`` entry) as plain data."""
    return {"sysid": int(u.sysid), "items": [list(map(float, it)) for it in u.items], "round": int(u.tag[0]),
            "path": _cell(u.tag[1])}


class SnapshotEncoder:
    """:func:`snapshot` as JSON text for :meth:`JournalStore.commit`, round after round: the same
    data (``json.loads`` of the text equals ``snapshot``), but a detour in flight is encoded once,
    when its upload starts (an upload's items and tag never change), and each vehicle event once
    (the event list only grows). At 1,000 vehicles hundreds of detours are in flight and their
    waypoints were most of the snapshot's size and of its encoding time."""

    def __init__(self) -> None:
        self._detours: dict[int, tuple[object, str]] = {}  # sysid -> (upload, its JSON); the upload kept alive
        self._events: tuple[object, int, list[str]] = (None, 0, [])  # (event list, events encoded, their JSON)

    def encode(self, coord, t_wall_s: float, extra: dict | None = None) -> tuple[dict, str]:
        """(the snapshot without its events and detours, plus ``extra``; the full snapshot's JSON text)."""
        snap = _snapshot_base(coord, t_wall_s)
        snap.update(extra or {})
        head = json.dumps(snap)
        tail = (f', "vehicle_events": [{", ".join(self._event_texts(coord.core.roster.events))}], '
                f'"detours_in_flight": [{", ".join(self._detour_texts(coord.core.uploader.active))}]}}')
        return snap, head[:-1] + tail

    def _event_texts(self, events: list) -> list[str]:
        owner, n, texts = self._events
        if owner is not events or n > len(events):  # a new list (restore): encode it all again
            n, texts = 0, []
        texts.extend(json.dumps(e) for e in events[n:])
        self._events = (events, len(events), texts)
        return texts

    def _detour_texts(self, active: dict) -> list[str]:
        cache = self._detours
        for sysid in [s for s in cache if s not in active]:
            del cache[sysid]
        out = []
        for sysid, u in active.items():
            hit = cache.get(sysid)
            if hit is None or hit[0] is not u:
                hit = cache[sysid] = (u, json.dumps(_detour_plain(u)))
            out.append(hit[1])
        return out


def _snapshot_base(coord, t_wall_s: float) -> dict:
    """:func:`snapshot` but its vehicle events and detours in flight."""
    c = coord.core
    clock, reg, ev, f, t_first = c.clock, c.registry, c.evaluator, c.fusion, c.progress.t_first_s
    t_first_wall = t_wall_s - (clock.sim_s() - t_first) / clock.speedup if t_first is not None else None
    return {
        "schema": SCHEMA, "round": int(c.rnd.k), "t_wall_s": t_wall_s, "t_first_wall_s": t_first_wall,
        "twin": twin_to_plain(f.twin), "gbest_cell": _cell(f.gbest_cell), "gbest_d": _num(f.gbest_d),
        "estimate_m": [_num(v) for v in f.estimate_m], "located": sorted(int(s) for s in c.roster.located),
        "reported_cell": {str(s): list(cell) for s, cell in c.roster.reported_cell.items()},
        "slots": {str(s): int(v) for s, v in f.slots.items()},
        "share": c.progress.share, "scored_round": int(c.progress.scored_round), "ready_s": _num(coord.ready_s),
        "totals": {k: v for k, v in _plain_fields(c.totals).items() if k != "drops_by"},
        "drops_by": [[d, n, int(cnt)] for (d, n), cnt in c.totals.drops_by.items()],
        "endpoint": _plain_fields(c.link_stats),
        "registry": registry_to_plain(reg),
        "evaluator": {"last_cell": {str(s): list(cell) for s, cell in ev.last_cell.items()},
                      "silent": sorted(ev.silent), "moves": int(ev.moves)},
    }


def _float(v) -> float:
    return float(v)  # float("inf") / float("nan") read the strings back


def restore(coord, snap: dict, t_wall_s: float) -> dict:
    """Put ``snap`` back into a freshly built coordinator; returns what was restored (counts).

    Registry records come back as they were; a live one is confirmed by its next HEARTBEAT
    (``readmitted``) or times out as usual. Detours in flight are not restarted here (the
    vehicle's address is not known yet): :func:`restart_detour` does it once it is heard. The round schedule continues on the wall clock: round k starts at
    ``t_first_wall_s + k * iteration_s / speedup`` as before the crash.
    """
    if snap.get("schema") != SCHEMA:
        raise JournalError(f"journal schema {snap.get('schema')} (this MEC reads {SCHEMA})")
    from .support import RunTotals

    c = coord.core
    c.rnd.k = int(snap["round"])
    if snap["t_first_wall_s"] is not None:
        c.progress.t_first_s = c.clock.sim_s() - (t_wall_s - snap["t_first_wall_s"]) * c.clock.speedup
    f = c.fusion
    f.twin = twin_from_plain(snap["twin"])
    f.gbest_cell = None if snap["gbest_cell"] is None else np.asarray(snap["gbest_cell"], np.int64)
    f.gbest_d = _float(snap["gbest_d"])
    f.estimate_m = np.asarray([_float(v) for v in snap["estimate_m"]], float)
    f.slots = {int(s): int(v) for s, v in snap["slots"].items()}
    c.roster.located = set(snap["located"])
    c.roster.reported_cell = {int(s): tuple(cell) for s, cell in snap["reported_cell"].items()}
    c.roster.events = list(snap["vehicle_events"])
    c.progress.share, c.progress.scored_round = snap["share"], snap["scored_round"]
    coord.ready_s = _float(snap["ready_s"])
    t = dict(snap["totals"])
    c.totals = RunTotals(**{**t, "msgs_by_type": Counter(t["msgs_by_type"]),
                            "drops_by": Counter({(d, n): cnt for d, n, cnt in snap["drops_by"]})})
    for k, v in snap["endpoint"].items():
        setattr(c.link_stats, k, Counter(v) if k in _STATS_COUNTERS else v)
    registry_restore(c.registry, snap["registry"], t_wall_s)
    ev = c.evaluator
    ev.last_cell = {int(s): tuple(cell) for s, cell in snap["evaluator"]["last_cell"].items()}
    ev.silent = set(snap["evaluator"]["silent"])
    ev.moves = int(snap["evaluator"]["moves"])
    return {"round": c.rnd.k, "twin_slots_synced": int(np.sum(np.asarray(f.twin.t_sync) >= 0)),
            "gbest_cell": snap["gbest_cell"], "gbest_d_m": snap["gbest_d"], "leak_estimate_m": snap["estimate_m"],
            "vehicles": len(snap["registry"]["records"]), "located": len(c.roster.located),
            "detours_in_flight": len(snap["detours_in_flight"]), "ul_ok": t["ul_ok"], "dl_tx": t["dl_tx"],
            "moves": t["moves"], "detours": t["detours"]}


def serve_snapshot(fleet, registry, endpoint, t_wall_s: float) -> dict:
    """``serve``'s state after an external iteration: the shared twin, each agent's brain state
    and generator, the observations, the registry and the endpoint's counters."""
    tw = fleet.twin
    return {"schema": SCHEMA, "round": len(fleet.reports), "t_wall_s": t_wall_s,
            "twin": twin_to_plain(tw.twin), "slots": {str(s): v for s, v in tw.slots.items()}, "twin_t": tw.t,
            "agents": {str(s): {"state": arrays_to_plain(a.state), "round": a.round, "rng": a.rng.bit_generator.state,
                                "detours_uploaded": a.detours_uploaded, "detours_failed": a.detours_failed}
                       for s, a in fleet.agents.items() if a.state is not None},
            "reports": [[getattr(r, f.name) for f in fields(r)] for r in fleet.reports],
            "registry": registry_to_plain(registry), "endpoint": _plain_fields(endpoint.stats)}


def serve_restore(fleet, registry, endpoint, snap: dict, t_wall_s: float) -> dict:
    """Put a :func:`serve_snapshot` back; returns {sysid: agent data} to apply with
    :func:`serve_restore_agent` when each vehicle's agent is created again (on its HEARTBEAT)."""
    from . import messages as mm

    tw = fleet.twin
    tw.twin, tw.t = twin_from_plain(snap["twin"]), int(snap["twin_t"])
    tw.slots = {int(s): int(v) for s, v in snap["slots"].items()}
    fleet.reports = [mm.StateReport(*r) for r in snap["reports"]]
    registry_restore(registry, snap["registry"], t_wall_s)
    for k, v in snap["endpoint"].items():
        setattr(endpoint.stats, k, Counter(v) if k in _STATS_COUNTERS else v)
    return {int(s): a for s, a in snap["agents"].items()}


def serve_restore_agent(agent, d: dict) -> None:
    """The agent's brain (PSO memory, cached gbest, detour) and generator as journaled: it
    re-engages from where the vehicle is now (phase ``init`` -> ``engage`` -> ``guiding``)."""
    from uav_firmware_sim.brain.state import AgentState

    agent.state = arrays_from_plain(AgentState, d["state"])
    agent.round = int(d["round"])
    agent.rng.bit_generator.state = d["rng"]
    agent.detours_uploaded, agent.detours_failed = int(d["detours_uploaded"]), int(d["detours_failed"])


def restart_detour(coord, d: dict) -> None:
    """Upload a detour that was in flight at the crash again, from MISSION_COUNT."""
    coord.core.uploader.start(d["sysid"], [tuple(it) for it in d["items"]], tag=(d["round"], np.asarray(d["path"])))


# ------------------------------------------------------------------ the store


class JournalStore:
    """``journal.sqlite`` in the run folder: meta (run options), state, rounds, frames, resumes."""

    def __init__(self, path: Path, *, create: bool) -> None:
        self.path = Path(path)
        if not create and not self.path.is_file():
            raise JournalError(f"no journal at {self.path}")
        if create:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.db = sqlite3.connect(str(self.path), isolation_level=None)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=NORMAL")
            self.db.executescript(
                "CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT);"
                "CREATE TABLE IF NOT EXISTS state (id INTEGER PRIMARY KEY CHECK (id = 1), round INTEGER,"
                " t_wall_s REAL, snapshot TEXT);"
                "CREATE TABLE IF NOT EXISTS rounds (round INTEGER PRIMARY KEY, t_wall_s REAL, status TEXT);"
                "CREATE TABLE IF NOT EXISTS frames (seq INTEGER PRIMARY KEY, dir TEXT, sysid INTEGER,"
                " msg TEXT, round INTEGER, t_wall_s REAL, committed INTEGER);"
                "CREATE TABLE IF NOT EXISTS resumes (n INTEGER PRIMARY KEY, record TEXT);")
        except sqlite3.DatabaseError as exc:
            raise JournalError(f"{self.path}: {exc}") from None

    def put_meta(self, key: str, value) -> None:
        self.db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, json.dumps(value)))

    def meta(self, key: str, default=None):
        row = self.db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return default if row is None else json.loads(row[0])

    def commit(self, snap: dict, status: dict | None, frames: list[tuple], text: str | None = None) -> None:
        """One round, atomically: the state, its status row and the frames noted since the last commit.
        ``text``: ``snap``'s JSON when the caller has it already (:class:`SnapshotEncoder`)."""
        k, t = snap["round"], snap["t_wall_s"]
        with self.db:
            self.db.execute("BEGIN")
            self.db.execute("INSERT OR REPLACE INTO state VALUES (1, ?, ?, ?)",
                            (k, t, json.dumps(snap) if text is None else text))
            if status is not None:
                self.db.execute("INSERT OR REPLACE INTO rounds VALUES (?, ?, ?)", (k, t, json.dumps(status)))
            self.db.executemany("INSERT INTO frames (dir, sysid, msg, round, t_wall_s, committed) VALUES (?, ?, ?, ?, ?, ?)",
                                [(*f, k) for f in frames])

    def last(self) -> dict | None:
        """The last committed snapshot, or None before the first round."""
        row = self.db.execute("SELECT snapshot FROM state WHERE id = 1").fetchone()
        return None if row is None else json.loads(row[0])

    def history(self) -> list[dict]:
        return [json.loads(r[0]) for r in self.db.execute("SELECT status FROM rounds ORDER BY round")]

    def frames(self) -> list[tuple]:
        """(dir, sysid, msg, round, t_wall_s, committed round) of every committed frame."""
        return list(self.db.execute("SELECT dir, sysid, msg, round, t_wall_s, committed FROM frames ORDER BY seq"))

    def add_resume(self, record: dict) -> int:
        with self.db:
            n = self.db.execute("SELECT COUNT(*) FROM resumes").fetchone()[0] + 1
            self.db.execute("INSERT INTO resumes VALUES (?, ?)", (n, json.dumps(record)))
        return n

    def update_resume(self, n: int, record: dict) -> None:
        self.db.execute("UPDATE resumes SET record = ? WHERE n = ?", (json.dumps(record), n))

    def resumes(self) -> list[dict]:
        return [json.loads(r[0]) for r in self.db.execute("SELECT record FROM resumes ORDER BY n")]

    def close(self) -> None:
        try:
            self.db.close()
        except sqlite3.Error:
            pass


def tlog_sizes(tlog) -> dict[str, int]:
    """Committed length of each tlog (call after ``tlog.flush()``): the writer's own count
    (``TlogWriter.sizes``) when it keeps one, else each file's length on disk."""
    sizes = getattr(tlog, "sizes", None)
    if sizes is not None:
        return sizes()
    return {p.name: p.stat().st_size for p in tlog.files() if p.exists()}


def cut_tlogs(folder: Path, sizes: dict, n: int) -> None:
    """Cut each tlog back to its committed length; the tail (frames after the last commit,
    maybe a torn one) is kept beside it as ``<sysid>.tlog.uncommitted-<n>``."""
    for path in sorted(Path(folder).glob("*.tlog")):
        keep, size = int(sizes.get(path.name, 0)), path.stat().st_size
        if size <= keep:
            continue
        path.with_name(f"{path.name}.uncommitted-{n}").write_bytes(path.read_bytes()[keep:])
        with open(path, "r+b") as f:
            f.truncate(keep)
        log.info("%s: %d bytes after the last commit moved to %s.uncommitted-%d", path.name, size - keep, path.name, n)


class FrameLedger:
    """The MEC endpoint, plus a note of every SWARM_STATE accepted and SWARM_GBEST sent.

    Everything else is the wrapped endpoint's (``poll``, ``send``, ``stats``, ``address``...).
    ``take()`` hands the notes to the next commit: (dir, sysid, msg, round, t_wall_s).
    """

    def __init__(self, endpoint, wall=time.time) -> None:
        self._ep = endpoint
        self._wall = wall
        self._notes: list[tuple] = []

    def __getattr__(self, name):
        return getattr(self._ep, name)

    def poll(self, timeout_s: float):
        out = self._ep.poll(timeout_s)
        for msg, _ in out:
            if msg.get_type() == "SWARM_STATE":
                self._notes.append(("rx", msg.get_srcSystem(), "SWARM_STATE", int(msg.round), self._wall()))
        return out

    def send(self, sysid: int, msg) -> bool:
        ok = self._ep.send(sysid, msg)
        if ok and msg.get_type() == "SWARM_GBEST":
            self._notes.append(("tx", int(sysid), "SWARM_GBEST", int(msg.round), self._wall()))
        return ok

    def take(self) -> list[tuple]:
        notes, self._notes = self._notes, []
        return notes


__all__ = ["FrameLedger", "SnapshotEncoder", "cut_tlogs", "tlog_sizes", "JournalError", "JournalStore", "restart_detour", "restore", "serve_restore",
           "serve_restore_agent", "serve_snapshot", "snapshot", "twin_from_plain", "twin_to_plain"]
