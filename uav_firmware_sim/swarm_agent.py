"""SwarmAgent: the VehicleApp shell that drives the sans-IO :class:`~.agent_core.AgentCore`.

The core holds every decision of the onboard swarm agent (docs/vehicles.md, "The swarm
agent"); this shell only connects it to one :class:`~uav_firmware_sim.vehicle.SimVehicle`:
frames in (``on_message``), the completed mission uploads (``on_mission_uploaded``), the
host's ticks with the vehicle's flight status (``on_tick``); frames out through
``vehicle.send``, flight commands (:class:`~.agent_core.TakeOff`, :class:`~.agent_core.FlyTo`,
the lockstep :class:`~.agent_core.AdvanceTo`) onto the vehicle, the core's counters mirrored
into the vehicle's (``swarm_<name>``, which the host sums at exit). The brain calls go through
the host's :class:`~uav_firmware_sim.agent_batch.AgentBatch`: the agents that need one in the
same pass of the host loop share one vectorised call, with the same result per agent.

Configuration: ``python -m uav_firmware_sim --brain`` binds ``--brain-mode``, ``--swarm-agents``,
``--swarm-sysid-base`` and ``--lockstep`` into :func:`brain_app`. The ``--app`` form
(:func:`make_app`, which gets only the vehicle) reads the environment instead:
``SWARM_DT_MODE`` (dt1|dt2|p2p|rw1|rw2), ``SWARM_DT_AGENTS`` (n), ``SWARM_DT_SYSID_BASE``,
``SWARM_DT_LOCKSTEP`` (1 = lockstep); the flags default to these too.
"""

from __future__ import annotations

import logging
import os

import numpy as np

from .agent_batch import AgentBatch
from .agent_core import (DONE_NAME, END_NAME, RETRY_NAME, AdvanceTo, AgentConfig, AgentCore, AgentTiming, Flight,
                         FlyTo, TakeOff)
from .dialect import MEC_SYSID, mavlink_module

log = logging.getLogger(__name__)
mav = mavlink_module()

OFFBOARD = "OFFBOARD"
# Telemetry kept in a swarm run (wall seconds); everything else off to spare the radio.
SWARM_STREAMS_S = {mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 1.0}


# the four Flight statuses, made once (a tick of every vehicle at 50 Hz builds none)
_FLIGHTS = {a: {h: Flight(armed=a, hovering=h) for h in (False, True)} for a in (False, True)}


class SwarmAgent:
    """One vehicle's onboard swarm agent: :class:`AgentCore` on a SimVehicle (module docstring)."""

    def __init__(self, vehicle, mode: str, n_agents: int, sysid_base: int = 1, timing: AgentTiming = AgentTiming(),
                 quiet_telemetry: bool = True, lockstep: bool = False):
        draw_key = getattr(vehicle, "draw_key", (0, 0, vehicle.sysid - int(sysid_base)))
        cfg = AgentConfig(mode, int(n_agents), vehicle.sysid, int(sysid_base), tuple(int(x) for x in draw_key),
                          bool(lockstep), timing)
        # without a host, each brain call runs at once
        brain = getattr(vehicle, "agent_batch", None) or AgentBatch(immediate=True)
        self.vehicle = vehicle
        self.core = AgentCore(cfg, vehicle.mission, vehicle.grid.cell_of(vehicle.position_m), brain,
                              send=vehicle.send, act=self._act, now=lambda: vehicle.now_s, wall=vehicle.clock.wall_s,
                              on_count=self._mirror)
        if quiet_telemetry:
            for mid in list(vehicle.streams.intervals_s):
                vehicle.streams.set_interval(mid, SWARM_STREAMS_S[mid] * 1e6 if mid in SWARM_STREAMS_S else -1)

    # the core's view, for hosts, tests and benchmarks
    mode = property(lambda self: self.core.mode)
    n = property(lambda self: self.core.n)
    sysid_base = property(lambda self: self.core.cfg.sysid_base)
    max_retries = property(lambda self: self.core.max_retries)
    counters = property(lambda self: self.core.counters)
    state = property(lambda self: self.core.state)
    round = property(lambda self: self.core.round)
    started = property(lambda self: self.core.started)
    lockstep = property(lambda self: self.core.cfg.lockstep)

    def _mirror(self, name: str, k: int) -> None:
        self.vehicle.counters[f"swarm_{name}"] += k

    # ------------------------------------------------------------------ commands out
    def _act(self, cmd) -> None:
        v = self.vehicle
        if isinstance(cmd, FlyTo):
            if cmd.on_detour and v.mode in ("MISSION", "LOITER"):
                return  # AUTO flies (or has flown, and holds at the end of) the uploaded detour
            if v.mode != OFFBOARD:
                v.set_mode("GUIDED")
            v.set_position_target_m(cmd.x_m, cmd.y_m)
        elif isinstance(cmd, TakeOff):
            v.arm()
            v.takeoff()
        elif isinstance(cmd, AdvanceTo):
            self._advance(cmd)
        else:
            raise TypeError(f"unknown agent command {cmd!r}")

    def _advance(self, cmd: AdvanceTo) -> None:
        """Lockstep: the host's clock (``LockstepClock``) jumps to the round; the vehicle flies
        the last decision's move in that step and publishes its truth before it senses and
        uploads, so the link emulator's PER lookup sees the cell the brain reports."""
        v = self.vehicle
        advance = getattr(v.clock, "advance_to", None)
        if advance is None:
            return
        advance(cmd.time_s)
        v.tick()
        v.truth_round = cmd.round  # the emulator holds this round's exchanges until it has this truth
        pos = self.core.state.pos
        if np.any(np.asarray(v.cell) != pos):  # the vehicle is not on the brain's cell
            self._mirror_count("truth_off_cell")
            log.debug("sys %d round %d: vehicle at %s, brain at %s (mode %s)", v.sysid, cmd.round,
                      np.asarray(v.cell).tolist(), pos.tolist(), v.mode)
        publish = getattr(v, "publish_truth", None)
        if publish is not None:
            publish()

    def _mirror_count(self, name: str) -> None:
        self.core.counters[name] += 1
        self._mirror(name, 1)

    # ------------------------------------------------------------------ VehicleApp
    def on_message(self, vehicle, msg) -> bool:
        return self.core.on_frame(msg)

    def on_mission_uploaded(self, vehicle, items) -> None:
        self.core.on_mission([it.local_m[:2] for it in items if it.local_m is not None])

    def on_tick(self, vehicle, now_s: float) -> None:
        if now_s < self.core.idle_before_s:  # nothing due (AgentCore.on_tick would return at once)
            return
        self.core.on_tick(now_s, _FLIGHTS[bool(vehicle.armed)][vehicle.mode == "LOITER" and bool(vehicle.airborne)])

    def on_mission_finished(self, vehicle) -> None:
        """Detour flown: hold there; the next decision switches back to GUIDED/PSO."""
        return None


def brain_app(vehicle, *, mode: str, n_agents: int, sysid_base: int, lockstep: bool) -> SwarmAgent:
    """``--brain`` factory, its swarm configuration bound by the CLI (functools.partial)."""
    return SwarmAgent(vehicle, mode, n_agents, sysid_base, lockstep=lockstep)


def make_app(vehicle) -> SwarmAgent:
    """``--brain`` factory: configuration from SWARM_DT_MODE / SWARM_DT_AGENTS / SWARM_DT_SYSID_BASE."""
    mode = os.environ.get("SWARM_DT_MODE", "dt1")
    n = int(os.environ.get("SWARM_DT_AGENTS", "1"))
    base = int(os.environ.get("SWARM_DT_SYSID_BASE", "1"))
    return SwarmAgent(vehicle, mode, n, base, lockstep=os.environ.get("SWARM_DT_LOCKSTEP") == "1")


__all__ = ["AgentTiming", "DONE_NAME", "END_NAME", "MEC_SYSID", "RETRY_NAME", "SwarmAgent", "brain_app", "make_app"]
