"""Per-datagram fate: PER at the vehicle's true cell, one draw via ``delivery.transmit``.

Keyed fates (``draw_key`` = (seed, run, sysid_base)): the datagrams of the swarm's exchanges
(SWARM_STATE up, SWARM_GBEST down, SWARM_STATE peer copies) draw the counter-based uniform
of (seed, run, agent, round, direction, attempt) (``missions.draws``), the attempt being the
count of that exchange's datagrams seen so far, and are delivered as the batch engine's
``transmit`` decides (``delivery.attempt_delivered``): the same fates in both worlds. Other
datagrams (ticks, heartbeats, mission protocol) draw from the per-vehicle streams.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Mapping, Sequence

import numpy as np

from link_emulator.delivery import attempt_delivered, per_at, single_attempt_ok, transmit
from missions.draws import purpose_id, uniform_at, uniforms_at

from .config import UnknownTruth

log = logging.getLogger(__name__)

# Independent random streams of each vehicle (SeedSequence(seed).spawn(n)[i].spawn(len(STREAMS))).
STREAMS = ("up", "down", "peer_ul", "peer_dl", "lat_up", "lat_down", "lat_peer")
LINK_DIRECTIONS = ("ul", "dl")
KEYED_MSGS = ("SWARM_STATE", "SWARM_GBEST")


def vehicle_generators(seed: int, sysids: Sequence[int]) -> dict[int, dict[str, np.random.Generator]]:
    """One Generator per vehicle and stream, from ``SeedSequence(seed).spawn``."""
    per_vehicle = np.random.SeedSequence(seed).spawn(len(sysids))
    return {
        sysid: {name: np.random.default_rng(ss) for name, ss in zip(STREAMS, vss.spawn(len(STREAMS)))}
        for sysid, vss in zip(sysids, per_vehicle)
    }


class TruthTable:
    """Latest true cell per vehicle (from swarm/<run>/truth/<sysid>)."""

    def __init__(self, grid) -> None:
        self._grid = grid
        self._cells: dict[int, np.ndarray] = {}
        self._rounds: dict[int, int] = {}  # lockstep: the round of the latest truth record
        self._lock = threading.Lock()

    def update(self, sysid: int, x_m: float, y_m: float, round_: int | None = None) -> np.ndarray:
        """Record ``sysid``'s position; an unchanged cell keeps its array, so ``FateModel``'s
        PER cache (keyed by the array's identity) still holds (most records stay in their cell)."""
        cell = self._grid.cell_of(np.array([x_m, y_m], dtype=float))
        with self._lock:
            old = self._cells.get(sysid)
            if old is not None and old.tolist() == cell.tolist():
                cell = old
            self._cells[sysid] = cell
            if round_ is not None:
                self._rounds[sysid] = max(int(round_), self._rounds.get(sysid, -1))
        return cell

    def round_of(self, sysid: int) -> int:
        """Round of ``sysid``'s latest truth record (-1 when it sent none with a round)."""
        with self._lock:
            return self._rounds.get(sysid, -1)

    def cell(self, sysid: int) -> np.ndarray | None:
        with self._lock:
            return self._cells.get(sysid)

    def known(self) -> dict[int, list[int]]:
        with self._lock:
            return {s: [int(v) for v in c] for s, c in self._cells.items()}


class FateModel:
    """Decides delivery of one transmission from the PER at a vehicle's true cell.

    ``per_maps`` maps "ul"/"dl" to (H, W) PER arrays (``per_map(mission, direction)``);
    ``per_override`` replaces every lookup by a constant. Not thread-safe by itself: the
    base-station edge calls it under its lock.
    """

    def __init__(
        self,
        sysids: Sequence[int],
        seed: int,
        *,
        truth: TruthTable | None,
        per_maps: Mapping[str, np.ndarray] | None,
        base_station_cell: np.ndarray | None,
        per_override: float | None = None,
        unknown_truth: UnknownTruth = UnknownTruth.BS_CELL,
        draw_key: tuple[int, int, int] | None = None,
    ) -> None:
        if per_override is None and (per_maps is None or truth is None):
            raise ValueError("FateModel needs per_maps and a truth table unless per_override is set")
        self.rngs = vehicle_generators(seed, sysids)
        self._truth = truth
        self._maps = {d: np.asarray(per_maps[d]) for d in LINK_DIRECTIONS} if per_maps is not None else None
        self._bs_cell = None if base_station_cell is None else np.asarray(base_station_cell)
        self._override = per_override
        self._unknown = UnknownTruth(unknown_truth)
        self._per_cache: dict[tuple[int, str], tuple[np.ndarray, float]] = {}  # (sysid, dir) -> (cell, per)
        self._key = draw_key
        self._attempts: dict[tuple, int] = {}  # (direction, sysid, round) -> datagrams seen
        self._parser = None
        self._header = None  # frames.HeaderReader, with the dialect (lazily)

    @property
    def per_override(self) -> float | None:
        return self._override

    def per(self, sysid: int, direction: str) -> float:
        """PER of ``sysid``'s link in ``direction`` ('ul' or 'dl') at its true cell."""
        if self._override is not None:
            return self._override
        cell = self._truth.cell(sysid)
        if cell is None:
            if self._unknown is UnknownTruth.LOSE:
                return 1.0
            if self._unknown is UnknownTruth.DELIVER or self._bs_cell is None:
                return 0.0
            cell = self._bs_cell
        hit = self._per_cache.get((sysid, direction))
        if hit is not None and hit[0] is cell:  # same cell array (TruthTable keeps it while the cell is unchanged)
            return hit[1]
        per = float(per_at(self._maps[direction], cell))
        self._per_cache[(sysid, direction)] = (cell, per)
        return per

    def pers(self, pairs) -> dict[tuple[int, str], float]:
        """``{(sysid, direction): per(sysid, direction)}`` of a batch's ``pairs``, the cache
        misses looked up in one ``per_at`` per direction (the same values as ``per``)."""
        if self._override is not None:
            return dict.fromkeys(pairs, self._override)
        out: dict[tuple[int, str], float] = {}
        misses: dict[str, list] = {}
        cache, cell_of = self._per_cache, self._truth.cell
        for key in pairs:
            cell = cell_of(key[0])
            if cell is None:
                out[key] = self.per(*key)  # no truth yet: the rule of UnknownTruth (no map lookup unless BS_CELL)
                continue
            hit = cache.get(key)
            if hit is not None and hit[0] is cell:
                out[key] = hit[1]
            else:
                misses.setdefault(key[1], []).append((key, cell))
        for direction, items in misses.items():
            values = per_at(self._maps[direction], np.stack([c for _, c in items])).tolist()
            for (key, cell), per in zip(items, values):
                cache[key] = (cell, per)
                out[key] = per
        return out

    def keyed(self, msg: str | None) -> bool:
        """Whether datagrams named ``msg`` take the keyed draw (one call per datagram, with
        its payload); the others may be drawn many at once per stream (see ``draw``)."""
        return self._key is not None and msg in KEYED_MSGS

    def draw(self, sysid: int, stream: str, per, payload: bytes | None = None, msg: str | None = None,
             peer: int | None = None):
        """One transmission attempt: keyed for the swarm's exchanges (module docstring), else
        on ``sysid``'s ``stream`` generator. ``peer``: the other end of a peer leg.

        Unkeyed, ``per`` may be an array: that stream's datagrams in arrival order, one
        vectorised ``transmit`` with the same draws as one call per datagram; a bool array
        is returned then."""
        if payload is not None and self.keyed(msg):
            rnd = self._round_of(payload)
            if rnd is not None:
                return self._keyed(sysid, stream, per, rnd, peer)
        ok, _ = transmit(np.asarray(per, dtype=np.float64), self.rngs[sysid][stream], attempts=1)
        return bool(ok) if np.ndim(ok) == 0 else ok

    def round_of(self, payload: bytes, msg: str | None) -> int | None:
        """Round of a swarm-exchange frame (None for other frames)."""
        return self._round_of(payload) if msg in KEYED_MSGS else None

    def _round_of(self, payload: bytes) -> int | None:
        if self._parser is None:
            from .frames import HeaderReader, dialect_module

            self._parser = dialect_module()
            self._header = HeaderReader(self._parser)
        hit = self._header.field(payload, KEYED_MSGS, "round")  # one clean frame: no message object
        if hit is not None:
            return int(hit[1])
        parser = self._parser.MAVLink(None)
        parser.robust_parsing = True
        try:
            msgs = parser.parse_buffer(payload) or []
        except Exception:
            return None
        for m in msgs:
            if m.get_type() in KEYED_MSGS:
                return int(m.round)
        return None

    KEYED_VECTOR = 32  # keyed fates of a batch at least this many: one vectorised Philox pass (~160 us) instead of one each (~8 us)

    def keyed_fates(self, jobs) -> list[bool]:
        """:meth:`_keyed` of a batch's keyed datagrams: ``jobs`` are ``(sysid, stream, per,
        round, peer)`` in arrival order (the attempt counts advance in that order). The
        uniforms of a large batch come from one ``uniforms_at`` pass, the first tries' fates
        from one ``single_attempt_ok``: the same values as one ``_keyed`` call each."""
        seed, run, base = self._key
        purposes, agents, rounds, index, tries, pers = [], [], [], [], [], []
        for sysid, stream, per, rnd, peer in jobs:
            if stream in ("peer_ul", "peer_dl"):  # one try per ordered pair and leg: uniform number <peer>
                purpose, j, attempt = stream, int(peer) - base, 0
            else:
                purpose, j = ("ul" if stream == "up" else "dl"), 0
                k = (purpose, sysid, rnd)
                attempt = self._attempts.get(k, 0)
                self._attempts[k] = attempt + 1
                if len(self._attempts) > 65536:  # old rounds: forget (rounds only move forward)
                    for old in [x for x in self._attempts if x[2] < rnd - 4]:
                        del self._attempts[old]
            purposes.append(purpose)
            agents.append(sysid - base)
            rounds.append(rnd)
            index.append(j)
            tries.append(attempt)
            pers.append(per)
        if len(jobs) >= self.KEYED_VECTOR and min(index) >= 0:
            u = uniforms_at(seed, run, agents, rounds, [purpose_id(p) for p in purposes], 0, index).tolist()
        else:
            u = [uniform_at(seed, run, a, r, p, 0, j) for a, r, p, j in zip(agents, rounds, purposes, index)]
        ok = single_attempt_ok(np.array(pers, dtype=float), np.array(u)).tolist()
        for pos, attempt in enumerate(tries):
            if attempt:  # a retry of an exchange (rare): delivered iff it is the first successful try
                ok[pos] = attempt_delivered(pers[pos], u[pos], attempt)
        return ok

    def _keyed(self, sysid: int, stream: str, per: float, rnd: int, peer: int | None) -> bool:
        """One keyed datagram's fate (module docstring): :meth:`keyed_fates` of one job."""
        return self.keyed_fates([(sysid, stream, per, rnd, peer)])[0]
