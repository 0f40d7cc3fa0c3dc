"""Plain parts of the MEC's round loop: clock, configuration, run totals, SWARM guidance."""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

from link_emulator.emulator.packets import FIELDS
from missions import geodesy

from . import messages as m


def record_columns(rec: dict) -> dict:
    """One per-datagram record (a dict) as a batch of one in columns, with the defaults a record
    may leave out (message ``"?"``, delivered)."""
    defaults = {"msg": "?", "delivered": True}
    return {**{name: [rec.get(name, defaults.get(name))] for name in FIELDS}, "n": 1}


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
    detours_unready: int = 0  # assistance requests not planned: the planner was still building its roadmap
    external_reports: int = 0  # observations of external vehicles folded into the twins
    msgs_by_type: Counter = field(default_factory=Counter)
    drops_by: Counter = field(default_factory=Counter)  # (direction, message) -> dropped datagrams

    def count_records(self, cols: dict) -> None:
        """Account a batch of the link emulator's per-datagram records, in columns
        (``link_emulator.emulator.packets``: ``"n"`` and one list per field): datagrams, messages
        by type, drops by (direction, message) and the p2p peer copies. Whole columns at a time,
        no dict per datagram (at 1,000 vehicles the MEC gets ~10,000 records a round)."""
        msgs, dirs, dl = cols["msg"], cols["dir"], cols["delivered"]
        self.datagrams += cols["n"]
        self.msgs_by_type.update(msgs)
        for i in [i for i, ok in enumerate(dl) if not ok]:
            self.drops += 1
            self.drops_by[(dirs[i], msgs[i])] += 1
        if "peer" in dirs:
            legs = cols["ul_leg"]
            for i in [i for i, d in enumerate(dirs) if d == "peer" and msgs[i] == "SWARM_STATE"]:
                ok = bool(dl[i])
                self.peer_tx += 1
                self.peer_ok += ok
                self.peer_ul_ok += bool(ok if legs[i] is None else legs[i])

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
        self._geo: tuple = (None, None)  # (gbest_m, (lat, lon)): the round's gbest goes to every vehicle

    def send_gbest(self, sysid: int, round_: int, gbest_m, gbest_d: float, estimate_m) -> bool:
        key = (float(gbest_m[0]), float(gbest_m[1]))
        if self._geo[0] != key:
            self._geo = (key, geodesy.local_to_geodetic(self.origin, key[0], key[1], 0.0)[:2])
        lat, lon = self._geo[1]
        return self.send(sysid, m.to_gbest(sysid, round_, gbest_m[0], gbest_m[1], gbest_d,
                                           float(lat), float(lon), estimate_m))
