"""The paper's detour planner: an incremental visibility roadmap grown per query.

The paper: "Instead of constructing a dense global roadmap, the proposed method incrementally
connects feasible sampled waypoints according to obstacle free visibility constraints".
A query (start, goal) starts from those two waypoints and adds batches of free cells sampled
in a box around them (the box widens with every batch), connecting each new sample to every
earlier node it sees within ``planner.incremental_radius_m`` (a straight move without Trap,
:func:`uav_firmware_sim.brain.validation.trap`), until start and goal share a component or
``incremental_max_samples`` are drawn (then the node of start's component closest to the goal
is the target). The shortest node path is shortcut and densified like the global planner's
(:class:`gcs_mec.planner.DetourPlanner`), so every hop is a valid move <= v_max.

Determinism: the samples come from a generator seeded by (``planner.seed``, start, goal), so a
query's answer is a pure function of (start, goal), whatever was asked before or elsewhere.

Speed: with numba, the growth loop of all queries of a call runs as one compiled kernel
(:mod:`gcs_mec._incremental_jit`: its own SeedSequence and PCG64, lazy visibility checks of
start's component only); :meth:`IncrementalPlanner._grow_reference` (numpy and scipy) is the
reference and gives the same node paths (tests/gcs_mec/test_incremental_jit.py).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from gcs_mec import _planner_jit as _pj
from gcs_mec.planner import DetourPlanner
from uav_firmware_sim.brain import _jit
from uav_firmware_sim.brain.validation import _PAD, _padded, free, trap

_DRAW_FACTOR = 4  # uniform cells drawn per wanted free sample (rejection of obstacle cells)


def _new_pairs(m: int, m0: int) -> tuple[np.ndarray, np.ndarray]:
    """The pairs (i < j) of ``np.triu_indices(m, 1)`` with j >= m0 (a new node), in the same
    order (by i, then j), without building all m(m-1)/2 pairs."""
    i = np.arange(m - 1) if m > 1 else np.zeros(0, np.int64)
    lo = np.maximum(i + 1, m0)
    cnt = np.maximum(m - lo, 0)
    ii = np.repeat(i, cnt)
    start = np.cumsum(cnt) - cnt
    jj = np.arange(int(cnt.sum())) - np.repeat(start, cnt) + np.repeat(lo, cnt)
    return ii, jj


def _union_find(n, e0, e1, out):
    """Connected-component labels of an undirected graph (n nodes, edges e0[k] - e1[k]) in
    ``out``: equal labels, same component (the partition ``connected_components`` gives)."""
    for i in range(n):
        out[i] = i
    for k in range(len(e0)):
        a, b = e0[k], e1[k]
        while out[a] != a:
            out[a] = out[out[a]]
            a = out[a]
        while out[b] != b:
            out[b] = out[out[b]]
            b = out[b]
        if a != b:
            out[max(a, b)] = min(a, b)
    for i in range(n):
        r = i
        while out[r] != r:
            r = out[r]
        out[i] = r
    return out


_union_find_jit = _jit.compiled(_union_find)


def _components(n: int, e: np.ndarray) -> np.ndarray:
    """Component labels of n nodes joined by edges e (E, 2): compiled union-find with numba,
    else scipy's ``connected_components`` (the reference; the same partition)."""
    if not _jit.AVAILABLE:
        g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
        return connected_components(g, directed=False)[1]
    e = np.asarray(e, dtype=np.int64).reshape(-1, 2)
    return _union_find_jit(int(n), np.ascontiguousarray(e[:, 0]), np.ascontiguousarray(e[:, 1]),
                           np.empty(int(n), dtype=np.int64))


class IncrementalPlanner(DetourPlanner):
    """``plan(start, goal)`` / ``plan_many`` like :class:`DetourPlanner`, no global roadmap."""

    def _build(self) -> None:
        self.vertices = np.zeros((0, 2), dtype=np.int64)
        self.edges = np.zeros((0, 2), dtype=np.int64)
        self.n_edges = 0
        self._vertices_f = self.vertices.astype(float)
        self._vis_vv = np.zeros((0, 0), dtype=np.int8)
        self._hops_vv: dict = {}
        self._radius = float(self.cfg.incremental_radius_m) / float(self.grid.resolution_m)

    @property
    def roadmap_vertex_count(self) -> int:
        return 0

    def _plan_batch(self, starts, goals) -> tuple[np.ndarray, np.ndarray]:
        starts = np.asarray(starts, dtype=np.int64).reshape(-1, 2)
        goals = np.array(goals, dtype=np.int64).reshape(-1, 2)
        way, n = self._out_buffers(len(starts))
        for q in np.flatnonzero(~free(self.grid, goals)):  # an occupied goal: its nearest free cell
            goals[q] = self._goal_free(goals[q])
        live = np.flatnonzero(free(self.grid, starts) & np.any(starts != goals, axis=1))
        if not len(live):
            return way, n
        if self._use_kernels(len(live)):
            return self._plan_compiled(starts, goals, live, way, n)
        grown = self._grow_reference([(starts[q], goals[q]) for q in live])
        paths = [(pts, [-1] * len(pts)) for pts in grown if pts is not None]
        owners = [q for q, pts in zip(live, grown) if pts is not None]
        for q, r in zip(owners, self._finish_many(paths)):
            if r is not None and len(r):
                way[q, : len(r)], n[q] = r, len(r)
        return way, n

    def _use_kernels(self, n_requests: int) -> bool:
        """Kernels for batches of >= MIN_REQUESTS, and for any batch once either planner's
        kernels are loaded (a vehicle or a quiet MEC never imports numba for one query)."""
        from gcs_mec import _incremental_jit as kj

        return super()._use_kernels(n_requests) or (bool(self.compiled) and _jit.AVAILABLE and n_requests > 0 and kj.loaded())

    def _plan_compiled(self, starts: np.ndarray, goals: np.ndarray, live: np.ndarray, way: np.ndarray,
                       n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grow (:meth:`_grow_arrays`) and finish (``_planner_jit.finish_all``) the live requests
        into ``way`` / ``n``, the node paths passed on as ragged arrays (the same answers as
        the reference)."""
        pts, lens = self._grow_arrays(starts[live], goals[live])
        ok = lens > 0
        if not ok.any():
            return way, n
        off = np.zeros(int(ok.sum()) + 1, dtype=np.int64)
        np.cumsum(lens[ok], out=off[1:])
        flat = np.ascontiguousarray(pts[ok][np.arange(pts.shape[1])[None, :] < lens[ok][:, None]])
        out, out_len = self._out_buffers(len(off) - 1)
        _pj.finish_all(flat, np.full(len(flat), -1, dtype=np.int64), off, *self._finish_args(), out, out_len)
        way[live[ok]], n[live[ok]] = out, out_len
        return way, n

    def _samples(self, rng: np.random.Generator, start, goal, k: int) -> np.ndarray:
        """Up to ``incremental_batch`` free cells in the k-th (wider) box around start and goal."""
        g = self.grid
        span = float(np.hypot(*(goal - start).astype(float)))
        margin = max(2.0 * self.v_max_cells, 0.5 * span) * (1.0 + 0.5 * k)
        lo = np.maximum(np.minimum(start, goal) - margin, 0)
        hi = np.minimum(np.maximum(start, goal) + margin, [g.width_cells - 1, g.height_cells - 1])
        want = int(self.cfg.incremental_batch)
        u = rng.random((_DRAW_FACTOR * want, 2))
        cells = np.rint(lo + u * (hi - lo)).astype(np.int64)  # inside the map: lo >= 0, hi <= size - 1
        return cells[~g.occupied[cells[:, 1], cells[:, 0]]][:want]

    def _seed(self, start, goal) -> np.random.SeedSequence:
        """The seed of one query's samples: (planner.seed, start, goal), nothing else."""
        return np.random.SeedSequence([int(self.cfg.seed) & 0xFFFFFFFF, *map(int, start), *map(int, goal)])

    def _steps(self) -> int:
        return -(-int(self.cfg.incremental_max_samples) // int(self.cfg.incremental_batch))

    def _grow_many(self, pairs: list) -> list:
        """Node paths start -> goal (or toward it) for many queries, or None each: the compiled
        kernel (:meth:`_grow_arrays`) with numba, else the reference :meth:`_grow_reference`."""
        if not _jit.AVAILABLE:
            return self._grow_reference(pairs)
        pts, lens = self._grow_arrays(np.array([s for s, _ in pairs], dtype=np.int64).reshape(-1, 2),
                                      np.array([t for _, t in pairs], dtype=np.int64).reshape(-1, 2))
        return [pts[i, :n] if n else None for i, n in enumerate(lens.tolist())]

    def _grow_arrays(self, st: np.ndarray, gl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Node paths (Q, K, 2) and their lengths (Q,) (0: None) of queries st -> gl (Q, 2),
        start != goal: start and goal when in sight, else the compiled kernel
        (:mod:`gcs_mec._incremental_jit`) for all queries at once, and the reference
        :meth:`_grow_reference` for those it cannot settle alone (an exact shortest-path tie
        between different cells)."""
        from gcs_mec import _incremental_jit as kj

        g = self.grid
        steps, want = self._steps(), int(self.cfg.incremental_batch)
        pts = np.zeros((len(st), 2 + steps * want, 2), dtype=np.int64)
        lens = np.zeros(len(st), dtype=np.int64)
        direct = ~trap(g, st, gl)  # goal in sight: no samples drawn (as in the reference)
        pts[direct, 0], pts[direct, 1], lens[direct] = st[direct], gl[direct], 2
        todo = np.flatnonzero(~direct)
        if not len(todo):
            return pts, lens
        lo, size = self._boxes(st[todo], gl[todo])
        flat, stride = _padded(g)
        p, n, status = kj.grow(st[todo], gl[todo], self._seed_words(st[todo], gl[todo]), _DRAW_FACTOR * want, lo, size,
                               g.occupied, want, self._radius, flat, stride, _PAD, g.width_cells + _PAD - 1,
                               g.height_cells + _PAD - 1)
        pts[todo], lens[todo] = p, np.where(status == kj.PATH, n, 0)
        redo = todo[status == kj.TIE]
        if len(redo):
            for i, r in zip(redo, self._grow_reference([(st[i], gl[i]) for i in redo])):
                lens[i] = 0 if r is None else len(r)
                if r is not None:
                    pts[i, : len(r)] = np.asarray(r, dtype=np.int64).reshape(-1, 2)
        return pts, lens

    def _seed_words(self, starts: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """(Q, 5) entropy words of :meth:`_seed` (each value one uint32 word, as SeedSequence
        takes a list of non-negative ints below 2**32) for the kernel's own SeedSequence."""
        seed = np.full((len(starts), 1), int(self.cfg.seed) & 0xFFFFFFFF, dtype=np.int64)
        words = np.concatenate([seed, starts, goals], axis=1)
        if words.size and (words.min() < 0 or words.max() > 0xFFFFFFFF):
            raise ValueError("planner query cells must be non-negative map cells")
        return words.astype(np.uint64)

    def _boxes(self, st: np.ndarray, gl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every growth step's sampling box for queries (Q, 2) st -> gl, corner ``lo`` and size
        ``hi - lo`` (Q, S, 2), with the arithmetic of :meth:`_samples`, vectorised."""
        g = self.grid
        steps = self._steps()
        span = np.hypot(*(gl - st).astype(float).T)
        margin = np.maximum(2.0 * self.v_max_cells, 0.5 * span)[:, None] * (1.0 + 0.5 * np.arange(steps))[None, :]
        lo = np.maximum(np.minimum(st, gl)[:, None, :] - margin[..., None], 0)
        hi = np.minimum(np.maximum(st, gl)[:, None, :] + margin[..., None], [g.width_cells - 1, g.height_cells - 1])
        return lo, hi - lo

    def _grow_reference(self, pairs: list) -> list:
        """The reference of :meth:`_grow_many` (numpy and scipy): queries grown in lockstep.

        Every query keeps its own nodes, generator and edges (a block of one graph), so its
        answer is the same as when asked alone; the visibility checks and the connectivity of
        all queries share one call per growth step."""
        q_n = len(pairs)
        rngs = [np.random.Generator(np.random.PCG64(self._seed(s, g))) for s, g in pairs]
        nodes = [np.stack([s, g]) for s, g in pairs]
        direct = ~trap(self.grid, np.array([s for s, _ in pairs]), np.array([g for _, g in pairs]))
        out: list = [[s, g] if direct[i] else None for i, (s, g) in enumerate(pairs)]
        active = [i for i in range(q_n) if not direct[i]]
        edges: list = [[] for _ in range(q_n)]  # per query: (E, 2) local index pairs
        for k in range(self._steps()):
            if not active:
                break
            frm, to, owner = [], [], []
            for i in active:
                new = self._samples(rngs[i], pairs[i][0], pairs[i][1], k)
                m0 = len(nodes[i])
                nodes[i] = np.concatenate([nodes[i], new])
                ii, jj = _new_pairs(len(nodes[i]), m0)
                d = np.hypot(*(nodes[i][ii] - nodes[i][jj]).astype(float).T)
                near = (d <= self._radius) & (d > 0)
                frm.append(np.stack([ii[near], jj[near]], axis=1))
                owner.append(np.full(int(near.sum()), i))
                to.append(len(frm[-1]))
            cand = np.concatenate(frm) if frm else np.zeros((0, 2), np.int64)
            who = np.concatenate(owner) if owner else np.zeros(0, np.int64)
            a = np.concatenate([nodes[i][f[:, 0]] for i, f in zip(active, frm)]) if len(cand) else np.zeros((0, 2), np.int64)
            b = np.concatenate([nodes[i][f[:, 1]] for i, f in zip(active, frm)]) if len(cand) else np.zeros((0, 2), np.int64)
            vis = ~trap(self.grid, a, b) if len(cand) else np.zeros(0, bool)
            for i in active:
                edges[i].append(cand[(who == i) & vis])
            joined = self._joined(nodes, edges, active)
            for i in [i for i in active if joined[i]]:
                out[i] = self._path(nodes[i], np.concatenate(edges[i]), 1)
            active = [i for i in active if not joined[i]]
        for i in active:  # not connected: toward the node of start's component closest to the goal
            out[i] = self._toward(nodes[i], np.concatenate(edges[i]) if edges[i] else np.zeros((0, 2), np.int64),
                                  pairs[i][1])
        return out

    @staticmethod
    def _joined(nodes: list, edges: list, active: list) -> dict:
        """Per active query: start and goal in one component (one block-diagonal graph for all)."""
        off = np.cumsum([0] + [len(nodes[i]) for i in active])
        e = [np.concatenate(edges[i]) + off[j] for j, i in enumerate(active)]
        e = np.concatenate(e) if e else np.zeros((0, 2), np.int64)
        comp = _components(int(off[-1]), e)
        return {i: bool(comp[off[j]] == comp[off[j] + 1]) for j, i in enumerate(active)}

    @staticmethod
    def _graph(nodes: np.ndarray, e: np.ndarray):
        w = np.hypot(*(nodes[e[:, 0]] - nodes[e[:, 1]]).astype(float).T) + 1e-9
        return coo_matrix((w, (e[:, 0], e[:, 1])), shape=(len(nodes), len(nodes))).tocsr()

    def _path(self, nodes: np.ndarray, e: np.ndarray, target: int) -> list:
        _, pred = dijkstra(self._graph(nodes, e), directed=False, indices=0, return_predecessors=True)
        chain = [target]
        while chain[-1] != 0:
            chain.append(int(pred[chain[-1]]))
        return [nodes[i] for i in reversed(chain)]

    def _toward(self, nodes: np.ndarray, e: np.ndarray, goal: np.ndarray):
        if len(e) == 0:
            return None
        comp = _components(len(nodes), e)
        reach = np.flatnonzero(comp == comp[0])
        if len(reach) <= 1:
            return None
        dg = np.hypot(*(nodes[reach] - goal).astype(float).T)
        return self._path(nodes, e, int(reach[np.lexsort((reach, dg))[0]]))
