"""Plain parts of the MEC's round loop: clock, configuration, run totals, SWARM guidance."""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

from missions import geodesy

from . import messages as m


class MecClock:
    """MEC sim clock: ``sim_s() = speedup * (wall - t0)``; ``wall_s()`` is UNIX time."""

    def __init__(self, speedup: float, mono: Callable[[], float] = time.monotonic, wall: Callable[[], float] = time.time):
        self.speedup = float(speedup)
        self._mono = mono
        self._wall = wall
        self._t0 = mono()

    def sim_s(self) -> float:
        return self.speedup * (self._mono() - self._t0)

    def wall_s(self) -> float:
        return self._wall()


@dataclass(frozen=True)
class CoordinatorConfig:
    mode: str
    sysids: tuple[int, ...]
    iteration_s: float
    max_iterations: int
    threshold: float
    radius_m: float
    altitude_m: float
    tau: int = 0
    collect_frac: float = 0.5
    ready_timeout_s: float = 60.0  # wall seconds for every vehicle to be airborne in GUIDED
    heartbeat_timeout_s: float = 5.0  # wall
    ready_grace_s: float = 3.0  # wall: start without the vehicles still unheard this long after the first
    lockstep: bool = False  # rounds end when every exchange is settled (gcs_mec.mec.lockstep), not on the clock
    external_slots: int = 0  # twin slots for external (standard MAVLink) vehicles that join during the run


@dataclass
class RunTotals:
    ul_tx: int = 0
    ul_ok: int = 0
    dl_tx: int = 0
    dl_ok: int = 0
    drops: int = 0
    datagrams: int = 0
    detours: int = 0
    detours_planned: int = 0
    detour_failures: int = 0
    assist_requests: int = 0
    peer_tx: int = 0
    peer_ok: int = 0
    peer_ul_ok: int = 0  # p2p: peer copies whose sender leg got through (UL count)
    moves: int = 0
    moves_reported: int = 0
    rounds_skipped: int = 0  # rounds the MEC was more than half a round late for (vehicles ran them alone)
    detours_busy: int = 0  # assistance requests not planned: that vehicle's previous upload still running
    external_reports: int = 0  # observations of external vehicles folded into the twins
    msgs_by_type: Counter = field(default_factory=Counter)
    drops_by: Counter = field(default_factory=Counter)  # (direction, message) -> dropped datagrams

    def count_record(self, rec: dict) -> bool:
        """Account one of the link emulator's per-datagram records; returns whether it was delivered."""
        name, direction = rec.get("msg", "?"), rec.get("dir")
        ok = bool(rec.get("delivered", True))
        self.datagrams += 1
        self.msgs_by_type[name] += 1
        if not ok:
            self.drops += 1
            self.drops_by[(direction, name)] += 1
        if direction == "peer" and name == "SWARM_STATE":
            self.peer_tx += 1
            self.peer_ok += ok
            leg = rec.get("ul_leg")
            self.peer_ul_ok += bool(ok if leg is None else leg)
        return ok

    def update_link_counts(self, endpoint_stats, mec: bool) -> None:
        """UL/DL counters (docs/sitl.md): MEC-side frames + the emulator's drop records; p2p: one UL
        (sender leg) and one DL (both legs) per peer copy."""
        st = endpoint_stats
        if mec:
            self.ul_ok = st.rx_by_type.get("SWARM_STATE", 0)
            self.ul_tx = self.ul_ok + self.drops_by[("up", "SWARM_STATE")]
            self.dl_tx = st.tx_by_type.get("SWARM_GBEST", 0)
            self.dl_ok = self.dl_tx - self.drops_by[("down", "SWARM_GBEST")]
        else:
            self.ul_tx = self.dl_tx = self.peer_tx
            self.ul_ok, self.dl_ok = self.peer_ul_ok, self.peer_ok


class SwarmGuidance:
    """Guidance of dialect vehicles: SWARM_GBEST (the external-vehicle plug-in is separate)."""

    def __init__(self, send: Callable, origin):
        self.send = send  # send(sysid, msg) -> bool
        self.origin = origin
        self._geo: tuple = (None, None)  # (gbest x, y) -> (lat, lon): one conversion per gbest, not per send

    def send_gbest(self, sysid: int, round_: int, gbest_m, gbest_d: float, estimate_m) -> bool:
        key = (float(gbest_m[0]), float(gbest_m[1]))
        if self._geo[0] != key:
            lat, lon, _ = geodesy.local_to_geodetic(self.origin, gbest_m[0], gbest_m[1], 0.0)
            self._geo = (key, (float(lat), float(lon)))
        lat, lon = self._geo[1]
        return self.send(sysid, m.to_gbest(sysid, round_, gbest_m[0], gbest_m[1], gbest_d, lat, lon, estimate_m))
