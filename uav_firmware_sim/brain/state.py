"""Frozen state, inputs, outputs and parameters of the onboard transition (arrays, any batch shape)."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from missions.grid import OccupancyGrid


@dataclass(frozen=True)
class BrainParams:
    """Everything the onboard logic needs besides its state; cells are grid cells."""

    grid: OccupancyGrid
    v_max_cells: float
    w: float = 0.7298
    c1: float = 1.49618
    c2: float = 1.49618
    r_low: float = -1.0
    r_high: float = 1.0
    perturbation_cells: float = 1.0
    located_d_m: float = 9.0  # measured distance at which an agent considers the leak found
    gbest_region_cells: float = 5.0  # closer than this to gbest without locating -> random walk
    explore_iterations: int = 20  # random-walk iterations after reaching the gbest region unsuccessfully
    assist_after_traps: int = 2  # consecutive Traps before an assistance request (1 = at once)
    rw_candidates: int = 8
    random_walk: str = "correlated"  # "independent": the paper's memoryless walk (pso.random_walk)
    hover_every_failure: bool = False  # dt2/rw2 hover in every failed round (twin.dt2_hover, the paper)
    repair_steps: int = 8
    detour_slots: int = 32


@dataclass(frozen=True)
class AgentState:
    """Per-agent memory. Shapes: B = batch shape, K = detour slots."""

    pos: np.ndarray  # (B, 2) int64 cell
    vel: np.ndarray  # (B, 2) float cells/iteration
    pbest: np.ndarray  # (B, 2) int64
    pbest_d: np.ndarray  # (B,) float metres (inf before the first reading)
    d: np.ndarray  # (B,) float last reading, metres
    gbest: np.ndarray  # (B, 2) int64 cached global best
    gbest_d: np.ndarray  # (B,) float metres
    has_gbest: np.ndarray  # (B,) bool
    detour: np.ndarray  # (B, K, 2) int64 waypoints
    detour_len: np.ndarray  # (B,) int64
    detour_idx: np.ndarray  # (B,) int64 next waypoint
    located: np.ndarray  # (B,) bool: own reading says the leak is found (sticky)
    assist_pending: np.ndarray  # (B,) bool: trapped with DT available, ask for a detour
    trap_count: np.ndarray  # (B,) int64 consecutive Traps
    explore_left: np.ndarray  # (B,) int64 remaining exploration (random-walk) iterations
    heading: np.ndarray  # (B, 2) float unit heading of the random walk (0 = none)
    hovered: np.ndarray  # (B,) bool: hovered last round after a failed exchange (dt2/rw2)


@dataclass(frozen=True)
class StepInputs:
    """What reached the agent this iteration (broadcastable to the batch shape)."""

    got_gbest: np.ndarray  # (B,) bool: downlink (or peer exchange) delivered a gbest
    gbest: np.ndarray  # (B, 2) int64
    gbest_d: np.ndarray  # (B,) float
    detour: np.ndarray | None = None  # (B, K, 2) int64 new detour, or None
    detour_len: np.ndarray | None = None  # (B,) int64, 0 = no new detour
    may_request_assist: bool | np.ndarray = False  # DT modes (obstacle twin available)
    stationary_on_failure: bool | np.ndarray = False  # dt2 / rw2: hover when the link failed


@dataclass(frozen=True)
class StepOutputs:
    moved: np.ndarray  # (B,) bool: position changed
    trap: np.ndarray  # (B,) bool: the PSO candidate was a Trap
    assist_request: np.ndarray  # (B,) bool
    random_walk: np.ndarray  # (B,) bool: this move was a random-walk step
    candidate: np.ndarray  # (B, 2) int64 the PSO candidate (pos where no PSO step)
    repaired: np.ndarray  # (B,) bool: a trapped candidate was shrunk to a valid move


def init_agents(pos, detour_slots: int = 32) -> AgentState:
    """Fresh agents at ``pos`` (B, 2): no readings, no gbest, no detour, zero velocity."""
    p = np.asarray(pos, dtype=np.int64)
    b = p.shape[:-1]
    return AgentState(
        pos=p.copy(),
        vel=np.zeros(p.shape, dtype=float),
        pbest=p.copy(),
        pbest_d=np.full(b, np.inf),
        d=np.full(b, np.nan),
        gbest=p.copy(),
        gbest_d=np.full(b, np.inf),
        has_gbest=np.zeros(b, dtype=bool),
        detour=np.zeros(b + (detour_slots, 2), dtype=np.int64),
        detour_len=np.zeros(b, dtype=np.int64),
        detour_idx=np.zeros(b, dtype=np.int64),
        located=np.zeros(b, dtype=bool),
        assist_pending=np.zeros(b, dtype=bool),
        trap_count=np.zeros(b, dtype=np.int64),
        explore_left=np.zeros(b, dtype=np.int64),
        heading=np.zeros(p.shape, dtype=float),
        hovered=np.zeros(b, dtype=bool),
    )


def params_from_mission(mission, grid: OccupancyGrid | None = None) -> BrainParams:
    """BrainParams from a :class:`missions.Mission` (PSO table, motion, sensor, convergence)."""
    cfg = mission.config
    g = mission.grid if grid is None else grid
    res = g.resolution_m
    v_max = mission.v_max_cells
    return BrainParams(
        grid=g,
        v_max_cells=v_max,
        w=cfg.pso.w,
        c1=cfg.pso.c1,
        c2=cfg.pso.c2,
        r_low=cfg.pso.r_low,
        r_high=cfg.pso.r_high,
        perturbation_cells=cfg.pso.perturbation_m / res,
        located_d_m=max(cfg.convergence.radius_m - cfg.sensor.distance_noise_m, 0.0),
        gbest_region_cells=cfg.convergence.gbest_region_m / res,
        explore_iterations=cfg.pso.explore_iterations,
        assist_after_traps=cfg.pso.assist_after_traps,
        random_walk=cfg.pso.random_walk,
        hover_every_failure=cfg.twin.dt2_hover == "every_failure",
        detour_slots=cfg.planner.max_detour_waypoints,
    )


def take(state, index):
    """Select along the leading axes of every array field (e.g. keep the active runs)."""
    return replace(state, **{f.name: getattr(state, f.name)[index] for f in fields(state) if isinstance(getattr(state, f.name), np.ndarray)})
