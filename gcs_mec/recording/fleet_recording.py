"""The recording of a ``serve`` run: the external fleet sampled once per mission iteration.

``serve`` has no round clock and no link emulator, so the recorder makes its own rounds:
round k is the k-th sample, one every ``motion.iteration_s`` of wall time (a serve run is
real time: sim time = wall time since the start). Per sample: each guided vehicle's last
position fix, green when within the convergence radius of the mission's leak (evaluation
only), the fleet twin's gbest, the fleet's leak estimate when it has one, and the
converged share; every detour uploaded. Same entities and blueprint as a ``--swarm`` run
(``rerun_log.RunRecorder``), so ``rerun run.rrd`` and the run report read both alike.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Callable

import numpy as np

from missions import geodesy

from .rerun_log import RunRecorder

log = logging.getLogger(__name__)


class FleetRecorder:
    """``sample(fleet)`` from the serve loop; ``on_detour(sysid, round, items)``; ``close()``."""

    def __init__(self, path: str | Path, mission, run_id: str, viewer=None,
                 now: Callable[[], float] = time.monotonic, per=None):
        self.mission = mission
        self.rec = RunRecorder(path, mission, run_id, per, viewer=viewer)
        self.now = now
        self.t0 = now()
        self.period_s = float(mission.config.motion.iteration_s)
        self.round = -1
        self._next = self.t0
        self._joined: set[int] = set()

    def _sim(self) -> float:
        return self.now() - self.t0

    def sample(self, fleet) -> None:
        """One round of the recording when its period is due (cheap otherwise)."""
        if self.now() < self._next:
            return
        self._next += self.period_s * max(1, int((self.now() - self._next) // self.period_s) + 1)
        self.round += 1
        for sysid in sorted(set(fleet.agents) - self._joined):
            self._joined.add(sysid)
            self.rec.log_event(self.round, self._sim(), f"external vehicle {sysid} joined")
        fixes = [(s, a.fix) for s, a in sorted(fleet.agents.items()) if getattr(a, "fix", None) is not None]
        xy = np.array([[f.east_m, f.north_m] for _, f in fixes], float).reshape(-1, 2)
        leak = np.asarray(self.mission.config.leak.position_m, float)
        conv = np.hypot(*(xy - leak).T) <= self.mission.config.convergence.radius_m if len(xy) else np.zeros(0, bool)
        share = float(conv.mean()) if len(conv) else 0.0
        self.rec.log_round(self.round, self._sim(), [s for s, _ in fixes], xy, conv, self._gbest(fleet),
                           getattr(fleet, "estimate_m", None),
                           {"conv_share": share, "reports": len(fleet.reports),
                            "detours": sum(a.detours_uploaded for a in fleet.agents.values())})

    def _gbest(self, fleet):
        try:
            from gcs_mec.twin import select_gbest

            cell, _, has = select_gbest(fleet.twin.twin)
            return self.mission.grid.center_m(np.asarray(cell)) if bool(has) else None
        except Exception:  # noqa: BLE001 - an empty twin
            return None

    def on_detour(self, sysid: int, round_: int, items) -> None:
        """A detour uploaded to ``sysid`` (WPL items: lat, lon, alt)."""
        try:
            pts = np.asarray([(float(i[0]), float(i[1])) for i in items], float).reshape(-1, 2)
            e, n, _ = geodesy.geodetic_to_local(self.mission.config.geodetic_origin, pts[:, 0], pts[:, 1], 0.0)
            self.rec.log_detour(sysid, max(self.round, 0), self._sim(), np.stack([np.atleast_1d(e), np.atleast_1d(n)], -1))
        except Exception as exc:  # noqa: BLE001 - the recording never breaks guidance
            log.warning("cannot record the detour of %d: %s", sysid, exc)

    def close(self) -> None:
        self.rec.close()
