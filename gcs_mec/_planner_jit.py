"""numba kernels for the global planner's per-request work (same answers as the numpy methods).

:class:`gcs_mec.planner.DetourPlanner` answers a request in five steps: the roadmap route
(argmin over start links x goal links of the all-pairs table, predecessor walk), duplicate
removal, the flyable prefix, the greedy shortcut and the densification into hops <= v_max.
The numpy methods (``_route``, ``_finish_many``, ``_prefix``, ``_shortcut_many``,
``_densify_many``, ``_greedy``) are the reference; the kernels here do the same
floating-point operations in the same order on one request at a time, with the same
tie-breaking (first minimum in row-major order, farthest visible waypoint, smallest valid
cut), and check only the segments the greedy walks reach. Equality is tested in
tests/gcs_mec/test_planner_jit.py.

The exact segment test is the brain's compiled kernel
(:func:`uav_firmware_sim.brain._jit.blocked`), called one segment at a time on scratch
arrays; vertex-pair visibility goes through the planner's ``_vis_vv`` table (0 unknown,
1 free, 2 blocked), which the kernels read and fill.

numba is imported and the kernels loaded (from numba's on-disk cache, or compiled) on the
first call only; the planner sends batches of at least ``MIN_REQUESTS`` requests here, and
any batch once the kernels are loaded (a single networked query never loads numba).
"""

from __future__ import annotations

import math

import numpy as np

from uav_firmware_sim.brain import _jit as _brain_jit

AVAILABLE = _brain_jit.AVAILABLE
MIN_REQUESTS = 8  # smaller batches stay on numpy (no numba start-up for a single query)
_EPS = 1e-9
_LOADED = False
_seg_blocked = None  # the brain's compiled segment kernel, bound by _load()
_memo_seg = None  # the brain's memoised Trap test of a move (brain._jit_step._seg), bound by _load()


def _seg_free(ax, ay, bx, by, grid, sa, sb, so):
    """The straight move (ax, ay) -> (bx, by) touches no occupied cell (brain kernel)."""
    sa[0, 0], sa[0, 1], sb[0, 0], sb[0, 1] = ax, ay, bx, by
    _seg_blocked(sa, sb, grid[0], grid[1], grid[2], grid[3], grid[4], so)
    return not so[0]


def _hop_free(ax, ay, bx, by, grid, sa, sb, so):
    """:func:`_seg_free` of a hop between cells (integer-valued floats) within v_max, through
    the brain's Trap memo of the map (``grid[5:8]`` = clearance, memo, ints of
    ``uav_firmware_sim.brain._jit_step.seg_args``): the same exact test, asked once per map
    for the planner's hops and the agents' moves alike."""
    return not _memo_seg(int(ax), int(ay), int(bx), int(by), grid[0], grid[5], grid[6], grid[7])


def _visible(p, q, pts, lab, vis_vv, grid, sa, sb, so):
    """``_visible`` of points p -> q of a path: the vertex-pair table where both are vertices."""
    lp, lq = lab[p], lab[q]
    if lp >= 0 and lq >= 0:
        c = vis_vv[lp, lq]
        if c != 0:
            return c == 1
    ok = _seg_free(float(pts[p, 0]), float(pts[p, 1]), float(pts[q, 0]), float(pts[q, 1]), grid, sa, sb, so)
    if lp >= 0 and lq >= 0:
        vis_vv[lp, lq] = 1 if ok else 2
    return ok


def _route(start, goal, s_idx, s_cost, s0, s1, g_idx, g_cost, g0, g1, dist, pred, verts, pts, lab):
    """``DetourPlanner._route`` of one request (start links ``s0:s1``, goal links ``g0:g1``)
    into ``pts``/``lab``; returns the point count (0: None)."""
    if s1 == s0:
        return 0
    a, b, end = s0, g0, False
    if g1 > g0:
        best = s_cost[s0] + dist[s_idx[s0], g_idx[g0]] + g_cost[g0]
        for i in range(s0, s1):
            for j in range(g0, g1):
                t = s_cost[i] + dist[s_idx[i], g_idx[j]] + g_cost[j]
                if t < best:
                    best, a, b = t, i, j
        end = math.isfinite(best)
    vb = g_idx[b] if end else _closest_reachable(goal, s_idx, s0, s1, dist, verts)
    if not end:  # goal unreachable: toward the reachable milestone closest to the goal
        tbest = s_cost[s0] + dist[s_idx[s0], vb]
        for i in range(s0, s1):
            t = s_cost[i] + dist[s_idx[i], vb]
            if t < tbest:
                a, tbest = i, t
    va = s_idx[a]
    m, v = 1, vb  # predecessor walk vb -> va, stored from the end of the buffer
    top = len(lab) - 1
    lab[top] = v
    while v != va:
        v = pred[va, v]
        if v < 0:
            return 0
        lab[top - m] = v
        m += 1
    pts[0, 0], pts[0, 1], lab[0] = start[0], start[1], -1
    for k in range(m):
        w = lab[top - m + 1 + k]
        lab[1 + k] = w
        pts[1 + k, 0], pts[1 + k, 1] = verts[w, 0], verts[w, 1]
    n = 1 + m
    if end:
        pts[n, 0], pts[n, 1], lab[n] = goal[0], goal[1], -1
        n += 1
    return n


def _closest_reachable(goal, s_idx, s0, s1, dist, verts):
    """The milestone reachable from a start link that is closest to ``goal`` (first of ties)."""
    vb, dbest = -1, math.inf
    for v in range(verts.shape[0]):
        reach = False
        for i in range(s0, s1):
            if math.isfinite(dist[s_idx[i], v]):
                reach = True
                break
        if reach:
            dx, dy = float(verts[v, 0] - goal[0]), float(verts[v, 1] - goal[1])
            d = math.sqrt(dx * dx + dy * dy)
            if vb < 0 or d < dbest:
                vb, dbest = v, d
    return vb


def _prefix_len(pts, n, budget):
    """``DetourPlanner._prefix``: points kept (one vertex beyond the flyable budget)."""
    cum, k = 0.0, n  # k = searchsorted(cum, budget) over cum[0..n-1]
    if budget <= 0.0:
        k = 0
    else:
        for i in range(1, n):
            cum += math.hypot(float(pts[i, 0]) - float(pts[i - 1, 0]), float(pts[i, 1]) - float(pts[i - 1, 1]))
            if cum >= budget:
                k = i
                break
    return min(n, max(2, k + 2))


def _dedup(pts, lab, n):
    """Drop consecutive repeated points in place; returns the new count."""
    m = 1
    for i in range(1, n):
        if pts[i, 0] != pts[m - 1, 0] or pts[i, 1] != pts[m - 1, 1]:
            pts[m, 0], pts[m, 1], lab[m] = pts[i, 0], pts[i, 1], lab[i]
            m += 1
    return m


def _shortcut(pts, lab, n, look, vis_vv, grid, sa, sb, so, keep):
    """``_shortcut_many`` on one path: indices kept in ``keep``; returns their count."""
    keep[0] = 0
    if n <= 2:
        keep[1] = n - 1
        return n
    k, i = 1, 0
    while i < n - 1:
        j = i + 1
        for jj in range(min(n - 1, i + 1 + look), i + 1, -1):  # farthest visible first
            if _visible(i, jj, pts, lab, vis_vv, grid, sa, sb, so):
                j = jj
                break
        keep[k] = j
        k += 1
        i = j
    return k


def _cut_ok(ax, ay, bx, by, kk, vmax, grid, sa, sb, so):
    """Uniform cut of a -> b into kk pieces: every hop a valid move <= vmax (``_cut``)."""
    sx, sy = bx - ax, by - ay
    px, py = ax, ay
    for piece in range(1, kk + 1):
        if piece == kk:
            tx, ty = bx, by
        else:
            f = piece / kk
            tx, ty = np.rint(ax + sx * f), np.rint(ay + sy * f)
        if math.hypot(tx - px, ty - py) > vmax + _EPS or not _hop_free(px, py, tx, ty, grid, sa, sb, so):
            return False
        px, py = tx, ty
    return True


def _emit(out, cnt, x, y):
    if cnt < out.shape[0]:
        out[cnt, 0], out[cnt, 1] = x, y
    return cnt + 1


def _greedy(ax, ay, bx, by, vmax, grid, sa, sb, so, out, cnt):
    """``DetourPlanner._greedy``: appends its hops to ``out``; returns the count or -1 (none)."""
    sx, sy = bx - ax, by - ay
    ns = max(2, int(math.ceil(2.0 * math.hypot(sx, sy))))
    smp = np.empty((ns + 1, 2))
    m = 0
    for t in range(ns + 1):
        f = t / ns
        x, y = np.rint(ax + sx * f), np.rint(ay + sy * f)
        if m == 0 or x != smp[m - 1, 0] or y != smp[m - 1, 1]:
            smp[m, 0], smp[m, 1] = x, y
            m += 1
    w = max(1, int(math.ceil(vmax)) * 2 + 2)
    i = 0
    while i < m - 1:
        nxt = -1
        for kk in range(w, 0, -1):
            j = i + kk
            if j < m and math.hypot(smp[j, 0] - smp[i, 0], smp[j, 1] - smp[i, 1]) <= vmax + _EPS and \
                    _hop_free(smp[i, 0], smp[i, 1], smp[j, 0], smp[j, 1], grid, sa, sb, so):
                nxt = j
                break
        if nxt < 0:
            return -1
        i = nxt
        cnt = _emit(out, cnt, smp[i, 0], smp[i, 1])
    return cnt


def _densify(pts, keep, nk, vmax, n_opts, grid, sa, sb, so, out):
    """``_densify_many`` on one path (kept points ``pts[keep[:nk]]``): hops into ``out``
    (the first len(out)); returns the hop count or -1 when a segment has no valid hops."""
    cnt = 0
    for s in range(nk - 1):
        ax, ay = float(pts[keep[s], 0]), float(pts[keep[s], 1])
        bx, by = float(pts[keep[s + 1], 0]), float(pts[keep[s + 1], 1])
        k0 = max(1, int(math.ceil(math.hypot(bx - ax, by - ay) / vmax - _EPS)))
        done = False
        for kk in range(k0, k0 + n_opts):
            if _cut_ok(ax, ay, bx, by, kk, vmax, grid, sa, sb, so):
                for piece in range(1, kk + 1):
                    if piece == kk:
                        cnt = _emit(out, cnt, bx, by)
                    else:
                        f = piece / kk
                        cnt = _emit(out, cnt, np.rint(ax + (bx - ax) * f), np.rint(ay + (by - ay) * f))
                done = True
                break
        if not done:
            cnt = _greedy(ax, ay, bx, by, vmax, grid, sa, sb, so, out, cnt)
            if cnt < 0:
                return -1
    return cnt


def _finish(pts, lab, n, simplify, look, budget, vmax, n_opts, vis_vv, grid, sa, sb, so, keep, out):
    """``_finish_many`` on one path: dedup, prefix, shortcut, densify; waypoint count
    written to ``out`` (0: None)."""
    n = _dedup(pts, lab, n)
    if n < 2:
        return 0
    n = _prefix_len(pts, n, budget)
    if simplify:
        nk = _shortcut(pts, lab, n, look, vis_vv, grid, sa, sb, so, keep)
    else:
        nk = n
        for i in range(n):
            keep[i] = i
    cnt = _densify(pts, keep, nk, vmax, n_opts, grid, sa, sb, so, out)
    return max(0, min(cnt, out.shape[0]))


def _plan_all(starts, goals, sight, s_row, g_row, l_idx, l_cost, l_n, k, dist, pred, verts,
              simplify, look, budget, vmax, n_opts, vis_vv, flat, stride, pad, lim_x, lim_y, clr, memo, gi, out,
              out_len):
    """Route and finish Q requests: waypoints ``out[q, :out_len[q]]`` (0: None). The start and
    goal links of request q are rows ``s_row[q]`` / ``g_row[q]`` of the planner's link table
    (row r: ``l_idx[r k : r k + l_n[r]]``, costs alike; unused where ``sight[q]``)."""
    grid = (flat, stride, pad, lim_x, lim_y, clr, memo, gi)
    sa, sb, so = np.empty((1, 2)), np.empty((1, 2)), np.empty(1, dtype=np.bool_)
    nv = verts.shape[0]
    pts = np.empty((nv + 2, 2), dtype=np.int64)
    lab = np.empty(2 * nv + 4, dtype=np.int64)  # labels, then the reversed chain at the end
    keep = np.empty(nv + 2, dtype=np.int64)
    for q in range(starts.shape[0]):
        if sight[q]:
            pts[0, 0], pts[0, 1], pts[1, 0], pts[1, 1] = starts[q, 0], starts[q, 1], goals[q, 0], goals[q, 1]
            lab[0], lab[1], n = -1, -1, 2
        else:
            s0, g0 = s_row[q] * k, g_row[q] * k
            n = _route(starts[q], goals[q], l_idx, l_cost, s0, s0 + l_n[s_row[q]], l_idx, l_cost, g0,
                       g0 + l_n[g_row[q]], dist, pred, verts, pts, lab)
        out_len[q] = 0 if n == 0 else _finish(pts, lab, n, simplify, look, budget, vmax, n_opts, vis_vv, grid,
                                              sa, sb, so, keep, out[q])
    return out_len


def _finish_all(flat_pts, flat_lab, off, simplify, look, budget, vmax, n_opts, vis_vv,
                flat, stride, pad, lim_x, lim_y, clr, memo, gi, out, out_len):
    """``_finish_many`` of P paths given as ragged arrays (path p = rows off[p]:off[p+1])."""
    grid = (flat, stride, pad, lim_x, lim_y, clr, memo, gi)
    sa, sb, so = np.empty((1, 2)), np.empty((1, 2)), np.empty(1, dtype=np.bool_)
    for p in range(len(off) - 1):
        n = off[p + 1] - off[p]
        pts = flat_pts[off[p] : off[p + 1]].copy()
        lab = flat_lab[off[p] : off[p + 1]].copy()
        keep = np.empty(max(n, 2), dtype=np.int64)
        out_len[p] = _finish(pts, lab, n, simplify, look, budget, vmax, n_opts, vis_vv, grid, sa, sb, so, keep, out[p])
    return out_len


def _start_links(cells, verts, m, k, flat, stride, pad, lim_x, lim_y, out_idx, out_cost, out_n, status):
    """``DetourPlanner._start_links_many`` for M cells: the first ``k`` visible of the m + 1
    milestones nearest to each cell (by distance, then index) into ``out_idx[c, :out_n[c]]``.

    ``status[c]``: 0 done; 1 the (m+1)-th distance is tied with a milestone left out, where
    ``np.argpartition``'s choice decides (the caller takes the numpy path); 2 none of the m + 1
    is visible and more milestones exist (the caller looks further, ``_links_far``)."""
    grid = (flat, stride, pad, lim_x, lim_y)
    sa, sb, so = np.empty((1, 2)), np.empty((1, 2)), np.empty(1, dtype=np.bool_)
    nv, w = verts.shape[0], m + 1
    d2 = np.empty(nv, dtype=np.int64)
    b2 = np.empty(w, dtype=np.int64)
    bd, bi = np.empty(w), np.empty(w, dtype=np.int64)
    for c in range(cells.shape[0]):
        cx, cy = cells[c, 0], cells[c, 1]
        # the w-th smallest squared distance (exact integers): hypot is strictly increasing in
        # it on the map's integer offsets, so the w nearest by hypot all have d2 <= b2[w - 1]
        cnt = 0
        for v in range(nv):
            e = (verts[v, 0] - cx) ** 2 + (verts[v, 1] - cy) ** 2
            d2[v] = e
            if cnt < w or e < b2[w - 1]:
                pos = min(cnt, w - 1)
                while pos > 0 and b2[pos - 1] > e:
                    b2[pos] = b2[pos - 1]
                    pos -= 1
                b2[pos] = e
                cnt = min(cnt + 1, w)
        cnt = 0
        for v in range(nv):  # the candidates by the reference's distance, then index
            if d2[v] > b2[w - 1]:
                continue
            dv = math.hypot(float(verts[v, 0]) - float(cx), float(verts[v, 1]) - float(cy))
            if cnt < w or dv < bd[w - 1]:  # insertion after every equal distance (lower index first)
                pos = min(cnt, w - 1)
                while pos > 0 and bd[pos - 1] > dv:
                    bd[pos], bi[pos] = bd[pos - 1], bi[pos - 1]
                    pos -= 1
                bd[pos], bi[pos] = dv, v
                cnt = min(cnt + 1, w)
        n_le = 0
        for v in range(nv):
            if d2[v] <= b2[w - 1]:
                n_le += math.hypot(float(verts[v, 0]) - float(cx), float(verts[v, 1]) - float(cy)) <= bd[w - 1]
        status[c], out_n[c] = 0, 0
        if n_le > w:
            status[c] = 1
            continue
        for j in range(w):
            v = bi[j]
            if _seg_free(float(cx), float(cy), float(verts[v, 0]), float(verts[v, 1]), grid, sa, sb, so):
                out_idx[c, out_n[c]], out_cost[c, out_n[c]] = v, bd[j]
                out_n[c] += 1
                if out_n[c] == k:
                    break
        if out_n[c] == 0 and w < nv:
            status[c] = 2
    return status


_HELPERS = ("_seg_free", "_hop_free", "_visible", "_route", "_closest_reachable", "_prefix_len", "_dedup", "_shortcut", "_cut_ok", "_emit",
            "_greedy", "_densify", "_finish")


def _load() -> None:
    """Compile (or load from numba's cache) the kernels, the brain's segment kernel first."""
    global _LOADED, plan_all, finish_all, start_links
    if _LOADED:
        return
    from numba import njit

    z = np.zeros((0, 2))
    _brain_jit.blocked(z, z, np.zeros(1, dtype=bool), 1, 0, 0, 0, np.zeros(0, dtype=bool))  # loads _kernel
    g = globals()
    g["_seg_blocked"] = _brain_jit._kernel
    from uav_firmware_sim.brain import _jit_step

    _jit_step._load()
    g["_memo_seg"] = _jit_step._seg
    for name in _HELPERS:
        g[name] = njit(g[name])
    plan_all = njit(cache=True)(_plan_all)
    start_links = njit(cache=True)(_start_links)
    finish_all = njit(cache=True)(_finish_all)
    _LOADED = True


def loaded() -> bool:
    """The kernels are loaded in this process (further calls cost no start-up)."""
    return _LOADED


def plan_all(*args):
    """The compiled :func:`_plan_all` (loaded on the first call)."""
    _load()
    return plan_all(*args)


def start_links(*args):
    """The compiled :func:`_start_links` (loaded on the first call)."""
    _load()
    return start_links(*args)


def finish_all(*args):
    """The compiled :func:`_finish_all` (loaded on the first call)."""
    _load()
    return finish_all(*args)


__all__ = ["AVAILABLE", "MIN_REQUESTS", "finish_all", "loaded", "plan_all", "start_links"]
