"""The MEC's evaluator: scores the converged share with ground truth (never used by the algorithm).

Swarm vehicles are scored as described in :meth:`Evaluator.score`; external (standard
MAVLink) vehicles that joined the run are scored by their own position telemetry (they have
no ground truth on Zenoh), so a mixed run only ends at the threshold when they are there too.
The evaluator keeps its own memory (last reported cells, moves, external tracks) and returns
a :class:`Score`; it never touches the coordinator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def external_positions(fleet) -> dict[int, np.ndarray]:
    """Latest local position (m) of each guided external vehicle (joined, with a fix, not failed)."""
    if fleet is None:
        return {}
    return {s: np.array([a.fix.east_m, a.fix.north_m], float) for s, a in sorted(fleet.agents.items())
            if a.fix is not None and a.phase != "failed"}


@dataclass(frozen=True)
class Score:
    """One round's evaluation."""

    share: float  # converged share (swarm + joined external vehicles)
    scored_round: int  # the batch iteration this share belongs to (MEC modes: k - 1)
    moves: int  # moves counted so far
    sysids: list = field(default_factory=list)  # vehicles with ground truth ...
    truth_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # ... their true positions (m)
    converged: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # ... and whether within the radius


class Evaluator:
    """Scores rounds for ``sysids`` of ``mission``; ``use_reports``: MEC modes (score uploads)."""

    def __init__(self, mission, sysids, radius_m: float, use_reports: bool):
        self.grid = mission.grid
        self.leak = np.asarray(mission.config.leak.position_m, float)
        self.sysids = tuple(sysids)
        self.radius_m = float(radius_m)
        self.use_reports = bool(use_reports)
        self.last_cell: dict[int, tuple] = {}
        self.silent: set[int] = set()
        self.moves = 0
        self.external_track: dict[int, dict] = {}  # per external sysid: closest approach

    def _cell(self, xy) -> tuple:
        return tuple(self.grid.cell_of(np.asarray(xy, float)).tolist())

    def _count_move(self, s: int, r_cell, t_xy) -> None:
        """A changed cell between successive reports, plus the last move before falling silent;
        p2p (no uploads): a changed true cell between successive rounds."""
        prev = self.last_cell.get(s)
        if not self.use_reports:
            if t_xy is not None:
                cell = self._cell(t_xy)
                self.moves += prev is not None and prev != cell
                self.last_cell[s] = cell
            return
        if r_cell is not None:
            if prev is not None and prev != r_cell:
                self.moves += 1
            self.last_cell[s] = r_cell
            self.silent.discard(s)
        elif t_xy is not None and prev is not None and s not in self.silent:
            self.silent.add(s)  # holding (located) or unheard: count its last move once, by truth
            if self._cell(t_xy) != prev:
                self.moves += 1
                self.last_cell[s] = self._cell(t_xy)

    def score(self, k: int, reports: dict, truth: dict, external: dict[int, np.ndarray],
              lost: frozenset = frozenset()) -> Score:
        """Round ``k``: ``reports`` sysid -> StateReport of this round, ``truth`` sysid -> truth record,
        ``external`` sysid -> position (m); ``lost``: vehicles the MEC has marked lost (heartbeat
        time-out, not rejoined): they are not scored, so the share is over the vehicles still alive.

        MEC modes: round k's uploads carry p_k, the positions after transition k-1, so the
        share scored here is the batch engine's share after iteration k-1 (``scored_round``);
        agents that did not upload (located, or UL lost) are placed by ground truth. p2p (no
        uploads): ground truth at the round's end for everyone.
        """
        sysids, pos, score_xy = [], [], []
        for s in self.sysids:
            if s in lost:
                continue
            t_xy = np.array([truth[s]["x_m"], truth[s]["y_m"]], float) if s in truth else None
            rep = reports.get(s)
            r_cell = self._cell([rep.x_m, rep.y_m]) if rep is not None else None
            prev = self.last_cell.get(s)
            self._count_move(s, r_cell, t_xy)
            if self.use_reports and r_cell is not None:
                xy = self.grid.center_m(np.asarray(r_cell))
            elif t_xy is not None:
                xy = t_xy
            elif prev is not None:
                xy = self.grid.center_m(np.asarray(prev))
            else:
                continue
            score_xy.append(xy)
            if t_xy is not None:
                sysids.append(s)
                pos.append(t_xy)
        self._track_external(k, external)
        sc = np.asarray(score_xy + list(external.values()), float).reshape(-1, 2)
        alive = len(self.sysids) - len(lost & set(self.sysids))
        share = float(self._within(sc).sum()) / max(alive + len(external), 1)
        pos_a = np.asarray(pos, float).reshape(-1, 2)
        return Score(share, k - 1 if self.use_reports else k, self.moves, sysids, pos_a, self._within(pos_a))

    def score_decisions(self, k: int, dones: dict, truth: dict, external: dict[int, np.ndarray]) -> Score:
        """Lockstep round ``k``: ``dones`` sysid -> RoundDone (the agent's decision of round k and its
        new cell), so the share is the batch engine's share after iteration k and the moves are the
        agents' own (no ground truth needed; a vehicle without a report is placed by its truth)."""
        xy = []
        for s in self.sysids:
            d = dones.get(s)
            if d is not None:
                xy.append((d.x_m, d.y_m))
                self.moves += int(d.moved)
            elif s in truth:
                xy.append((truth[s]["x_m"], truth[s]["y_m"]))
        self._track_external(k, external)
        own = np.asarray(xy, float).reshape(-1, 2)
        sc = np.asarray(xy + [tuple(v) for v in external.values()], float).reshape(-1, 2)
        share = float(self._within(sc).sum()) / (len(self.sysids) + len(external))
        return Score(share, k, self.moves, [s for s in self.sysids if s in dones or s in truth], own, self._within(own))

    def _within(self, xy: np.ndarray) -> np.ndarray:
        """Cell centres of ``xy`` within the convergence radius of the leak."""
        if not len(xy):
            return np.zeros(0, bool)
        return np.hypot(*(self.grid.center_m(self.grid.cell_of(xy)) - self.leak).T) <= self.radius_m

    def _track_external(self, k: int, ext: dict) -> None:
        for s, xy in ext.items():
            d = float(np.hypot(*(xy - self.leak)))
            t = self.external_track.setdefault(s, {"min_leak_distance_m": math.inf, "reached_radius_round": None})
            t["min_leak_distance_m"] = min(t["min_leak_distance_m"], round(d, 2))
            if d <= self.radius_m and t["reached_radius_round"] is None:
                t["reached_radius_round"] = k

    def external_summary(self, fleet) -> dict[str, dict]:
        """Per external vehicle: its guidance status and final distance to the leak."""
        if fleet is None:
            return {}
        pos = external_positions(fleet)
        out = {}
        for s, st in fleet.statuses().items():
            d = float(np.hypot(*(pos[s] - self.leak))) if s in pos else math.nan
            out[str(s)] = {**st, "leak_distance_m": round(d, 2), "within_radius": bool(d <= self.radius_m),
                           **self.external_track.get(s, {})}
        return out


def leak_estimate(estimate_m: np.ndarray, gbest_cell, grid) -> np.ndarray:
    """Final leak estimate: multilateration on the synced twins, else the gbest cell centre."""
    if np.all(np.isfinite(estimate_m)):
        return estimate_m
    if gbest_cell is not None:
        return grid.center_m(gbest_cell)
    return np.array([math.nan, math.nan])
