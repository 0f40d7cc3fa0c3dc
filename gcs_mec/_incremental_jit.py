"""numba kernel of the incremental roadmap's growth loop: all queries of a round in one call.

The reference is :meth:`gcs_mec.incremental_planner.IncrementalPlanner._grow_reference` (numpy
and scipy); this kernel gives the same node paths bit for bit
(tests/gcs_mec/test_incremental_jit.py). Per query it keeps the roadmap as a dense weight
matrix (at most 2 + ``incremental_max_samples`` nodes), tests the visibility of each growth
step's new candidate edges with the brain's compiled supercover test
(:func:`uav_firmware_sim.brain._jit.blocked`, the same segments in the same direction as
``validation.trap``), joins components with a union-find as the edges arrive, and searches the
shortest node path with an O(m^2) Dijkstra that stops at the target.

Why the paths are those of scipy's ``dijkstra``: the distances are the same floating-point
sums whatever the pop order (every weight is >= 1 cell), and a predecessor can differ only
where two nodes at different cells offer a node exactly the same distance (scipy keeps the one
its heap pops first). The kernel flags such a tie on the returned chain (status ``TIE``) and the
caller answers that query with the reference. Ties between nodes at the same cell (a sample
drawn twice) give the same cells either way and are not flagged.

The caller draws each query's raw numbers from its seeded PCG64 and computes the sampling boxes,
vectorised; the kernel turns them into cells as ``_samples`` does, only as far as a step needs.
numba is loaded on the first call (the MEC only, never a vehicle). numba's on-disk cache of this
kernel is keyed on this file only: after changing ``_jit._blocked``, delete this module's
``__pycache__/_incremental_jit*.nb[ci]`` files (the equality tests fail on a stale cache).
"""

from __future__ import annotations

import math

import numpy as np

from uav_firmware_sim.brain import _jit

NONE, PATH, TIE = 0, 1, 2  # per-query status: no path, path in the output rows, ask the reference
_W_EPS = 1e-9  # added to every edge weight, as the reference's graph does
_INV_2_53 = 1.0 / 9007199254740992.0  # numpy's PCG64 double: (next64 >> 11) * 2**-53
_MARGIN = 1e-9  # |hypot - sqrt(dx^2 + dy^2)| is ~1e-16 relative: outside r (1 -+ margin) d2 decides
_kernel = None
_blocked = None  # the brain's compiled segment test (a numba dispatcher), bound on load


def _find(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


def _add_step(nodes, m0, m, radius, w, parent, a, b, ci, cj, out, flat, stride, pad, lim_x, lim_y):
    """Edges from the new nodes m0..m-1 to every earlier node within ``radius`` they see
    (pairs i < j, segment nodes[i] -> nodes[j]) into ``w`` and the union-find ``parent``."""
    c = 0
    sure_in, sure_out = (radius * (1.0 - _MARGIN)) ** 2, (radius * (1.0 + _MARGIN)) ** 2
    for i in range(m - 1):
        for j in range(max(i + 1, m0), m):
            dx, dy = float(nodes[i, 0] - nodes[j, 0]), float(nodes[i, 1] - nodes[j, 1])
            d2 = dx * dx + dy * dy  # exact (integers); hypot only near the radius, where it decides
            if d2 > 0.0 and d2 < sure_out and (d2 <= sure_in or math.hypot(dx, dy) <= radius):
                a[c, 0], a[c, 1] = float(nodes[i, 0]), float(nodes[i, 1])
                b[c, 0], b[c, 1] = float(nodes[j, 0]), float(nodes[j, 1])
                ci[c], cj[c] = i, j
                c += 1
    if c == 0:
        return 0
    _blocked(a[:c], b[:c], flat, stride, pad, lim_x, lim_y, out[:c])
    n_new = 0
    for k in range(c):
        if not out[k]:
            i, j = ci[k], cj[k]
            d = math.hypot(float(nodes[i, 0] - nodes[j, 0]), float(nodes[i, 1] - nodes[j, 1])) + _W_EPS
            w[i, j] = d
            w[j, i] = d
            ri, rj = _find(parent, i), _find(parent, j)
            if ri != rj:
                parent[max(ri, rj)] = min(ri, rj)
            n_new += 1
    return n_new


def _toward_target(nodes, m, goal, parent):
    """The node of start's component closest to the goal (smallest index on ties), or -1
    when that component is the start alone."""
    r0 = _find(parent, 0)
    best, best_d, size = -1, np.inf, 0
    for i in range(m):
        if _find(parent, i) == r0:
            size += 1
            d = math.hypot(float(nodes[i, 0] - goal[0]), float(nodes[i, 1] - goal[1]))
            if d < best_d:
                best, best_d = i, d
    return best if size > 1 else -1


def _chain(nodes, m, w, target, dist, pred, tie, done, chain):
    """Dijkstra from node 0 until ``target`` is settled; the chain 0 .. target into ``chain``.
    Returns its length, or -1 when a node of the chain had a tie between different cells."""
    for i in range(m):
        dist[i], pred[i], tie[i], done[i] = np.inf, -1, False, False
    dist[0] = 0.0
    while True:
        v, best = -1, np.inf
        for i in range(m):
            if not done[i] and dist[i] < best:
                v, best = i, dist[i]
        if v < 0 or v == target:
            break
        done[v] = True
        for t in range(m):
            if w[v, t] > 0.0 and not done[t]:
                nv = dist[v] + w[v, t]
                if nv < dist[t]:
                    dist[t], pred[t], tie[t] = nv, v, False
                elif nv == dist[t] and (nodes[v, 0] != nodes[pred[t], 0] or nodes[v, 1] != nodes[pred[t], 1]):
                    tie[t] = True
    n = 0
    i = target
    while i != 0:
        if tie[i]:
            return -1
        chain[n] = i
        n += 1
        i = pred[i]
    chain[n] = 0
    return n + 1


def _sample(raw, q, k, lo, size, occ, want, nodes, parent, m):
    """Step k's samples of query q appended at node m: the first ``want`` free cells of the
    step's D draws rint(lo + u * size), u = (raw >> 11) * 2**-53 (``Generator.random``)."""
    m0 = m
    draws = raw.shape[1] // (2 * lo.shape[1])
    for d in range(draws):
        if m - m0 >= want:
            break
        i = 2 * (k * draws + d)
        ux = float(raw[q, i] >> np.uint64(11)) * _INV_2_53
        uy = float(raw[q, i + 1] >> np.uint64(11)) * _INV_2_53
        x = np.int64(np.rint(lo[q, k, 0] + ux * size[q, k, 0]))
        y = np.int64(np.rint(lo[q, k, 1] + uy * size[q, k, 1]))
        if not occ[y, x]:
            nodes[m, 0], nodes[m, 1] = x, y
            parent[m] = m
            m += 1
    return m


def _grow(starts, goals, raw, lo, size, occ, want, radius, flat, stride, pad, lim_x, lim_y, out_pts, out_len,
          status):
    """Node paths of Q queries: ``out_pts[q, :out_len[q]]`` start .. goal (or toward it) when
    ``status[q] == PATH``; ``raw`` (Q, S * D * 2) each query's PCG64 draws, ``lo``, ``size``
    (Q, S, 2) the sampling box of each growth step, ``occ`` the occupancy grid."""
    q_n, steps = lo.shape[0], lo.shape[1]
    n_max = 2 + steps * want
    nodes = np.empty((n_max, 2), np.int64)
    w = np.zeros((n_max, n_max))  # edge weights, 0 = no edge
    parent = np.empty(n_max, np.int64)
    pairs = n_max * n_max // 2
    a, b = np.empty((pairs, 2)), np.empty((pairs, 2))
    ci, cj = np.empty(pairs, np.int64), np.empty(pairs, np.int64)
    blk = np.empty(pairs, np.bool_)
    dist, pred = np.empty(n_max), np.empty(n_max, np.int64)
    tie, done = np.empty(n_max, np.bool_), np.empty(n_max, np.bool_)
    chain = np.empty(n_max, np.int64)
    for q in range(q_n):
        nodes[0], nodes[1] = starts[q], goals[q]
        a[0, 0], a[0, 1] = float(starts[q, 0]), float(starts[q, 1])
        b[0, 0], b[0, 1] = float(goals[q, 0]), float(goals[q, 1])
        _blocked(a[:1], b[:1], flat, stride, pad, lim_x, lim_y, blk[:1])
        if not blk[0]:  # goal in sight
            out_pts[q, 0], out_pts[q, 1] = starts[q], goals[q]
            out_len[q], status[q] = 2, PATH
            continue
        m, n_edges, target = 2, 0, -1
        parent[0], parent[1] = 0, 1
        for k in range(steps):
            m0 = m
            m = _sample(raw, q, k, lo, size, occ, want, nodes, parent, m)
            n_edges += _add_step(nodes, m0, m, radius, w, parent, a, b, ci, cj, blk, flat, stride, pad, lim_x, lim_y)
            if _find(parent, 0) == _find(parent, 1):
                target = 1
                break
        if target < 0 and n_edges > 0:
            target = _toward_target(nodes, m, goals[q], parent)
        status[q] = NONE
        if target >= 0:
            n = _chain(nodes, m, w, target, dist, pred, tie, done, chain)
            status[q] = TIE if n < 0 else PATH
            for i in range(max(n, 0)):
                out_pts[q, i] = nodes[chain[n - 1 - i]]
            out_len[q] = max(n, 0)
        w[:m, :m] = 0.0  # the next query starts from an empty graph
    return status


def grow(starts, goals, raw, lo, size, occ, want, radius, flat, stride, pad, lim_x, lim_y):
    """The compiled :func:`_grow` (numba loaded on the first call): (points, lengths, status)."""
    global _kernel, _blocked
    if _kernel is None:
        from numba import njit

        z = np.zeros((0, 2))
        _jit.blocked(z, z, np.zeros(1, np.bool_), 1, 0, 0, 0, np.zeros(0, np.bool_))  # loads it
        _blocked = _jit._kernel
        globals().update({f.__name__: njit(cache=True)(f) for f in (_find, _add_step, _toward_target, _chain, _sample)})
        _kernel = njit(cache=True)(_grow)
    q_n, steps = lo.shape[:2]
    out_pts = np.zeros((q_n, 2 + steps * int(want), 2), np.int64)
    out_len = np.zeros(q_n, np.int64)
    status = np.zeros(q_n, np.int8)
    _kernel(starts, goals, raw, lo, size, occ, int(want), float(radius), flat, int(stride), int(pad), int(lim_x), int(lim_y),
            out_pts, out_len, status)
    return out_pts, out_len, status


__all__ = ["NONE", "PATH", "TIE", "grow"]
