"""The small-fleet rule (:mod:`gcs_mec.twin.small_fleet`) for external vehicles, one at a time.

``serve`` guides standard autopilots one iteration per arrival, each on its own clock, so
the rule runs with batch shape ``()`` and one agent slot per system id: every observation
goes into the shared reading buffer and the observing vehicle gets its next move. Sans-IO:
no sockets, no clock; the :class:`~gcs_mec.external.adapter.ExternalAgent` turns a
:class:`Move` into a setpoint or a detour mission.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from gcs_mec.mec import messages as mm
from gcs_mec.twin import small_fleet as sf


@dataclass(frozen=True)
class Move:
    """Where the observing vehicle goes next (cells)."""

    goal: np.ndarray  # the estimate's cell, or the pattern vertex
    step: np.ndarray  # the valid straight move toward it (<= v_max)
    detour: bool  # the straight segment is blocked: plan a detour to goal
    trusted: bool  # goal is the estimate


class FleetGuide:
    """Reading buffer and pattern state of the external vehicles of one MEC."""

    def __init__(self, mission, cfg: sf.SmallFleetConfig) -> None:
        self.grid = mission.grid
        self.cfg = cfg
        self.v_max_cells = mission.v_max_cells
        self.n = 0  # one agent slot per system id ever seen; never reused
        self.slots: dict[int, int] = {}
        self.state = sf.init_small_fleet((), 0, cfg)
        self.pos = np.zeros((0, 2), np.int64)
        self.moves = 0

    def _slot(self, sysid: int) -> int:
        """The vehicle's agent slot; a new system id gets a new slot (the per-agent arrays grow)."""
        if sysid not in self.slots:
            fresh = sf.init_small_fleet((), 1, self.cfg)
            s = self.state
            self.state = replace(s, anchor_m=np.concatenate([s.anchor_m, fresh.anchor_m]),
                                 vertex=np.concatenate([s.vertex, fresh.vertex]),
                                 leg_age=np.concatenate([s.leg_age, fresh.leg_age]),
                                 sent_goal=np.concatenate([s.sent_goal, fresh.sent_goal]))
            self.pos = np.concatenate([self.pos, np.zeros((1, 2), np.int64)])
            self.slots[sysid] = self.n
            self.n += 1
        return self.slots[sysid]

    def move(self, report: mm.StateReport, cell, located: bool, fleet_size: int) -> Move | None:
        """Record one observation; the vehicle's next move, or None (rule inactive, or located: hold)."""
        if not self.cfg.active(fleet_size):
            return None
        slot = self._slot(report.sysid)
        one = np.zeros(self.n, bool)
        one[slot] = True
        pos_m = np.zeros((self.n, 2))
        pos_m[slot] = (report.x_m, report.y_m)
        self.state = sf.record(self.state, one, pos_m, np.where(one, report.distance_m, np.nan))
        self.pos[slot] = np.asarray(cell, np.int64)
        self.state, g = sf.guide(self.state, self.grid, self.pos, one & bool(located), one, np.zeros(self.n, bool),
                                 self.cfg, self.v_max_cells)
        if located:
            return None
        self.moves += 1
        return Move(g.goal[slot].copy(), g.step[slot].copy(), bool(g.detour[slot]), bool(g.trusted))

    def status(self) -> dict:
        """JSON-ready: the estimate, its residual and uncertainty, and whether it is trusted."""
        est, rms, sigma, trusted = sf.leak_estimate(self.state, self.cfg)
        ok = bool(np.all(np.isfinite(est)))
        return {"below": self.cfg.below, "readings": int(np.isfinite(self.state.d_m).sum()), "moves": self.moves,
                "estimate_m": [round(float(v), 3) for v in est] if ok else None,
                "rms_m": round(float(rms), 3) if ok else None,
                "sigma_m": round(float(sigma), 3) if ok and np.isfinite(sigma) else None, "trusted": bool(trusted)}


__all__ = ["FleetGuide", "Move"]
