"""External vehicles of one MEC: discovery, one :class:`ExternalAgent` each, a shared twin.

``ExternalFleet.on_message(msg)`` takes every accepted frame from vehicles the registry
classified as external; an agent is created on a vehicle's first autopilot HEARTBEAT.
Their observations go through the MEC's agent twins (``gcs_mec.twin.twin_update`` /
``select_gbest``, the same functions the coordinator and the batch engine use) unless a
``gbest_source`` (the coordinator's twin over all vehicles) is injected.
"""

from __future__ import annotations

import logging
from typing import Callable

import numpy as np

from gcs_mec.mec import messages as mm
from gcs_mec.twin import init_twin, select_gbest, twin_update
from uav_firmware_sim.brain.state import params_from_mission
from uav_firmware_sim.dialect import MEC_SYSID, mavlink_module

from . import autopilot_modes as am
from .adapter import GUIDING_PHASES, ExternalAgent, GbestSource, GuidanceConfig
from .small_fleet import FleetGuide

log = logging.getLogger(__name__)
mav = mavlink_module()

_NOT_VEHICLES = {mav.MAV_TYPE_GCS, mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_TYPE_GIMBAL, mav.MAV_TYPE_ADSB}
EXTERNAL_SEED_KEY = 0xE7  # spawn_key tag of the external agents' generators


class SharedTwin:
    """Agent twins of the external vehicles (tau = 0), one slot per system id.

    Slots are never shared: a vehicle that arrives when every slot is taken is refused
    (``refused``; its observations are not stored, it flies the others' gbest), never
    wrapped into a used slot. The MEC's admission cap (``Registry.max_vehicles``) keeps
    this from happening in ``serve``.
    """

    def __init__(self, max_agents: int = 64) -> None:
        self.slots: dict[int, int] = {}
        self.refused: set[int] = set()
        self.twin = init_twin((), max_agents, 0)
        self.t = 0

    def update(self, report: mm.StateReport, grid) -> tuple[np.ndarray, float, bool]:
        """Store one observation, return the twin's gbest ``(cell, d_m, has)``."""
        n = self.twin.pos.shape[-2]
        slot = self.slots.get(report.sysid)
        if slot is None and len(self.slots) >= n:
            if report.sysid not in self.refused:
                self.refused.add(report.sysid)
                log.warning("no twin slot left for external vehicle %d (%d in use); its observations are not stored",
                            report.sysid, n)
            cell, best_d, has = select_gbest(self.twin)
            return np.asarray(cell), float(best_d), bool(has)
        if slot is None:
            slot = self.slots[report.sysid] = len(self.slots)
        ok = np.zeros(n, dtype=bool)
        ok[slot] = True
        pos = np.zeros((n, 2), dtype=np.int64)
        pos[slot] = grid.cell_of(np.array([report.x_m, report.y_m]))
        d = np.full(n, np.inf)
        d[slot] = report.distance_m
        self.twin = twin_update(self.twin, ok, pos, d, self.t, 0)
        self.t += 1
        cell, best_d, has = select_gbest(self.twin)
        return np.asarray(cell), float(best_d), bool(has)


class ExternalFleet:
    """All external vehicles of one MEC; ``send(sysid, msg)`` and ``now()`` are injected."""

    def __init__(self, mission, send: Callable[[int, object], object], now: Callable[[], float],
                 config: GuidanceConfig = GuidanceConfig(), planner=None, seed: int = 0,
                 gbest_source: GbestSource | None = None, max_agents: int = 64, on_detour=None) -> None:
        self.mission = mission
        self.send = send
        self.now = now
        self.config = config
        self.planner = planner
        self.seed = int(seed)
        self.params = params_from_mission(mission)
        self.twin = SharedTwin(max_agents)
        self.gbest_source = gbest_source or (lambda report: self.twin.update(report, mission.grid))
        self.on_detour = on_detour
        self.agents: dict[int, ExternalAgent] = {}
        self.ignored: dict[int, str] = {}
        self.reports: list[mm.StateReport] = []
        self.small = FleetGuide(mission, config.small_fleet) if config.small_fleet is not None else None

    def _agent_for(self, msg) -> ExternalAgent | None:
        sysid = msg.get_srcSystem()
        agent = self.agents.get(sysid)
        if agent is not None or sysid in self.ignored or msg.get_type() != "HEARTBEAT":
            return agent
        if msg.type in _NOT_VEHICLES or not am.supports(msg.autopilot):
            self.ignored[sysid] = f"MAV_TYPE {msg.type} MAV_AUTOPILOT {msg.autopilot}"
            log.info("sysid %d is not a guidable autopilot (%s); ignored", sysid, self.ignored[sysid])
            return None
        ss = np.random.SeedSequence(self.seed, spawn_key=(EXTERNAL_SEED_KEY, sysid))
        agent = ExternalAgent(sysid, self.mission, self.params, np.random.Generator(np.random.PCG64(ss)),
                              send=lambda m, s=sysid: self.send(s, m), now=self.now, config=self.config,
                              planner=self.planner, gbest_source=self.gbest_source,
                              compid=msg.get_srcComponent(), on_detour=self.on_detour, small_fleet=self._small_hook())
        self.agents[sysid] = agent
        log.info("external vehicle %d (%s) joined", sysid,
                 {mav.MAV_AUTOPILOT_PX4: "PX4", mav.MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot"}.get(msg.autopilot, "generic, PX4 modes"))
        return agent

    def _small_hook(self):
        """The small-fleet rule for a new agent; it counts the vehicles still guidable each time."""
        if self.small is None:
            return None
        size = lambda: sum(a.phase != "failed" for a in self.agents.values())  # noqa: E731
        return lambda report, cell, located: self.small.move(report, cell, located, size())

    @property
    def estimate_m(self):
        """The small-fleet rule's leak estimate (x, y) m, or None (rule off or estimate ill-posed)."""
        if self.small is None:
            return None
        est = self.small.status()["estimate_m"]
        return None if est is None else np.asarray(est, float)

    def on_message(self, msg) -> None:
        """Feed one accepted frame (any vehicle; non-autopilots and dialect vehicles are ignored).

        Frames addressed to another system (a ground station's COMMAND_ACK or mission
        protocol, with ``serve --gcs-out``) are not for the MEC and are ignored.
        """
        if getattr(msg, "target_system", 0) not in (0, MEC_SYSID):
            return
        if msg.get_type().startswith("SWARM_"):
            self._dialect(msg.get_srcSystem())
            return
        agent = self._agent_for(msg)
        if agent is not None:
            agent.on_message(msg)

    def _dialect(self, sysid: int) -> None:
        """A vehicle that speaks SWARM_*: it runs its own brain; never guide it as external."""
        if sysid in self.ignored:
            return
        self.ignored[sysid] = "speaks the swarm_dt dialect (guided by the round coordinator)"
        agent = self.agents.pop(sysid, None)
        log.info("sysid %d %s%s", sysid, self.ignored[sysid], "; external guidance stopped" if agent else "")

    def poll(self) -> list[mm.StateReport]:
        """Advance every agent; returns the observations made (also kept in ``reports``)."""
        out = []
        for agent in self.agents.values():
            try:
                rep = agent.poll()
            except Exception:  # one vehicle's failure never stops the others
                log.exception("external vehicle %d: guidance error", agent.sysid)
                agent.phase, agent.reason = "failed", "internal error (see log)"
                continue
            if rep is not None:
                out.append(rep)
        self.reports.extend(out)
        return out

    def send_gbest(self, sysid: int, round_: int, gbest_m, gbest_d: float, estimate_m=None) -> bool:
        """Coordinator guidance-plugin interface: the round's gbest for one external vehicle."""
        agent = self.agents.get(sysid)
        if agent is None:
            return False
        agent.set_gbest(self.mission.grid.cell_of(np.asarray(gbest_m, float)), gbest_d, True)
        return True

    def guides(self, sysid: int) -> bool:
        """True while the MEC flies vehicle ``sysid`` (takeoff, engage, guiding, detour)."""
        agent = self.agents.get(sysid)
        return agent is not None and agent.phase in GUIDING_PHASES

    def statuses(self) -> dict[int, dict]:
        return {s: a.status().__dict__ for s, a in self.agents.items()}


__all__ = ["ExternalFleet", "SharedTwin"]
