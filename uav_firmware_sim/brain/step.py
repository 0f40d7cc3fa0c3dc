"""One iteration of Algorithm 1 on the agent side: ``observe`` then ``onboard_transition``.

Order inside one iteration (the batch engine, the SITL vehicle and the MEC all follow it):
1. ``observe(state, d)``: the new distance reading updates pbest and the "located" flag.
2. Upload (p, d) [+ assistance flag], MEC twin update, gbest selection, downlink.
3. ``onboard_transition(state, inputs, rng, params)``: the move, by priority
   located -> hold; following a detour -> next waypoint; link failed with
   ``stationary_on_failure`` (dt2/rw2) -> hold (not twice in a row); exploring, no gbest yet, or just reached
   the gbest region without having located the leak -> random walk (the latter starts
   ``explore_iterations`` of random walk, ended early by a new gbest; paper: diversity);
   else PSO candidate: valid -> move; Trap with a fresh gbest and an obstacle twin
   (DT modes) -> repair along the line (restore last valid if that fails) and, after
   ``assist_after_traps`` consecutive Traps or a failed repair, an assistance request
   carried by the next upload; Trap otherwise (DL failed, rw, p2p) -> random walk.
The random walk keeps its heading while the full v_max step stays valid (correlated walk).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from missions.draws import for_purpose, undrawn

from . import _jit, _jit_step
from .pso import candidate, pso_velocity
from .random_walk import correlated_walk, independent_walk
from .state import AgentState, BrainParams, StepInputs, StepOutputs
from .validation import repair, trap


def observe(state: AgentState, d_m: np.ndarray, params: BrainParams) -> AgentState:
    """Take this iteration's distance reading: pbest memory (min reading) and located flag."""
    d = np.asarray(d_m, dtype=float)
    better = d < state.pbest_d
    return replace(
        state,
        d=d,
        pbest=np.where(better[..., None], state.pos, state.pbest),
        pbest_d=np.where(better, d, state.pbest_d),
        located=state.located | (d <= params.located_d_m),
    )


def _b(x, shape, dtype=bool):
    return np.broadcast_to(np.asarray(x, dtype=dtype), shape)


def _sub(fn, mask, *arrays):
    """Apply ``fn`` to the masked rows of batch arrays; returns the flat result for the mask."""
    idx = np.flatnonzero(mask)
    return idx, fn(*[a.reshape((-1,) + a.shape[mask.ndim:])[idx] for a in arrays])


def _merge_detour(state: AgentState, inputs: StepInputs, bshape):
    """A new detour (``inputs.detour_len`` > 0) replaces the agent's and restarts at waypoint 0."""
    detour, dlen, didx = state.detour, state.detour_len, state.detour_idx
    if inputs.detour is not None and inputs.detour_len is not None:
        new = _b(inputs.detour_len, bshape, np.int64) > 0
        detour = np.where(new[..., None, None], inputs.detour, detour)
        dlen = np.where(new, inputs.detour_len, dlen)
        didx = np.where(new, 0, didx)
    return detour, dlen, didx


def onboard_transition(state: AgentState, inputs: StepInputs, rng: np.random.Generator, params: BrainParams,
                       _jit_ok: bool = True):
    """Decide and perform this iteration's move. Returns ``(state, StepOutputs)``.

    Batches of at least ``_jit_step.MIN_AGENTS`` agents (of any size inside
    ``use_compiled(True, any_size=True)``) run the same rules as one compiled
    loop (:mod:`uav_firmware_sim.brain._jit_step`, same results); the numpy code below
    (``_jit_ok=False``, and every vehicle's B = () call) is the reference."""
    g = params.grid
    pos = state.pos
    bshape = pos.shape[:-1]
    vmax = params.v_max_cells
    got = _b(inputs.got_gbest, bshape)
    detour, dlen, didx = _merge_detour(state, inputs, bshape)

    # All random draws have a fixed shape per iteration (determinism independent of branches).
    # keyed draws (missions.draws): purpose "pso" (r1, r2, xi) and "walk" (the walk's candidates)
    if _jit_ok and _jit.enabled() and len(bshape) and (int(np.prod(bshape)) >= _jit_step.MIN_AGENTS or _jit.any_size()):
        if undrawn(rng, ("pso", "walk"), bshape):  # keyed draws: the kernel draws what the rules use
            return _jit_step.transition(state, got, inputs.gbest, inputs.gbest_d, detour, dlen, didx, None, None,
                                        inputs.may_request_assist, inputs.stationary_on_failure, params, rng=rng)
        u_pso = for_purpose(rng, "pso").random(size=bshape + (6,))  # pso_velocity's draw
        rw_u = for_purpose(rng, "walk").random(size=bshape + (params.rw_candidates, 2))
        return _jit_step.transition(state, got, inputs.gbest, inputs.gbest_d, detour, dlen, didx, u_pso, rw_u,
                                    inputs.may_request_assist, inputs.stationary_on_failure, params)
    in_g = np.asarray(inputs.gbest, dtype=np.int64)
    gbest_moved = got & state.has_gbest & np.any(in_g != state.gbest, axis=-1)
    gbest = np.where(got[..., None], in_g, state.gbest)
    gbest_d = np.where(got, np.asarray(inputs.gbest_d, dtype=float), state.gbest_d)
    has = state.has_gbest | got
    vel_pso = pso_velocity(pos, state.vel, state.pbest, gbest, params, for_purpose(rng, "pso"))
    rw_u = for_purpose(rng, "walk").random(size=bshape + (params.rw_candidates, 2))

    located = state.located
    following = ~located & (didx < dlen)
    # dt2/rw2: hover in a round whose exchange failed (the retries took the round), but not in
    # two rounds running: then fall back to the dt1 rule so dead zones do not freeze agents.
    stationary = _b(inputs.stationary_on_failure, bshape) & ~got & ~following
    if not params.hover_every_failure:
        stationary &= ~state.hovered
    free_agent = ~located & ~following & ~stationary
    explore_left = np.where(gbest_moved | located | following, 0, state.explore_left)
    exploring = free_agent & (explore_left > 0)
    diff = (gbest - pos).astype(float)
    in_region = has & (np.hypot(diff[..., 0], diff[..., 1]) <= params.gbest_region_cells)
    start_explore = free_agent & ~exploring & in_region & (params.explore_iterations > 0)
    explore_left = np.where(start_explore, params.explore_iterations, explore_left)
    wander = free_agent & (exploring | start_explore | ~has)
    pso_mask = free_agent & ~wander

    new_pos = pos.copy()
    new_vel = np.zeros_like(state.vel)
    cand = np.where(pso_mask[..., None], candidate(pos, vel_pso, vmax), pos)
    is_trap = np.zeros(bshape, dtype=bool)
    if pso_mask.any():
        is_trap[pso_mask] = trap(g, pos[pso_mask], cand[pso_mask])
    ok_pso = pso_mask & ~is_trap
    new_pos[ok_pso] = cand[ok_pso]
    new_vel[ok_pso] = vel_pso[ok_pso]
    trap_count = np.where(is_trap, state.trap_count + 1, np.where(pso_mask, 0, state.trap_count))

    dt_trap = is_trap & _b(inputs.may_request_assist, bshape) & got
    repaired = np.zeros(bshape, dtype=bool)
    if dt_trap.any():
        rp, ok = repair(g, pos[dt_trap], cand[dt_trap], params.repair_steps)
        new_pos[dt_trap] = rp
        repaired[dt_trap] = ok
    assist = dt_trap & ((trap_count >= params.assist_after_traps) | ~repaired)
    rw_mask = wander | (is_trap & ~dt_trap)
    heading = np.where((pso_mask & ~rw_mask)[..., None] | following[..., None], 0.0, state.heading)
    if rw_mask.any() and params.random_walk == "independent":
        new_pos[rw_mask] = independent_walk(g, pos[rw_mask], vmax, rw_u[rw_mask])
    elif rw_mask.any():
        new_pos[rw_mask], heading[rw_mask] = correlated_walk(g, pos[rw_mask], heading[rw_mask], vmax, rw_u[rw_mask])
    explore_left = np.where(exploring | start_explore, np.maximum(explore_left - 1, 0), explore_left)

    if following.any():
        k = np.minimum(didx, detour.shape[-2] - 1)
        wp = np.take_along_axis(detour, k[..., None, None], axis=-2)[..., 0, :]
        f = following
        step = wp[f] - pos[f]
        bad = trap(g, pos[f], wp[f]) | (np.hypot(step[:, 0], step[:, 1]) > vmax + 1e-9)
        new_pos[f] = np.where(bad[:, None], pos[f], wp[f])
        didx = didx.copy()
        dlen = dlen.copy()
        didx[f] = didx[f] + 1
        dlen[f] = np.where(bad, 0, dlen[f])

    disp = (new_pos - pos).astype(float)
    new_vel = np.where(ok_pso[..., None], new_vel, disp)
    moved = np.any(new_pos != pos, axis=-1)
    done = didx >= dlen
    new_state = replace(
        state,
        pos=new_pos,
        vel=new_vel,
        gbest=gbest,
        gbest_d=gbest_d,
        has_gbest=has,
        detour=detour,
        detour_len=np.where(done, 0, dlen),
        detour_idx=np.where(done, 0, didx),
        assist_pending=assist,
        trap_count=np.where(assist, 0, trap_count),
        explore_left=explore_left,
        heading=heading,
        hovered=stationary & ~located,
    )
    out = StepOutputs(moved=moved, trap=is_trap, assist_request=assist, random_walk=rw_mask, candidate=cand, repaired=repaired)
    return new_state, out
