"""The state of the MEC's round core (gcs_mec.mec.rounds.MecRounds), as small plain objects.

- :class:`RoundState`: the round being run (number, schedule, what arrived in it, lockstep ledger);
- :class:`Roster`: what the MEC knows of its swarm vehicles across rounds (liveness is the registry's);
- :class:`RunProgress`: the round schedule's origin and the last score;
- :class:`Fusion`: the twins and what the MEC makes of them (gbest, leak estimate, external slots),
  through the batch engine's ``twin_update`` / ``select_gbest`` / ``multilaterate``.

The crash journal (gcs_mec.mec.journal) snapshots and restores them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gcs_mec.twin import init_twin, multilaterate, select_gbest, twin_update
from gcs_mec.twin.agent_twins import synced

from . import lockstep as ls
from . import messages as m

__all__ = ["Fusion", "RoundState", "Roster", "RunProgress"]


@dataclass
class RoundState:
    """The round being run: its number and schedule, and what arrived in it."""

    k: int = -1
    t0_s: float = 0.0  # sim time the round started (lockstep: k * iteration_s)
    lag_s: float = 0.0  # > 0: the round started late
    open: bool = False  # between start_round and finish_round
    closed: bool = False  # the collection is closed (twins updated, gbest sent)
    reports: dict = field(default_factory=dict)  # sysid -> StateReport of this round
    assists: dict = field(default_factory=dict)  # sysid -> AssistRequest of this round
    dones: dict = field(default_factory=dict)  # sysid -> RoundDone (lockstep)
    late: dict = field(default_factory=dict)  # sysid -> StateReport after the close, not yet folded (one fold a batch)
    t_first_report_s: float = math.nan
    t_close_s: float = math.nan
    ledger: ls.RoundLedger | None = None  # lockstep: the settlement of this round


@dataclass
class Roster:
    """What the MEC knows of its swarm vehicles across rounds (liveness is the registry's)."""

    located: set = field(default_factory=set)  # sysids that reported the leak located
    reported_cell: dict = field(default_factory=dict)  # sysid -> cell of its last upload
    modes: dict = field(default_factory=dict)  # sysid -> PX4 mode name of its last HEARTBEAT
    early: dict = field(default_factory=dict)  # round -> sysid -> StateReport that came before the round
    events: list = field(default_factory=list)  # joined / rejoined / timed_out, with the round (summary.json)


@dataclass
class RunProgress:
    """The round schedule's origin and the evaluator's last score."""

    t_first_s: float | None = None  # sim time of round 0 (absolute schedule, real time)
    share: float = 0.0
    scored_round: int = -1


class Fusion:
    """The MEC's twins of the agents and what it makes of them: the gbest and the leak estimate.

    Swarm vehicle ``sysids`` have slots 0..n-1; external vehicles take the next free slot at their
    first report (``slots``: sysid -> slot, -1 when none was left)."""

    def __init__(self, grid, sysids, n_slots: int, tau: int):
        self.grid = grid
        self.tau = int(tau)
        self.index = {s: i for i, s in enumerate(sysids)}
        self.twin = init_twin((), n_slots, self.tau)
        self.gbest_cell: np.ndarray | None = None
        self.gbest_d = math.inf
        self.estimate_m = np.array([math.nan, math.nan])
        self.slots: dict[int, int] = {}

    def fold(self, reports: dict[int, m.StateReport], round_: int) -> None:
        """Fold ``reports`` into the twins (``twin_update``), then gbest and multilateration."""
        n_slots = self.twin.pos.shape[-2]
        ul_ok = np.zeros(n_slots, dtype=bool)
        pos = self.twin.pos.copy()
        d = np.full(n_slots, np.inf)
        for sysid, rep in reports.items():
            i = self.index[sysid] if sysid in self.index else self.slots[sysid]
            ul_ok[i] = True
            pos[i] = self.grid.cell_of(np.array([rep.x_m, rep.y_m]))
            d[i] = rep.distance_m
        self.twin = twin_update(self.twin, ul_ok, pos, d, max(round_, 0), self.tau)
        cell, gd, has = select_gbest(self.twin)
        if bool(has):
            self.gbest_cell = np.asarray(cell)
            self.gbest_d = float(gd)
        p, dd, valid = synced(self.twin)
        est, _ = multilaterate(self.grid.center_m(p), np.where(valid, dd, np.nan))
        self.estimate_m = np.asarray(est, dtype=float)

    def external_slot(self, sysid: int) -> tuple[int, bool]:
        """The twin slot of external vehicle ``sysid`` (-1: none left) and whether it is new."""
        if sysid in self.slots:
            return self.slots[sysid], False
        n_swarm = len(self.index)
        if len(self.slots) >= self.twin.pos.shape[-2] - n_swarm:
            self.slots[sysid] = -1
        else:
            self.slots[sysid] = n_swarm + len([v for v in self.slots.values() if v >= 0])
        return self.slots[sysid], True
