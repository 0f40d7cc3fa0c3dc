"""numba kernel of the incremental roadmap's growth loop: all queries of a round in one call.

The reference is :meth:`gcs_mec.incremental_planner.IncrementalPlanner._grow_reference` (numpy
and scipy); this kernel gives the same node paths bit for bit
(tests/gcs_mec/test_incremental_jit.py). Per query it keeps the roadmap as a dense weight
matrix (at most 2 + ``incremental_max_samples`` nodes) and searches the shortest node path
with an O(m^2) Dijkstra that stops at the target.

Lazy visibility: the reference checks every candidate pair (within the radius) of every
growth step, but its answer depends only on start's component: whether the goal is in it,
the shortest path from the start, or its node closest to the goal. The kernel grows that
component alone (a node that joins checks its pairs with all nodes; its old members check the
new samples), so the component, and every edge inside it, is that of the full graph; pairs
between two nodes outside it are never checked (96 -> 22 segment tests a query on the plant).
Each pair is tested from the lower to the higher node index with the brain's compiled exact
supercover test (``uav_firmware_sim.brain._jit._segment``), as ``validation.trap`` does.

Why the paths are those of scipy's ``dijkstra``: the distances are the same floating-point
sums whatever the pop order (every weight is >= 1 cell), and a predecessor can differ only
where two nodes at different cells offer a node exactly the same distance (scipy keeps the one
its heap pops first). The kernel flags such a tie on the returned chain (status ``TIE``) and the
caller answers that query with the reference. Ties between nodes at the same cell (a sample
drawn twice) give the same cells either way and are not flagged.

The samples: each query's numbers come from numpy's ``PCG64(SeedSequence(words))`` (words =
planner seed, start, goal), which the kernel reimplements (SeedSequence's hash mixing, the
128-bit LCG with the XSL-RR output, ``Generator.random`` = (next64 >> 11) * 2**-53), drawing
only as far as a step needs; :func:`pcg64_raw` exposes it for the equality test with numpy.
The caller computes the sampling boxes, vectorised; the kernel turns draws into cells as
``_samples`` does.

numba is loaded on the first call (the MEC only, never a vehicle). numba's on-disk cache of this
kernel is keyed on this file only: after changing ``_jit._segment``, delete this module's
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
_raw_kernel = None
_segment = None  # the brain's compiled exact segment test, bound on load

# numpy's SeedSequence (bit_generator.pyx) and PCG64 (pcg64.h) constants, as uint64
_U = np.uint64
_M32 = _U(0xFFFFFFFF)
_INIT_A, _MULT_A = _U(0x43B0D7E5), _U(0x931E8875)
_INIT_B, _MULT_B = _U(0x8B51F9DD), _U(0x58F38DED)
_MIX_L, _MIX_R = _U(0xCA01F9DD), _U(0x4973F715)
_POOL = 4
_PCG_MULT_HI, _PCG_MULT_LO = _U(2549297995355413924), _U(4865540595714422341)
_S16, _S32, _S58, _S11, _ONE, _ZERO, _63 = _U(16), _U(32), _U(58), _U(11), _U(1), _U(0), _U(63)


def _jump_table(bits: int = 63) -> np.ndarray:
    """(bits, 4) uint64: MULT^(2^k) and S_k = 1 + MULT + ... + MULT^(2^k - 1) (mod 2**128) as
    (hi, lo, hi, lo): 2^k LCG steps are state -> MULT^(2^k) state + inc S_k (PCG's advance)."""
    mod, m, acc = 1 << 128, (int(_PCG_MULT_HI) << 64) | int(_PCG_MULT_LO), 1
    rows = []
    for _ in range(bits):
        rows.append([m >> 64, m & (2**64 - 1), acc >> 64, acc & (2**64 - 1)])
        acc, m = (acc * (m + 1)) % mod, (m * m) % mod
    return np.array(rows, dtype=np.uint64)


_JUMP = _jump_table()
_JUMP_MIN = 8  # skips of at least this many steps jump (O(log n)) instead of stepping


def _hashmix(value, hc):
    """SeedSequence's hashmix on 32-bit words (held in uint64); ``hc[0]`` is updated."""
    value ^= hc[0]
    hc[0] = (hc[0] * _MULT_A) & _M32
    value = (value * hc[0]) & _M32
    return value ^ (value >> _S16)


def _mix(x, y):
    r = (_MIX_L * x - _MIX_R * y) & _M32
    return r ^ (r >> _S16)


def _mulhi(a, b):
    """High 64 bits of the 128-bit product of two uint64."""
    a0, a1, b0, b1 = a & _M32, a >> _S32, b & _M32, b >> _S32
    p00, p01, p10 = a0 * b0, a0 * b1, a1 * b0
    mid = (p00 >> _S32) + (p01 & _M32) + (p10 & _M32)
    return a1 * b1 + (p01 >> _S32) + (p10 >> _S32) + (mid >> _S32)


def _step(g):
    """PCG64's LCG step: state = state * MULT + inc (mod 2**128); g = [hi, lo, inc_hi, inc_lo]."""
    hi, lo = g[0], g[1]
    nlo = lo * _PCG_MULT_LO
    nhi = _mulhi(lo, _PCG_MULT_LO) + lo * _PCG_MULT_HI + hi * _PCG_MULT_LO
    lo2 = nlo + g[3]
    g[0] = nhi + g[2] + (_ONE if lo2 < nlo else _ZERO)
    g[1] = lo2


def _mul128(ah, al, bh, bl):
    """(a * b) mod 2**128 of (hi, lo) pairs."""
    return _mulhi(al, bl) + al * bh + ah * bl, al * bl


def _advance(g, delta):
    """``delta`` LCG steps at once (PCG's pcg_advance_lcg_128 with the tabled powers)."""
    mh, ml, ph, pl = _ZERO, _ONE, _ZERO, _ZERO  # acc_mult = 1, acc_plus = 0
    k = 0
    while delta > 0:
        if delta & 1:
            ch, cl = _JUMP[k, 0], _JUMP[k, 1]
            sh, sl = _mul128(g[2], g[3], _JUMP[k, 2], _JUMP[k, 3])  # cur_plus = inc * S_k
            mh, ml = _mul128(mh, ml, ch, cl)
            ph, pl = _mul128(ph, pl, ch, cl)
            lo = pl + sl
            ph, pl = ph + sh + (_ONE if lo < pl else _ZERO), lo
        delta >>= 1
        k += 1
    nh, nl = _mul128(mh, ml, g[0], g[1])
    lo = nl + pl
    g[0], g[1] = nh + ph + (_ONE if lo < nl else _ZERO), lo


def _output(g):
    """XSL-RR: rotr64(hi ^ lo, hi >> 58)."""
    x, rot = g[0] ^ g[1], g[0] >> _S58
    return (x >> rot) | (x << ((_ZERO - rot) & _63))


def _seed_pcg(words, n_words, pool, g):
    """g = the state of ``PCG64(SeedSequence(words[:n_words]))`` (entropy words < 2**32)."""
    hc = np.empty(1, np.uint64)
    hc[0] = _INIT_A
    for i in range(_POOL):
        pool[i] = _hashmix(words[i] if i < n_words else _ZERO, hc)
    for i_src in range(_POOL):
        for i_dst in range(_POOL):
            if i_src != i_dst:
                pool[i_dst] = _mix(pool[i_dst], _hashmix(pool[i_src], hc))
    for i_src in range(_POOL, n_words):
        for i_dst in range(_POOL):
            pool[i_dst] = _mix(pool[i_dst], _hashmix(words[i_src], hc))
    h = _INIT_B
    for k in range(4):  # generate_state(4, uint64): 8 words, little-endian pairs
        v0 = pool[(2 * k) % _POOL] ^ h
        h = (h * _MULT_B) & _M32
        v0 = (v0 * h) & _M32
        v1 = pool[(2 * k + 1) % _POOL] ^ h
        h = (h * _MULT_B) & _M32
        v1 = (v1 * h) & _M32
        pool[_POOL + k] = (v0 ^ (v0 >> _S16)) | ((v1 ^ (v1 >> _S16)) << _S32)
    g[0], g[1] = _ZERO, _ZERO  # pcg_setseq_128_srandom_r(initstate = s0:s1, initseq = s2:s3)
    g[2] = (pool[_POOL + 2] << _ONE) | (pool[_POOL + 3] >> _63)
    g[3] = (pool[_POOL + 3] << _ONE) | _ONE
    _step(g)
    lo = g[1] + pool[_POOL + 1]
    g[0] = g[0] + pool[_POOL] + (_ONE if lo < g[1] else _ZERO)
    g[1] = lo
    _step(g)


def _draw(g, pos, i):
    """The i-th 64-bit output (i >= pos[0]) of the generator g, which has given pos[0]."""
    if i - pos[0] >= _JUMP_MIN:
        _advance(g, i - pos[0])
        pos[0] = i
    while pos[0] < i:
        _step(g)
        pos[0] += 1
    _step(g)
    pos[0] += 1
    return _output(g)


def _raw(words, n_words, at, out):
    """``out[q, j]`` = output ``at[j]`` (increasing) of ``PCG64(SeedSequence(words[q, :n_words]))``."""
    pool, g, pos = np.empty(_POOL + 4, np.uint64), np.empty(4, np.uint64), np.zeros(1, np.int64)
    for q in range(words.shape[0]):
        _seed_pcg(words[q], n_words, pool, g)
        pos[0] = 0
        for j in range(at.shape[0]):
            out[q, j] = _draw(g, pos, at[j])
    return out


def _link(nodes, v, lo_u, hi_u, radius, w, in0, members, cnt, flat, stride, pad, lim_x, lim_y):
    """Check the pairs of node v (of start's component) with nodes lo_u..hi_u-1 not checked
    yet: within ``radius`` and visible (segment from the lower to the higher index, as the
    reference) gives an edge in ``w`` (-1 marks a checked pair without edge); a node reached
    for the first time joins start's component (``in0``, appended to ``members[:cnt]``)."""
    sure_in, sure_out = (radius * (1.0 - _MARGIN)) ** 2, (radius * (1.0 + _MARGIN)) ** 2
    xv, yv = float(nodes[v, 0]), float(nodes[v, 1])
    for u in range(lo_u, hi_u):
        if w[v, u] != 0.0:
            continue
        xu, yu = float(nodes[u, 0]), float(nodes[u, 1])
        dx, dy = xv - xu, yv - yu
        d2 = dx * dx + dy * dy  # exact (integers); hypot only near the radius, where it decides
        if not (d2 > 0.0 and d2 < sure_out and (d2 <= sure_in or math.hypot(dx, dy) <= radius)):
            continue
        if v < u:
            blocked = _segment(xv, yv, xu, yu, flat, stride, pad, lim_x, lim_y)
        else:
            blocked = _segment(xu, yu, xv, yv, flat, stride, pad, lim_x, lim_y)
        d = -1.0 if blocked else math.hypot(dx, dy) + _W_EPS
        w[v, u] = d
        w[u, v] = d
        if not blocked and not in0[u]:
            in0[u] = True
            members[cnt] = u
            cnt += 1
    return cnt


def _grow_component(nodes, m0, m, radius, w, in0, members, cnt, flat, stride, pad, lim_x, lim_y):
    """Start's component after the new nodes m0..m-1 arrived (lazy visibility): its old
    members check the new nodes, every node that joins checks all nodes. Every pair with an
    end in the component is then checked, so the component and the edges inside it are those
    of the graph of all visible pairs; pairs outside it are never needed (the reference's
    joined test, shortest path and fallback only look at start's component)."""
    old = cnt
    for k in range(old):
        cnt = _link(nodes, members[k], m0, m, radius, w, in0, members, cnt, flat, stride, pad, lim_x, lim_y)
    k = old
    while k < cnt:
        cnt = _link(nodes, members[k], 0, m, radius, w, in0, members, cnt, flat, stride, pad, lim_x, lim_y)
        k += 1
    return cnt


def _toward_target(nodes, members, cnt, goal):
    """The node of start's component closest to the goal (smallest index on ties), or -1
    when that component is the start alone."""
    best, best_d = -1, np.inf
    for k in range(cnt):
        i = members[k]
        d = math.hypot(float(nodes[i, 0] - goal[0]), float(nodes[i, 1] - goal[1]))
        if d < best_d or (d == best_d and i < best):
            best, best_d = i, d
    return best if cnt > 1 else -1


def _chain(nodes, members, cnt, w, target, dist, pred, tie, done, chain):
    """Dijkstra from node 0 over start's component (``members[:cnt]``, every edge of its nodes
    in ``w``) until ``target`` is settled; the chain 0 .. target into ``chain``. Pops the
    smallest distance, the smallest index on ties. Returns the chain's length, or -1 when a
    node of the chain had a tie between different cells."""
    for k in range(cnt):
        i = members[k]
        dist[i], pred[i], tie[i], done[i] = np.inf, -1, False, False
    dist[0] = 0.0
    while True:
        v, best = -1, np.inf
        for k in range(cnt):
            i = members[k]
            if not done[i] and (dist[i] < best or (dist[i] == best and i < v)):
                v, best = i, dist[i]
        if v < 0 or v == target:
            break
        done[v] = True
        for k in range(cnt):
            t = members[k]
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


def _sample(g, pos, draws, k, lo, size, occ, want, nodes, in0, m):
    """Step k's samples appended at node m: the first ``want`` free cells of the step's
    ``draws`` draws rint(lo + u * size) (u = ``Generator.random``, two per cell, from the
    query's generator g at output 2 (k draws + d))."""
    m0 = m
    for d in range(draws):
        if m - m0 >= want:
            break
        i = 2 * (k * draws + d)
        ux = float(_draw(g, pos, i) >> _S11) * _INV_2_53
        uy = float(_draw(g, pos, i + 1) >> _S11) * _INV_2_53
        x = np.int64(np.rint(lo[k, 0] + ux * size[k, 0]))
        y = np.int64(np.rint(lo[k, 1] + uy * size[k, 1]))
        if not occ[y, x]:
            nodes[m, 0], nodes[m, 1] = x, y
            in0[m] = False
            m += 1
    return m


def _grow(starts, goals, words, n_words, draws, lo, size, occ, want, radius, flat, stride, pad, lim_x, lim_y, out_pts,
          out_len, status):
    """Node paths of Q queries: ``out_pts[q, :out_len[q]]`` start .. goal (or toward it) when
    ``status[q] == PATH``; ``words`` (Q, E) each query's SeedSequence entropy, ``draws`` cells
    drawn per step, ``lo``, ``size`` (Q, S, 2) the sampling box of each growth step, ``occ`` the
    occupancy grid. Queries whose goal is in sight are the caller's (not passed)."""
    q_n, steps = lo.shape[0], lo.shape[1]
    n_max = 2 + steps * want
    nodes = np.empty((n_max, 2), np.int64)
    w = np.zeros((n_max, n_max))  # edge weights; 0 = pair not checked, -1 = no edge
    in0 = np.zeros(n_max, np.bool_)  # in start's component
    members = np.empty(n_max, np.int64)
    dist, pred = np.empty(n_max), np.empty(n_max, np.int64)
    tie, done = np.empty(n_max, np.bool_), np.empty(n_max, np.bool_)
    chain = np.empty(n_max, np.int64)
    pool, g, pos = np.empty(_POOL + 4, np.uint64), np.empty(4, np.uint64), np.zeros(1, np.int64)
    for q in range(q_n):
        _seed_pcg(words[q], n_words, pool, g)
        pos[0] = 0
        nodes[0], nodes[1] = starts[q], goals[q]
        m, cnt, target = 2, 1, -1
        in0[0], in0[1], members[0] = True, False, 0
        w[0, 1] = w[1, 0] = -1.0  # start - goal: not in sight (the reference never links them)
        for k in range(steps):
            m0 = m
            m = _sample(g, pos, draws, k, lo[q], size[q], occ, want, nodes, in0, m)
            cnt = _grow_component(nodes, m0, m, radius, w, in0, members, cnt, flat, stride, pad, lim_x, lim_y)
            if in0[1]:
                target = 1
                break
        if target < 0:
            target = _toward_target(nodes, members, cnt, goals[q])
        status[q] = NONE
        if target >= 0:
            n = _chain(nodes, members, cnt, w, target, dist, pred, tie, done, chain)
            status[q] = TIE if n < 0 else PATH
            for i in range(max(n, 0)):
                out_pts[q, i] = nodes[chain[n - 1 - i]]
            out_len[q] = max(n, 0)
        for k in range(cnt):  # the next query starts from an empty graph: every pair set has an end in the component
            w[members[k], :m] = 0.0
            w[:m, members[k]] = 0.0
        w[1, :m] = 0.0
        w[:m, 1] = 0.0
    return status


def load():
    """Import numba and compile (or load from numba's cache) the kernels, once."""
    global _kernel, _raw_kernel, _segment
    if _kernel is None:
        from numba import njit

        _jit.load()
        _segment = _jit._segment
        helpers = (_hashmix, _mix, _mulhi, _mul128, _step, _advance, _output, _seed_pcg, _draw, _link, _grow_component, _toward_target,
                   _chain, _sample)
        globals().update({f.__name__: njit(cache=True)(f) for f in helpers})
        _raw_kernel = njit(cache=True)(_raw)
        _kernel = njit(cache=True)(_grow)


def loaded() -> bool:
    """The kernels are loaded in this process (further calls cost no start-up)."""
    return _kernel is not None


def pcg64_raw(words, n: int, at=None) -> np.ndarray:
    """The kernel's generator: (Q, n) = ``PCG64(SeedSequence(words[q])).random_raw(n)`` per row
    of ``words`` (Q, E) (uint32 entropy words; E >= 1); with ``at`` (increasing output
    indices) only those columns (skips jump ahead, as in the growth loop)."""
    load()
    words = np.ascontiguousarray(words, dtype=np.uint64).reshape(len(words), -1)
    at = np.arange(int(n), dtype=np.int64) if at is None else np.ascontiguousarray(at, dtype=np.int64)
    return _raw_kernel(words, words.shape[1], at, np.empty((len(words), len(at)), np.uint64))


def grow(starts, goals, words, draws, lo, size, occ, want, radius, flat, stride, pad, lim_x, lim_y):
    """The compiled :func:`_grow` (numba loaded on the first call): (points, lengths, status)."""
    load()
    q_n, steps = lo.shape[:2]
    words = np.ascontiguousarray(words, dtype=np.uint64).reshape(q_n, -1)
    out_pts = np.zeros((q_n, 2 + steps * int(want), 2), np.int64)
    out_len = np.zeros(q_n, np.int64)
    status = np.zeros(q_n, np.int8)
    _kernel(np.ascontiguousarray(starts, dtype=np.int64), np.ascontiguousarray(goals, dtype=np.int64), words,
            words.shape[1], int(draws), np.ascontiguousarray(lo, dtype=np.float64),
            np.ascontiguousarray(size, dtype=np.float64), occ, int(want), float(radius), flat, int(stride), int(pad),
            int(lim_x), int(lim_y), out_pts, out_len, status)
    return out_pts, out_len, status


__all__ = ["NONE", "PATH", "TIE", "grow", "load", "loaded", "pcg64_raw"]
