"""``LinkEmulator``: builds the edges of a role, runs them, publishes and returns the stats."""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Mapping

import numpy as np

from missions.schema import Latency

from .config import EmulatorConfig, Keys, Role, gather_window_s
from .edges import BaseStationEdge
from .vehicle_edge import VehicleEdge
from .fate import LINK_DIRECTIONS, FateModel, TruthTable
from .frames import FrameInspector
from .loop import LinkLoop, loop_usable
from .stats import LinkStats
from .zenoh_io import Bus, ZenohBus

log = logging.getLogger(__name__)

BusFactory = Callable[[tuple, tuple, str, str], Bus]


def _zenoh_bus(listen: tuple, connect: tuple, name: str, mode: str) -> Bus:
    return ZenohBus(listen, connect, name=name, mode=mode)


def mission_per_maps(mission) -> dict[str, np.ndarray]:
    """UL and DL PER maps of a mission from ``link_emulator.per_map.per_map``."""
    from link_emulator.per_map import per_map

    return {d: per_map(mission, direction=d) for d in LINK_DIRECTIONS}


def timing_summary(edges: list) -> dict:
    """Where the added latency comes from, per edge: ``release_late`` (send time - modelled
    release time) and ``ingress_wait`` (read time - kernel receive time; only with kernel
    stamps, else n 0), each ``TimingHistogram.summary_ms``."""
    out = {}
    for e in edges:
        name = "vehicle_edge" if isinstance(e, VehicleEdge) else "bs_edge"
        out[name] = {"release_late": e.scheduler.lateness.summary_ms(), "ingress_wait": e.ingress_wait.summary_ms()}
    if len(edges) == 2 and edges[0].scheduler is edges[1].scheduler:  # one loop: one release heap for both
        out["vehicle_edge"]["release_late"] = out["bs_edge"]["release_late"] = {"shared": True, **out["bs_edge"]["release_late"]}
    return out


class LinkEmulator:
    """The emulator in-process: ``start()``, ``stats()``, ``stop() -> final stats``.

    ``mission`` gives the grid, base-station cell, PER maps and latency model; it may be
    None for a vehicle-edge or with ``config.per_override`` (then latency from
    ``config.latency`` or the schema default). ``per_maps`` ({"ul","dl"} -> (H, W)) replaces
    the mission's PER maps (tests, experiments).
    """

    def __init__(
        self,
        config: EmulatorConfig,
        mission=None,
        *,
        per_maps: Mapping[str, np.ndarray] | None = None,
        clock: Callable[[], float] = time.time,
        bus_factory: BusFactory = _zenoh_bus,
        inspector: FrameInspector | None = None,
    ) -> None:
        self.config, self.mission, self.clock = config, mission, clock
        self._bus_factory = bus_factory
        self._per_maps = per_maps
        self._inspector = inspector
        self.stats_obj = LinkStats(config.run_id, config.role.value, clock)
        self.keys = Keys(config.run_id)
        self.vehicle_edge: VehicleEdge | None = None
        self.bs_edge: BaseStationEdge | None = None
        self._buses: list[Bus] = []
        self._stats_bus: Bus | None = None
        self._stop_evt = threading.Event()
        self._stats_thread: threading.Thread | None = None
        self._started = False
        self._final: dict | None = None
        self._loop: LinkLoop | None = None  # both edges on one thread (_make_loop)

    # -- life cycle -----------------------------------------------------------------------
    def start(self) -> "LinkEmulator":
        """Open the Zenoh sessions and sockets and start serving. Raises on bad setup."""
        cfg = self.config
        try:
            if cfg.role in (Role.BOTH, Role.BS_EDGE):
                self._start_bs_edge()
            if cfg.role in (Role.BOTH, Role.VEHICLE_EDGE):
                self._start_vehicle_edge()
        except BaseException:
            for edge in (self.vehicle_edge, self.bs_edge):
                if edge is not None:
                    edge.stop()
            self._shutdown()
            raise
        self._stats_bus = self._buses[0]
        self._wait_connected()
        self._stats_thread = threading.Thread(target=self._stats_loop, name="link-stats", daemon=True)
        self._stats_thread.start()
        self._started = True
        return self

    def _start_bs_edge(self) -> None:
        cfg, mission = self.config, self.mission
        latency = self._latency()
        truth = per_maps = bs_cell = None
        if cfg.per_override is None:
            if mission is None:
                raise ValueError("the bs-edge needs a mission (or a constant --per)")
            truth = TruthTable(mission.grid)
            per_maps = self._per_maps if self._per_maps is not None else mission_per_maps(mission)
            bs_cell = mission.base_station_cell
        elif mission is not None:
            truth = TruthTable(mission.grid)  # tracked for the stats even when PER is constant
        fate = FateModel(  # streams for every vehicle of the run: a shard draws the DL leg of p2p copies to others
            cfg.all_sysids, cfg.seed, truth=truth, per_maps=per_maps, base_station_cell=bs_cell,
            per_override=cfg.per_override, unknown_truth=cfg.unknown_truth,
            draw_key=(cfg.seed, cfg.run_index, cfg.sysid_base),
        )
        listen, connect = cfg.endpoints("bs")
        bus = self._bus_factory(listen, connect, "bs-edge", cfg.zenoh_mode)
        self._buses.append(bus)
        self.bs_edge = BaseStationEdge(
            cfg, bus, self.stats_obj, self.clock, fate=fate, truth=truth, latency=latency,
            inspector=self._inspector or FrameInspector(), loop=self._make_loop(),
        )
        self.bs_edge.start()

    def _latency(self) -> Latency:
        """The latency model: the config's, else the mission's, else the schema default."""
        mission = self.mission
        return self.config.latency or (mission.config.latency if mission is not None else Latency())

    def _shared(self) -> bool:
        """Both edges in this process on one Zenoh session (link/up and link/down by direct calls)."""
        cfg = self.config
        return cfg.role is Role.BOTH and cfg.shared_session  # with --zenoh-connect too (a shard of a sharded run)

    def _make_loop(self) -> LinkLoop | None:
        """One thread for both edges (``loop.LinkLoop``) where it applies: one session, not
        lockstep (there a datagram leaves when decided, by the deciding thread), the wall clock."""
        cfg = self.config
        if self._shared() and cfg.one_loop and not cfg.lockstep and loop_usable(self.clock):
            self._loop = LinkLoop(self.clock, gather_window_s(cfg, self._latency()))
        return self._loop

    def _start_vehicle_edge(self) -> None:
        cfg = self.config
        shared = self._shared() and self.bs_edge is not None
        if shared:
            # Both edges in one process, no router: one Zenoh session. link/up and link/down
            # pass between the edges by direct calls (no TCP hop, no Zenoh callback thread) and
            # are still published to every other session under the same keys.
            bus = self.bs_edge.bus
        else:
            listen, connect = cfg.endpoints("vehicle")
            bus = self._bus_factory(listen, connect, "vehicle-edge", cfg.zenoh_mode)
            self._buses.append(bus)
        self.vehicle_edge = VehicleEdge(self.config, bus, self.stats_obj, self.clock, loop=self._loop if shared else None)
        if shared:
            self.vehicle_edge.local_up = self.bs_edge.arrive_up
            self.vehicle_edge.local_pass = (self.bs_edge.decide_arrivals if self.config.lockstep
                                            else self.bs_edge.decide_pass)
            self.bs_edge.connect_local(self.vehicle_edge.deliver_down_many, self.vehicle_edge.sockets)
        self.vehicle_edge.start()

    def _wait_connected(self, timeout_s: float = 3.0) -> None:
        """Wait until each edge's subscriptions are visible to the other (role both)."""
        pairs = []
        sysid = self.config.sysid_base
        if self.vehicle_edge is not None and self.bs_edge is not None and self.vehicle_edge.bus is not self.bs_edge.bus:
            pairs = [(self.vehicle_edge.bus, self.keys.up(sysid)), (self.bs_edge.bus, self.keys.down(sysid))]
        for bus, key in pairs:
            wait = getattr(bus, "wait_matching", None)
            if wait is not None and not wait(key, timeout_s):
                log.warning("no subscriber matched %s after %.1f s", key, timeout_s)

    def zenoh_locators(self) -> list[str]:
        """Where this emulator's Zenoh sessions listen (ports from the OS resolved); [] if none."""
        out: list[str] = []
        for bus in self._buses:
            get = getattr(bus, "locators", None)
            if get is not None and getattr(bus, "listen", ()):
                out += [x for x in get() if x not in out]
        return out

    def stop(self) -> dict:
        """Stop everything, publish the final stats once and return them (idempotent)."""
        if self._final is not None:
            return self._final
        self._stop_evt.set()
        try:
            if self._stats_thread is not None:
                self._stats_thread.join(timeout=5.0)
            for edge in (self.vehicle_edge, self.bs_edge):
                if edge is not None:
                    edge.stop()
            self._final = self.stats(final=True)
            self._publish_stats(self._final)
        finally:
            self._shutdown()
        return self._final

    def _shutdown(self) -> None:
        for bus in self._buses:
            try:
                bus.close()
            except Exception:  # closing must not mask the original error
                log.exception("closing a Zenoh session failed")
        self._buses.clear()

    def __enter__(self) -> "LinkEmulator":
        return self.start() if not self._started else self

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- introspection --------------------------------------------------------------------
    @property
    def started(self) -> bool:
        return self._started

    @property
    def vehicle_ports(self) -> dict[int, int]:
        """sysid -> emulator UDP port the vehicle talks to."""
        return self.vehicle_edge.ports if self.vehicle_edge else {}

    @property
    def mec_side_ports(self) -> dict[int, int]:
        """sysid -> local UDP port the MEC sees as that vehicle."""
        return self.bs_edge.mec_side_ports if self.bs_edge else {}

    def stats(self, final: bool = False) -> dict:
        extra: dict = {"final": final, "config": self._config_summary()}
        if self.bs_edge is not None:
            extra["mec_side_ports"] = {str(k): v for k, v in self.bs_edge.mec_side_ports.items()}
            if self.bs_edge.truth is not None:
                extra["truth_cells"] = {str(k): v for k, v in self.bs_edge.truth.known().items()}
        if self.vehicle_edge is not None:
            extra["vehicle_ports"] = {str(k): v for k, v in self.vehicle_edge.ports.items()}
        extra["rate_limit"] = {name: e.flood.snapshot() for name, e in
                               (("vehicle_edge", self.vehicle_edge), ("mec_side", self.bs_edge)) if e is not None}
        if self.bs_edge is not None:
            extra["faults"] = self.bs_edge.faults.snapshot(self.clock())
        edges = [e for e in (self.vehicle_edge, self.bs_edge) if e is not None]
        extra["scheduler_max_lateness_s"] = max((e.scheduler.max_lateness_s for e in edges), default=0.0)
        extra["timing"] = timing_summary(edges)
        return self.stats_obj.snapshot(**extra)

    def _config_summary(self) -> dict:
        c = self.config
        return {
            "vehicles": c.n_vehicles, "sysid_base": c.sysid_base, "seed": c.seed, "speedup": c.speedup,
            "shard": f"{c.shard[0] + 1}/{c.shard[1]}", "served_sysids": [c.sysids[0], c.sysids[-1]],
            "per_override": c.per_override, "latency_enabled": c.latency_enabled,
            "unknown_truth": c.unknown_truth.value, "mec": f"{c.mec_host}:{c.mec_port}",
            "rate_limit": c.rate_limit.as_dict(), "blackouts": [list(b) for b in c.blackouts],
        }

    # -- stats publishing -----------------------------------------------------------------
    def _stats_loop(self) -> None:
        while not self._stop_evt.wait(self.config.stats_period_s):
            self._publish_stats(self.stats())

    def _publish_stats(self, snap: dict) -> None:
        bus = self._stats_bus
        if bus is None:
            return
        try:
            bus.publish(self.keys.stats, json.dumps(snap).encode(), lossless=False)
        except Exception:
            log.exception("publishing link stats failed")
