"""Small-fleet guidance on the MEC: fly to the multilateration estimate, or make it well-posed.

PSO needs a swarm; field teams fly 1 to 5 drones. With fewer than ``below`` vehicles the
MEC keeps every (position, distance) reading it received in a ring buffer, multilaterates
the leak from all of them (:func:`gcs_mec.twin.estimate.multilaterate`) and guides:

- **estimate trusted** (at least ``min_readings`` readings, RMS residual <= ``residual_max_m``
  and 1-sigma position uncertainty <= max(``sigma_max_m``, ``sigma_rel`` x the best
  reading), i.e. accurate for how far away it is): every vehicle flies to the estimate;
- **otherwise** each vehicle flies a triangular spiral around the best reading (vertex k at
  circumradius ``pattern_radius_m + k * pattern_growth_m``, 120 degrees apart, vehicles
  offset by 120/N degrees). Readings on a triangle are never collinear, so a few vertices
  make the estimate well-posed. A vertex is done when reached (within one v_max step) or
  after ``leg_timeout_iter`` iterations; every third vertex re-centres the spiral on the
  best reading so far.

The uncertainty is ``noise_std_m / sqrt(lambda_min(J^T J))`` with J the unit vectors from
the readings to the estimate (noise x GDOP): readings along one line leave J^T J singular
(the mirror ambiguity), so the rule never trusts them. Moves are obstacle-safe: a straight
step (<= v_max, ``brain.pso.candidate``) when the whole segment to the goal is free
(``brain.validation.segment_blocked``), otherwise ``detour`` asks the caller for a planner
detour to the goal. Pure numpy, any batch shape ``B`` before the agent axis ``N``; no I/O,
no randomness. The batch engine (``run_batch(..., small_fleet=cfg)``) and ``serve``
(``gcs_mec.external``) call these same functions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from uav_firmware_sim.brain.pso import candidate, clip_speed
from uav_firmware_sim.brain.validation import repair, segment_blocked, trap

from .estimate import multilaterate

SMALL_FLEET_CHOICES = ("auto", "off")
DEFAULT_BELOW = 5


@dataclass(frozen=True)
class SmallFleetConfig:
    """Parameters of the small-fleet rule (metres, iterations)."""

    below: int = DEFAULT_BELOW  # the rule runs while the fleet has fewer vehicles than this
    min_readings: int = 5
    residual_max_m: float = 2.0  # trust: RMS residual of the fit at most this ...
    sigma_max_m: float = 3.0  # ... and 1-sigma position uncertainty (noise x GDOP) at most this,
    sigma_rel: float = 0.1  # or this fraction of the best reading (a heading error of ~6 degrees)
    noise_std_m: float = 1.0 / math.sqrt(3.0)  # reading noise std (U[-b, b]: b / sqrt 3)
    pattern_radius_m: float = 15.0  # first vertex's distance from the best reading
    pattern_growth_m: float = 5.0  # added per vertex (a triangular spiral)
    leg_timeout_iter: int = 12  # give a vertex up after this many iterations
    replan_m: float = 10.0  # a detour being flown is replaced when the goal moved farther than this
    memory: int = 512  # readings kept (ring buffer, oldest overwritten)

    def active(self, n_vehicles: int) -> bool:
        """Whether the rule guides a fleet of ``n_vehicles`` (``auto``: fewer than ``below``)."""
        return 0 < int(n_vehicles) < self.below


def config_for(choice: str, below: int = DEFAULT_BELOW, mission=None) -> SmallFleetConfig | None:
    """``--small-fleet auto|off`` (+ threshold) -> a config, or None for off.

    With a mission, the noise comes from ``sensor.distance_noise_m`` (b / sqrt 3) and the
    pattern scales with the v_max step (3 steps to the first vertex, one more per vertex).
    """
    if choice not in SMALL_FLEET_CHOICES:
        raise ValueError(f"small fleet: expected one of {', '.join(SMALL_FLEET_CHOICES)}, got {choice!r}")
    if int(below) < 1:
        raise ValueError(f"small fleet: the size threshold must be at least 1, got {below}")
    if choice == "off":
        return None
    if mission is None:
        return SmallFleetConfig(below=int(below))
    cfg = mission.config
    v_max_m = cfg.motion.v_max_m_per_iter
    noise = max(cfg.sensor.distance_noise_m, 1e-3 * mission.grid.resolution_m) / math.sqrt(3.0)
    return SmallFleetConfig(below=int(below), noise_std_m=noise, pattern_radius_m=3.0 * v_max_m,
                            pattern_growth_m=v_max_m)


@dataclass(frozen=True)
class SmallFleetState:
    """The MEC's readings and each vehicle's place in the pattern (M = ``memory``)."""

    pos_m: np.ndarray  # (B, M, 2) reading positions
    d_m: np.ndarray  # (B, M) readings (NaN: empty slot)
    head: np.ndarray  # (B,) int64 next slot to write
    anchor_m: np.ndarray  # (B, N, 2) centre of each vehicle's current pattern lap
    vertex: np.ndarray  # (B, N) int64 pattern vertex the vehicle flies to
    leg_age: np.ndarray  # (B, N) int64 iterations spent on that vertex
    sent_goal: np.ndarray  # (B, N, 2) int64 goal of the guidance last delivered (-1: none)


@dataclass(frozen=True)
class Guidance:
    """This iteration's guidance (cells; ``step`` is a valid straight move, or ``pos``)."""

    goal: np.ndarray  # (B, N, 2) where the vehicle is sent
    deliver: np.ndarray  # (B, N) bool: send this guidance now
    step: np.ndarray  # (B, N, 2) next straight move toward it (== pos when blocked)
    detour: np.ndarray  # (B, N) bool: the straight segment is blocked, plan a detour to goal
    trusted: np.ndarray  # (B,) bool: goal = estimate (else the pattern)
    estimate_m: np.ndarray  # (B, 2) NaN when ill-posed
    rms_m: np.ndarray  # (B,)
    sigma_m: np.ndarray  # (B,)


def init_small_fleet(batch_shape: tuple, n_agents: int, cfg: SmallFleetConfig) -> SmallFleetState:
    b = tuple(batch_shape)
    return SmallFleetState(
        pos_m=np.zeros(b + (cfg.memory, 2)), d_m=np.full(b + (cfg.memory,), np.nan),
        head=np.zeros(b, np.int64), anchor_m=np.full(b + (n_agents, 2), np.nan),
        vertex=np.zeros(b + (n_agents,), np.int64), leg_age=np.zeros(b + (n_agents,), np.int64),
        sent_goal=np.full(b + (n_agents, 2), -1, np.int64))


def record(state: SmallFleetState, ok, pos_m, d_m) -> SmallFleetState:
    """Append the readings ``ok`` (B, N) of agents at ``pos_m`` (B, N, 2) that reached the MEC."""
    ok = np.asarray(ok, bool) & np.isfinite(d_m)
    m = state.d_m.shape[-1]
    rank = np.cumsum(ok, axis=-1) - 1  # slot offset of each accepted reading
    slot = (state.head[..., None] + rank) % m
    bidx = np.nonzero(ok)
    sl = slot[bidx]
    lead = bidx[:-1]
    pos, d = state.pos_m.copy(), state.d_m.copy()
    pos[lead + (sl,)] = np.asarray(pos_m, float)[bidx]
    d[lead + (sl,)] = np.asarray(d_m, float)[bidx]
    return replace(state, pos_m=pos, d_m=d, head=(state.head + ok.sum(-1)) % m)


def uncertainty_m(positions_m, distances_m, estimate_m, noise_std_m: float):
    """1-sigma position uncertainty of a range fix: noise / sqrt(lambda_min(J^T J)) (inf if singular)."""
    p = np.asarray(positions_m, float)
    valid = np.isfinite(distances_m) & np.all(np.isfinite(p), axis=-1)
    diff = np.asarray(estimate_m, float)[..., None, :] - p
    u = diff / np.maximum(np.hypot(diff[..., 0], diff[..., 1]), 1e-9)[..., None]
    u = np.where(valid[..., None], u, 0.0)
    jtj = np.einsum("...mi,...mj->...ij", u, u)
    tr = jtj[..., 0, 0] + jtj[..., 1, 1]
    det = jtj[..., 0, 0] * jtj[..., 1, 1] - jtj[..., 0, 1] ** 2
    lam = 0.5 * (tr - np.sqrt(np.maximum(tr * tr - 4.0 * det, 0.0)))
    sigma = noise_std_m / np.sqrt(np.maximum(lam, 1e-300))
    return np.where(np.isfinite(sigma) & (lam > 1e-12), sigma, np.inf)


def leak_estimate(state: SmallFleetState, cfg: SmallFleetConfig):
    """``(estimate_m (B, 2), rms_m (B,), sigma_m (B,), trusted (B,))`` from every reading kept."""
    est, rms = multilaterate(state.pos_m, state.d_m)
    sigma = np.where(np.isfinite(rms), uncertainty_m(state.pos_m, state.d_m, np.nan_to_num(est), cfg.noise_std_m),
                     np.inf)
    n = np.isfinite(state.d_m).sum(-1)
    d_min = np.min(np.where(np.isfinite(state.d_m), state.d_m, np.inf), axis=-1)  # best reading (inf: none)
    bound = np.maximum(cfg.sigma_max_m, cfg.sigma_rel * d_min)
    trusted = (n >= cfg.min_readings) & (rms <= cfg.residual_max_m) & (sigma <= bound)
    return est, rms, sigma, trusted


def _best_reading_m(state: SmallFleetState, fallback_m):
    d = np.where(np.isfinite(state.d_m), state.d_m, np.inf)
    k = np.argmin(d, axis=-1)
    best = np.take_along_axis(state.pos_m, k[..., None, None], axis=-2)[..., 0, :]
    has = np.isfinite(np.take_along_axis(d, k[..., None], axis=-1)[..., 0])
    return np.where(has[..., None, None], best[..., None, :], fallback_m)  # (B, N, 2)


def pattern_target_m(anchor_m, vertex, agent_index, n_agents: int, cfg: SmallFleetConfig):
    """Vertex ``vertex`` of agent ``agent_index``'s triangular spiral around ``anchor_m``."""
    k = np.asarray(vertex, float)
    theta = 0.5 * np.pi + (2.0 * np.pi / 3.0) * (k + np.asarray(agent_index, float) / max(n_agents, 1))
    r = cfg.pattern_radius_m + cfg.pattern_growth_m * k
    return np.asarray(anchor_m, float) + r[..., None] * np.stack([np.cos(theta), np.sin(theta)], axis=-1)


def guide(state: SmallFleetState, grid, pos, located, reachable, following, cfg: SmallFleetConfig,
          v_max_cells: float):
    """One iteration of the rule for agents at cells ``pos`` (B, N, 2).

    ``reachable`` (B, N): agents the guidance can reach this iteration (downlink delivered);
    ``following``: agents flying a detour, left alone unless its goal moved more than
    ``replan_m``. ``located`` agents get nothing (they hold). The pattern advances only for
    agents it guides. Obstacles: toward the estimate a blocked segment asks for a detour;
    in the pattern a blocked vertex is approached along its line as far as valid and given
    up when no move is left. Returns ``(state, Guidance)``.
    """
    pos = np.asarray(pos, np.int64)
    n = pos.shape[-2]
    free_ = np.asarray(reachable, bool) & ~np.asarray(located, bool)
    following = np.asarray(following, bool)
    est, rms, sigma, trusted = leak_estimate(state, cfg)
    tr = trusted[..., None]
    here_m = grid.center_m(pos)
    best_m = _best_reading_m(state, here_m)
    anchor = np.where(np.isnan(state.anchor_m), best_m, state.anchor_m)
    vertex0 = np.where(tr, 0, state.vertex)  # trust lost later: a new spiral around the best reading then
    idx = np.arange(n)
    target = pattern_target_m(anchor, vertex0, idx, n, cfg)
    acting = free_ & ~following & ~tr
    reached = np.hypot(*np.moveaxis(target - here_m, -1, 0)) <= v_max_cells * grid.resolution_m
    advance = acting & (reached | (state.leg_age >= cfg.leg_timeout_iter))
    vertex = vertex0 + advance
    anchor = np.where((advance & (vertex % 3 == 0))[..., None], best_m, anchor)  # a new lap
    target = np.where(advance[..., None], pattern_target_m(anchor, vertex, idx, n, cfg), target)
    goal_m = np.where(tr[..., None], np.nan_to_num(est)[..., None, :], target)
    hi = np.array([grid.width_cells - 1, grid.height_cells - 1])
    goal = np.clip(grid.cell_of(goal_m), 0, hi)
    step, blocked = straight_step(grid, pos, goal, v_max_cells)
    detour = blocked & tr
    stuck = acting & blocked & np.all(step == pos, axis=-1)  # a wall right ahead: next vertex
    leg_age = np.where(advance, 0, state.leg_age + acting)
    leg_age = np.where(stuck, cfg.leg_timeout_iter, leg_age)
    moved_goal = np.hypot(*np.moveaxis((goal - state.sent_goal).astype(float), -1, 0)) * grid.resolution_m
    deliver = free_ & (~following | (moved_goal > cfg.replan_m))
    sent = np.where(deliver[..., None], goal, state.sent_goal)
    anchor = np.where(tr[..., None], np.nan, anchor)
    new = replace(state, anchor_m=anchor, vertex=vertex, leg_age=leg_age, sent_goal=sent)
    return new, Guidance(goal, deliver, step, detour, trusted, est, rms, sigma)


def straight_step(grid, pos, goal, v_max_cells: float):
    """``(step, blocked)``: the valid <= v_max straight move toward ``goal`` (rounded to a
    cell; where the rounded move is a Trap, the farthest valid cell along it,
    ``brain.validation.repair``, or ``pos``). ``blocked`` where the segment pos -> goal
    touches an obstacle or no straight move is left."""
    pos = np.asarray(pos, np.int64)
    goal = np.asarray(goal, np.int64)
    step = candidate(pos, clip_speed(goal - pos, v_max_cells), v_max_cells)
    blocked = segment_blocked(grid, pos, goal) & np.any(goal != pos, axis=-1)
    bad = trap(grid, pos, step) & np.any(step != pos, axis=-1)
    if bad.any():
        step = step.copy()
        step[bad] = repair(grid, pos[bad], step[bad])[0]
    return step, blocked | (bad & np.all(step == pos, axis=-1))


def detour_arrays(guidance: Guidance, pos, planner, slots: int):
    """Guidance as ``StepInputs.detour`` arrays: ``(det (B, N, K, 2), len (B, N), planned (B, N))``.

    Delivered agents get a one-waypoint "detour" (their straight step) or, where a detour
    is asked for and ``planner`` finds a route, the planner's path (<= ``slots`` valid
    hops; ``planned``). Without a route they get the repaired step; agents not delivered
    get nothing (length 0).
    """
    pos = np.asarray(pos, np.int64)
    deliver = guidance.deliver
    det = np.zeros(pos.shape[:-1] + (slots, 2), np.int64)
    dlen = np.zeros(pos.shape[:-1], np.int64)
    moving = deliver & np.any(guidance.step != pos, axis=-1)
    det[..., 0, :] = guidance.step
    dlen[moving] = 1
    want = deliver & guidance.detour
    planned = np.zeros(dlen.shape, bool)
    if planner is not None and want.any():
        req = np.argwhere(want)
        lead = tuple(req.T)
        paths = planner.plan_many(pos[lead], guidance.goal[lead])
        for q, path in zip(map(tuple, req), paths):
            if path is not None and len(path):
                k = min(len(path), slots)
                det[q][:k] = path[:k]
                dlen[q] = k
                planned[q] = True
    return det, dlen, planned


__all__ = [
    "DEFAULT_BELOW", "Guidance", "SMALL_FLEET_CHOICES", "SmallFleetConfig", "SmallFleetState", "config_for",
    "detour_arrays", "guide", "init_small_fleet", "leak_estimate", "pattern_target_m", "record", "straight_step",
    "uncertainty_m",
]
