"""numba kernel of :func:`uav_firmware_sim.brain.step.onboard_transition` for batches of agents.

The numpy function in ``step.py`` is the reference: this kernel walks the agents one by one
and makes, per agent, the same decisions with the same floating-point operations in the
same order (PSO velocity and speed clip, candidate rounding, Trap test through the compiled
supercover test of ``_jit``, repair along the line, correlated or independent random walk,
detour following), so results are equal bit for bit
(tests/uav_firmware_sim/test_brain_step_jit.py). The random numbers are drawn by the caller
with the reference's fixed shapes and passed in. One pass over the agents replaces the
reference's per-mask numpy passes and temporaries (its per-call overhead is the wall at the
batch engine's small sizes) and tests a segment only for the agents that need it.

Trap tests of moves within v_max are memoised per map (``_memo``: start cell and offset ->
free / blocked, filled by the exact test on first use), a cache of a pure function: the
kernel does no I/O and its results do not depend on what the memo holds.

numba is imported and the kernel compiled (or loaded from numba's cache) on the first call
only; ``step.py`` sends only batches of at least ``MIN_AGENTS`` agents here (of any size inside
``use_compiled(True, any_size=True)``: a vehicle host of many vehicles, which loads the kernels at
start-up, ``uav_firmware_sim.agent_batch.warm_up``), so a vehicle (B = () shapes) never loads numba.
"""

from __future__ import annotations

import math
import mmap
from dataclasses import replace
from functools import lru_cache

import numpy as np

from missions import _draws_jit

from . import _jit
from .state import StepOutputs

MIN_AGENTS = 16  # smaller batches (and single vehicles) stay on numpy
_TOL = 1e-9  # the reference's "<= v_max + 1e-9" length tolerance
_kernel = None


@lru_cache(maxsize=4)
def _memo(grid, reach: int) -> np.ndarray:
    """Per (start cell, offset within +-``reach``) Trap memo of a map: 0 unknown, 1 free,
    2 blocked. Zero pages are mapped lazily, so memory grows only with the cells agents visit
    (a 600 x 600 map at v_max 5 holds 43.6 M entries, typically a few MB touched)."""
    return np.zeros(grid.width_cells * grid.height_cells * (2 * reach + 1) ** 2, dtype=np.uint8)


@lru_cache(maxsize=4)
def _hypot_tab(n: int) -> np.ndarray:
    """``math.hypot`` of the integer offsets 0..n-1, by the compiled :func:`_hypot_table`."""
    _load()
    return _hypot_table(n)


def seg_args(g, v_max_cells: float) -> tuple:
    """(padded occupancy, clearance, Trap memo, ints) of :func:`_seg` on map ``g`` for moves
    within ``v_max_cells`` (the planner's kernels check their hops through the same memo)."""
    from .validation import _PAD, _clearance, _padded

    flat, stride = _padded(g)
    reach = int(math.floor(float(v_max_cells) + _TOL))
    ints = (stride, _PAD, g.width_cells + _PAD - 1, g.height_cells + _PAD - 1, reach, g.width_cells, g.height_cells)
    return flat, _clearance(g), _memo(g, reach), ints


def commit_memo(params) -> int:
    """Write every page of the map's Trap memo once (values unchanged), so that its pages are
    mapped before a vehicle host's rounds: a first write to a page of the lazily mapped zeros
    mid-run is a page fault, tens of microseconds on this VM, and agents moving onto cells not
    seen yet made those faults most of the kernel's time (12 agents: 0.2-0.4 ms a call against
    11 us). Costs ~10 ms and the memo's full size in RSS (44 MB on the 600 x 600 paper plant);
    the batch engine does not call it. Returns the memo's size in bytes."""
    memo = _grid_args(params)[2]
    page = memo[:: mmap.PAGESIZE]
    page += np.uint8(0)  # a read and a write of one byte per page: the page is mapped, the entry unchanged
    return int(memo.nbytes)


def _grid_args(params):
    args = seg_args(params.grid, params.v_max_cells)
    return (*args, _hypot_tab(max(args[3][4] + 3, 16)))


def _seg(ax, ay, bx, by, flat, clr, memo, gi):
    """Trap of the move between int cells (``validation.trap`` for one segment).

    Moves from a map cell within +-reach per axis (every move an agent makes within v_max)
    are answered from the map's memo, filled on first use by the exact test; others take
    the O(1) certificate of ``validation._quick`` (start cell's chessboard clearance
    D >= |d|_inf + 1: no point of the segment comes within 1 of an occupied cell centre, so
    it is free), then the exact supercover test."""
    stride, pad, lim_x, lim_y, reach, w, h = gi
    dx, dy = bx - ax, by - ay
    j = -1
    if 0 <= ax < w and 0 <= ay < h and abs(dx) <= reach and abs(dy) <= reach:
        side = 2 * reach + 1
        j = ((ay * w + ax) * side + dy + reach) * side + dx + reach
        if memo[j]:
            return memo[j] == 2
    ia = (min(max(ay, -pad), lim_y) + pad) * stride + min(max(ax, -pad), lim_x) + pad
    hit = float(clr[ia]) - max(abs(float(dx)), abs(float(dy))) < 1.0 and \
        _jit._segment(float(ax), float(ay), float(bx), float(by), flat, stride, pad, lim_x, lim_y)
    if j >= 0:
        memo[j] = 2 if hit else 1
    return hit


def _ihypot(a, b, hyp):
    """``math.hypot`` of two integers (or integer-valued floats): the value the table of
    small offsets holds (computed by the same ``math.hypot``, :func:`_hypot_table`), else
    the call. hypot depends on |a| and |b| only."""
    ia, ib = abs(int(a)), abs(int(b))
    if ia < hyp.shape[0] and ib < hyp.shape[1]:
        return hyp[ia, ib]
    return math.hypot(float(a), float(b))


def _within(a, b, r, hyp):
    """``math.hypot(a, b) <= r`` for integers a, b: False at once where max(|a|, |b|) > r + 1
    (hypot >= max(|a|, |b|) up to its 1-ulp error, far below the margin of 1)."""
    if abs(float(a)) > r + 1.0 or abs(float(b)) > r + 1.0:
        return False
    return _ihypot(a, b, hyp) <= r


def _hypot_table(n):
    """``math.hypot(i, j)`` of 0 <= i, j < n, compiled like the kernel's calls (same libm)."""
    t = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            t[i, j] = math.hypot(float(i), float(j))
    return t


def _round_step(vx, vy, vmax, hyp):
    """``pso.candidate``'s step: rint, truncated toward zero where rint exceeds v_max."""
    sx, sy = np.rint(vx), np.rint(vy)
    if not _within(sx, sy, vmax + _TOL, hyp):
        sx, sy = np.trunc(vx), np.trunc(vy)
    return int(sx), int(sy)


def _pso_u(i, dr):
    """Agent ``i``'s six "pso" uniforms (r1, r2, xi) in the scratch row: drawn from its key
    (keyed) or copied from the caller's (M, 6) array."""
    u_pso, u_walk, keyed, it, agent, run, k0, k1, c0_pso, c0_walk, sp, sw = dr
    if keyed:
        _draws_jit._key_uniforms(c0_pso, it, agent[i], run[i], k0, k1, 6, sp)
    else:
        for c in range(6):
            sp[c] = u_pso[i, c]
    return sp


def _walk_u(i, k, dr):
    """The two uniforms of agent ``i``'s walk candidate ``k`` (words 2k, 2k + 1 of its "walk"
    key): drawn a Philox block (two candidates) at a time when keyed, else read."""
    u_pso, u_walk, keyed, it, agent, run, k0, k1, c0_pso, c0_walk, sp, sw = dr
    if not keyed:
        return u_walk[i, k, 0], u_walk[i, k, 1]
    if k % 2 == 0:
        _draws_jit._key_uniforms(c0_walk | np.uint64(k // 2), it, agent[i], run[i], k0, k1, 4, sw[2 * k:])
    return sw[2 * k], sw[2 * k + 1]


def _pso(i, px, py, gx, gy, vel, pbest, u, pp):
    """``pso.pso_velocity`` for agent ``i`` (clipped velocity); ``u`` its six uniforms."""
    w, c1, c2, r_low, r_span, pert, vmax = pp
    fx, fy = float(px), float(py)
    vx = (w * vel[i, 0] + c1 * (r_low + r_span * u[0]) * (float(pbest[i, 0]) - fx)
          + c2 * (r_low + r_span * u[2]) * (float(gx) - fx) + pert * (2.0 * u[4] - 1.0))
    vy = (w * vel[i, 1] + c1 * (r_low + r_span * u[1]) * (float(pbest[i, 1]) - fy)
          + c2 * (r_low + r_span * u[3]) * (float(gy) - fy) + pert * (2.0 * u[5] - 1.0))
    n = math.hypot(vx, vy)
    if n > vmax:
        s = vmax / max(n, 1e-12)
        vx, vy = vx * s, vy * s
    return vx, vy


def _repair(px, py, cx, cy, steps, flat, clr, memo, gi):
    """``validation.repair`` for one move: farthest valid shrunk cell, or (p, False)."""
    for s in range(steps, 0, -1):
        fr = s / steps
        qx = int(np.rint(float(px) + fr * float(cx - px)))
        qy = int(np.rint(float(py) + fr * float(cy - py)))
        if not (qx == px and qy == py) and not _seg(px, py, qx, qy, flat, clr, memo, gi):
            return qx, qy, True
    return px, py, False


def _walk(i, px, py, dr, vmax, flat, clr, memo, gi, hyp):
    """``random_walk.independent_walk`` for agent ``i``: first valid of the K disc samples."""
    for k in range(dr[1].shape[1]):
        u0, u1 = _walk_u(i, k, dr)
        r = vmax * math.sqrt(u0)
        phi = 2.0 * math.pi * u1
        qx = int(np.rint(float(px) + r * np.cos(phi)))
        qy = int(np.rint(float(py) + r * np.sin(phi)))
        sx, sy = qx - px, qy - py
        if _within(sx, sy, vmax + _TOL, hyp) and (sx != 0 or sy != 0) \
                and not _seg(px, py, qx, qy, flat, clr, memo, gi):
            return qx, qy
    return px, py


def _corr_walk(i, px, py, hx, hy, dr, vmax, flat, clr, memo, gi, hyp):
    """``random_walk.correlated_walk`` for agent ``i``: (x, y, heading x, heading y)."""
    sx, sy = _round_step(hx * vmax, hy * vmax, vmax, hyp)
    if (sx != 0 or sy != 0) and not _seg(px, py, px + sx, py + sy, flat, clr, memo, gi):
        qx, qy = px + sx, py + sy
    else:
        qx, qy = _walk(i, px, py, dr, vmax, flat, clr, memo, gi, hyp)
    dx, dy = float(qx - px), float(qy - py)
    n = _ihypot(qx - px, qy - py, hyp)
    if n > 0:
        return qx, qy, dx / max(n, 1e-12), dy / max(n, 1e-12)
    return qx, qy, 0.0, 0.0


def _follow(i, px, py, detour, di, vmax, flat, clr, memo, gi, hyp):
    """Next detour waypoint if it is a valid move within v_max: (x, y, bad)."""
    k = min(di, detour.shape[1] - 1)
    wx, wy = detour[i, k, 0], detour[i, k, 1]
    if _seg(px, py, wx, wy, flat, clr, memo, gi) or not _within(wx - px, wy - py, vmax + _TOL, hyp):
        return px, py, True
    return wx, wy, False


def _mode_of(px, py, got, igx, igy, sgx, sgy, has, following, loc, el, stat, region, explore_its, hyp):
    """The priority rules for one agent: (gbest x, y, has gbest, wander, pso, explore_left,
    exploring or starting) from its state and what arrived (scalars)."""
    gx, gy = (igx, igy) if got else (sgx, sgy)
    moved = got and has and (igx != sgx or igy != sgy)
    has_i = has or got
    free = not loc and not following and not stat
    el = 0 if (moved or loc or following) else el
    exploring = free and el > 0
    in_region = has_i and _within(gx - px, gy - py, region, hyp)
    start = free and not exploring and in_region and explore_its > 0
    if start:
        el = explore_its
    wander = free and (exploring or start or not has_i)
    return gx, gy, has_i, wander, free and not wander, el, exploring or start


def _transition(st, ins, detour, dr, pp, ip, grid, out):
    """One onboard transition of every agent (flat (M, ...) arrays); fills ``out``. ``dr``: the
    draws (:func:`_pso_u`, :func:`_walk_u`)."""
    pos, vel, pbest, gbest, gbest_d, has, dlen, didx, located, trap_count, explore_left, heading, hovered = st
    got, in_g, in_gd, may_assist, stationary_on = ins
    (n_pos, n_vel, n_gbest, n_gd, n_has, n_dlen, n_didx, n_assist, n_tc, n_el, n_head, n_hov,
     moved, is_trap, rw_out, cand, repaired) = out
    flat, clr, memo, gi, hyp = grid
    vmax, assist_after, steps, independent = pp[6], ip[3], ip[4], ip[5]
    region, explore_its, hover_every = ip[0], ip[1], ip[2]
    for i in range(pos.shape[0]):
        px, py, loc, dl, di = pos[i, 0], pos[i, 1], located[i], dlen[i], didx[i]
        following = not loc and di < dl
        stat = stationary_on[i] and not got[i] and not following and (hover_every or not hovered[i])
        gx, gy, has_i, wander, pso, el, counting = _mode_of(
            px, py, got[i], in_g[i, 0], in_g[i, 1], gbest[i, 0], gbest[i, 1], has[i], following, loc,
            explore_left[i], stat, region, explore_its, hyp)
        qx, qy, vx, vy, cx, cy, trap_i = px, py, 0.0, 0.0, px, py, False
        if pso:
            vx, vy = _pso(i, px, py, gx, gy, vel, pbest, _pso_u(i, dr), pp)
            sx, sy = _round_step(vx, vy, vmax, hyp)
            cx, cy = px + sx, py + sy
            trap_i = _seg(px, py, cx, cy, flat, clr, memo, gi)
            if not trap_i:
                qx, qy = cx, cy
        tc = trap_count[i] + 1 if trap_i else (0 if pso else trap_count[i])
        dt_trap = trap_i and may_assist[i] and got[i]
        ok_rep = False
        if dt_trap:
            qx, qy, ok_rep = _repair(px, py, cx, cy, steps, flat, clr, memo, gi)
        assist = dt_trap and (tc >= assist_after or not ok_rep)
        rw = wander or (trap_i and not dt_trap)
        hx, hy = (0.0, 0.0) if ((pso and not rw) or following) else (heading[i, 0], heading[i, 1])
        if rw and independent:
            qx, qy = _walk(i, px, py, dr, vmax, flat, clr, memo, gi, hyp)
        elif rw:
            qx, qy, hx, hy = _corr_walk(i, px, py, hx, hy, dr, vmax, flat, clr, memo, gi, hyp)
        if following:
            qx, qy, bad = _follow(i, px, py, detour, di, vmax, flat, clr, memo, gi, hyp)
            di += 1
            dl = 0 if bad else dl
        if not (pso and not trap_i):
            vx, vy = float(qx - px), float(qy - py)
        n_pos[i, 0], n_pos[i, 1], n_vel[i, 0], n_vel[i, 1] = qx, qy, vx, vy
        n_gbest[i, 0], n_gbest[i, 1] = gx, gy
        n_gd[i] = in_gd[i] if got[i] else gbest_d[i]
        n_has[i] = has_i
        n_dlen[i], n_didx[i] = (0, 0) if di >= dl else (dl, di)
        n_assist[i], n_tc[i] = assist, 0 if assist else tc
        n_el[i] = max(el - 1, 0) if counting else el
        n_head[i, 0], n_head[i, 1] = hx, hy
        n_hov[i] = stat and not loc
        moved[i], is_trap[i], rw_out[i], repaired[i] = qx != px or qy != py, trap_i, rw, ok_rep
        cand[i, 0], cand[i, 1] = cx, cy


def _load():
    global _kernel, _seg, _round_step, _pso, _repair, _walk, _corr_walk, _follow, _mode_of, _ihypot, _within, _hypot_table, \
        _pso_u, _walk_u
    if _kernel is None:
        from numba import njit

        _jit.load()
        _draws_jit.load()
        jit = njit(cache=True)  # helpers take scalars and single arrays (LLVM inlines them)
        _ihypot, _within, _hypot_table = jit(_ihypot), jit(_within), jit(_hypot_table)
        _pso_u, _walk_u = jit(_pso_u), jit(_walk_u)
        _seg, _round_step, _pso, _repair = jit(_seg), jit(_round_step), jit(_pso), jit(_repair)
        _walk, _corr_walk, _follow, _mode_of = jit(_walk), jit(_corr_walk), jit(_follow), jit(_mode_of)
        _kernel = jit(_transition)
    return _kernel


def _flat(x, bshape, tail=(), dtype=float):
    """``x`` broadcast to ``bshape + tail`` as a C-contiguous (M,) + tail array of ``dtype``."""
    if type(x) is np.ndarray and x.dtype == dtype and x.shape == bshape + tail and x.flags.c_contiguous \
            and x.flags.writeable:  # one compiled signature: C-contiguous, writeable arrays only
        return x.reshape((-1,) + tail)  # the common case (the engine's own arrays): a view
    a = np.broadcast_to(np.asarray(x, dtype=dtype), tuple(bshape) + tuple(tail))
    return np.ascontiguousarray(a.reshape((-1,) + tuple(tail)))


def _uniforms(u, bshape, tail):
    """The draw ``u`` (``bshape + tail`` float64) as a non-contiguous (M,) + tail view: the
    batch engine's prefetched uniforms are such views already (rows of one Philox pass over
    all purposes, reshaped without a copy); any other array is copied into a padded buffer.
    Always the same ('A' layout) compiled signature, never a copy of the engine's draws."""
    shape = (-1,) + tuple(tail)
    if type(u) is np.ndarray and u.dtype == np.float64 and u.shape == tuple(bshape) + tuple(tail):
        v = u.reshape(shape)  # a view when the strides allow it, else a copy
        if not v.flags.c_contiguous and not v.flags.f_contiguous and np.may_share_memory(v, u):
            return v
    a = np.broadcast_to(np.asarray(u, dtype=np.float64), tuple(bshape) + tuple(tail)).reshape(shape)
    pad = np.empty((a.shape[0], a.shape[1] + 1) + a.shape[2:], dtype=np.float64)[:, : a.shape[1]]
    pad[...] = a
    return pad


def _draws(u_pso, u_walk, rng, b: tuple, k_walk: int) -> tuple:
    """The kernel's draw source: the caller's arrays ``u_pso`` (B, 6) / ``u_walk`` (B, K, 2),
    or (``rng``: keyed draws of batch shape B) each agent's "pso" and "walk" keys, drawn in
    the kernel only where a rule uses them (the same uniforms: ``missions.draws``' layout)."""
    from missions.draws import PURPOSES, _counter, _round_keys

    u8 = np.uint64
    sp, sw = np.empty(6), np.empty(2 * k_walk + 4)
    if rng is None:
        zero = np.zeros(1, dtype=u8)
        return (_uniforms(u_pso, b, (6,)), _uniforms(u_walk, b, (k_walk, 2)), False, u8(0), zero, zero, zero, zero,
                u8(0), u8(0), sp, sw)
    seed = int(rng.seed)
    k0, k1 = (np.asarray(k, dtype=u8) for k in _round_keys(seed & 0xFFFFFFFF, seed >> 32))
    agent = np.ascontiguousarray(_counter(np.broadcast_to(rng.agent, b)).reshape(-1))
    run = np.ascontiguousarray(_counter(np.broadcast_to(rng.run, b)).reshape(-1))
    dummy_p, dummy_w = np.empty((2, 7))[:, :6], np.empty((2, k_walk + 1, 2))[:, :k_walk]  # the arrays' 'A' layout
    return (dummy_p, dummy_w, True, u8(int(_counter(rng.iteration))), agent, run, k0, k1, u8(PURPOSES["pso"] << 24),
            u8(PURPOSES["walk"] << 24), sp, sw)


def transition(state, got, gbest, gbest_d, detour, dlen, didx, u_pso, u_walk, may_assist, stationary, params, rng=None):
    """The compiled onboard transition: the reference's ``(state, StepOutputs)`` for agents of
    batch shape B. ``got``, ``gbest``, ``gbest_d``, ``may_assist`` and ``stationary`` are the
    inputs as received (broadcastable), ``detour``, ``dlen``, ``didx`` after the reference's
    detour merge, ``u_pso`` (B, 6) and ``u_walk`` (B, K, 2) its two draws, or None with
    ``rng`` the keyed draws (``missions.draws.KeyedDraws`` of batch shape B, "pso" and "walk"
    not drawn yet): the kernel then draws only the uniforms the agents' rules use."""
    b = tuple(state.pos.shape[:-1])
    m = int(np.prod(b))
    i8, f8, bl = np.int64, float, bool
    st = (_flat(state.pos, b, (2,), i8), _flat(state.vel, b, (2,), f8), _flat(state.pbest, b, (2,), i8),
          _flat(state.gbest, b, (2,), i8), _flat(state.gbest_d, b), _flat(state.has_gbest, b, (), bl),
          _flat(dlen, b, (), i8), _flat(didx, b, (), i8), _flat(state.located, b, (), bl),
          _flat(state.trap_count, b, (), i8), _flat(state.explore_left, b, (), i8),
          _flat(state.heading, b, (2,), f8), _flat(state.hovered, b, (), bl))
    ins = (_flat(got, b, (), bl), _flat(gbest, b, (2,), i8), _flat(gbest_d, b), _flat(may_assist, b, (), bl),
           _flat(stationary, b, (), bl))
    k = detour.shape[-2]
    p = params
    pp = (float(p.w), float(p.c1), float(p.c2), float(p.r_low), float(p.r_high - p.r_low),
          float(p.perturbation_cells), float(p.v_max_cells))
    ip = (float(p.gbest_region_cells), int(p.explore_iterations), bool(p.hover_every_failure),
          int(p.assist_after_traps), int(p.repair_steps), p.random_walk == "independent")
    kinds = ((2, i8), (2, f8), (2, i8), ((), f8), ((), bl), ((), i8), ((), i8), ((), bl), ((), i8), ((), i8),
             (2, f8), ((), bl), ((), bl), ((), bl), ((), bl), (2, i8), ((), bl))
    out = tuple(np.empty((m,) + ((t,) if t != () else ()), dtype=d) for t, d in kinds)
    _load()(st, ins, _flat(detour, b, (k, 2), i8), _draws(u_pso, u_walk, rng, b, int(p.rw_candidates)), pp, ip,
            _grid_args(p), out)
    o = [a.reshape(b + a.shape[1:]) for a in out]
    new = replace(state, pos=o[0], vel=o[1], gbest=o[2], gbest_d=o[3], has_gbest=o[4], detour=detour,
                  detour_len=o[5], detour_idx=o[6], assist_pending=o[7], trap_count=o[8], explore_left=o[9],
                  heading=o[10], hovered=o[11])
    return new, StepOutputs(moved=o[12], trap=o[13], assist_request=o[7], random_walk=o[14], candidate=o[15],
                            repaired=o[16])
