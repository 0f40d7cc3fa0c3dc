"""Injected clocks: sim time = speedup x wall time (monotonic)."""

from __future__ import annotations

import time
from typing import Callable


class SimClock:
    """Sim clock driven by a wall-clock source; ``now_s()`` is sim seconds since start."""

    def __init__(self, speedup: float = 1.0, wall: Callable[[], float] = time.monotonic) -> None:
        if not speedup > 0:
            raise ValueError("speedup must be > 0")
        self.speedup = float(speedup)
        self._wall = wall
        self._t0 = wall()

    def wall_s(self) -> float:
        """Wall seconds since start (telemetry rates and protocol timeouts use this)."""
        return self._wall() - self._t0

    def now_s(self) -> float:
        """Sim seconds since start (kinematics and the swarm brain use this)."""
        return self.speedup * (self._wall() - self._t0)


class ManualClock(SimClock):
    """Test clock advanced by hand: ``advance(wall_dt_s)``."""

    def __init__(self, speedup: float = 1.0) -> None:
        self._t = 0.0
        super().__init__(speedup, wall=lambda: self._t)

    def advance(self, wall_dt_s: float) -> None:
        self._t += wall_dt_s
