"""Injected clocks: sim time = speedup x wall time (monotonic)."""

from __future__ import annotations

import time
from typing import Callable


class SimClock:
    """Sim clock driven by a wall-clock source; ``now_s()`` is sim seconds since start."""

    lockstep = False  # LockstepClock: the vehicle never gives up a protocol exchange on wall time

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


class LockstepClock(SimClock):
    """Sim clock for lockstep runs: free-runs (speedup x wall) until the first round tick, then
    moves only when :meth:`advance_to` is called (the MEC's round ticks), never backwards.

    ``advance_to(round_time_s)`` takes the MEC's round time; the first call fixes the offset
    between it and this clock, so take-off time before the rounds is kept."""

    lockstep = True

    def __init__(self, speedup: float = 1.0, wall: Callable[[], float] = time.monotonic) -> None:
        super().__init__(speedup, wall)
        self._held: float | None = None
        self._offset_s = 0.0

    def now_s(self) -> float:
        return self._held if self._held is not None else super().now_s()

    def advance_to(self, round_time_s: float) -> None:
        if self._held is None:
            self._offset_s = super().now_s() - float(round_time_s)
        self._held = max(self.now_s(), self._offset_s + float(round_time_s))


class ManualClock(SimClock):
    """Test clock advanced by hand: ``advance(wall_dt_s)``."""

    def __init__(self, speedup: float = 1.0) -> None:
        self._t = 0.0
        super().__init__(speedup, wall=lambda: self._t)

    def advance(self, wall_dt_s: float) -> None:
        self._t += wall_dt_s
