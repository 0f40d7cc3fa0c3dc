"""MEC detour planner on the obstacle twin: an OMPL PRM roadmap built once per map.

The roadmap (ompl.geometric.PRM over RealVectorStateSpace(2) in cell units) is grown once
to ``planner.roadmap_vertices`` milestones with a seeded sampler of free cells, so it is
the same in every process. Its validity checker and motion validator are
:mod:`uav_firmware_sim.brain.validation` (free cell; straight move without Trap), so every
roadmap edge is a valid straight move. A query connects start and goal to their nearest
visible milestones, runs a shortest-path search on the roadmap (all-pairs table computed
once), shortcuts the path greedily (farthest visible waypoint; deterministic, unlike OMPL's
randomised PathSimplifier, whose RNG state would make results depend on query history), then
densifies it so every hop is <= v_max and re-checks every hop with ``validation.trap``.
Results are pure functions of (start, goal) and cached (LRU).
"""

from __future__ import annotations

import logging
import time
from collections import OrderedDict
from functools import lru_cache

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from missions.grid import OccupancyGrid
from uav_firmware_sim.brain.validation import free, trap

log = logging.getLogger("gcs_mec.planner")

_K_OPTS = 6  # uniform subdivisions tried per segment before the greedy fallback
_SHORTCUT_LOOKAHEAD = 8  # waypoints ahead tried by the greedy shortcut
_HOPS_CACHE = 200_000  # vertex-pair densifications kept (cleared when full)
_FAIL = np.zeros((0, 2), dtype=np.int64)  # marker: no valid hop sequence for a segment


@lru_cache(maxsize=256)
def _pairs(n: int, la: int):
    """Shortcut candidate pairs of an n-point path: (i, j = i + 2 .. i + la + 1 < n), mask (n, la)."""
    ii, kk = np.meshgrid(np.arange(n), np.arange(2, la + 2), indexing="ij")
    jj = ii + kk
    valid = jj < n
    return ii[valid], jj[valid], valid


def _ompl():
    from ompl import base as ob, geometric as og, util as ou

    ou.setLogLevel(ou.LOG_WARN)
    return ob, og


class DetourPlanner:
    """Roadmap detours toward the gbest region; ``plan(start, goal) -> (K, 2) cells | None``."""

    def __init__(self, grid: OccupancyGrid, planner_config, v_max_cells: float = 5.0, cache_size: int = 4096):
        self.grid = grid
        self.cfg = planner_config
        self.v_max_cells = float(v_max_cells)
        self._cache: OrderedDict = OrderedDict()
        self._goal_links: dict = {}
        self._goal_free_cache: dict = {}
        self._start_links: dict = {}  # start cell -> visible milestones (indices, costs)
        self._cache_size = cache_size
        self.hits = 0
        self.misses = 0
        self._free_cells = np.argwhere(~grid.occupied)[:, ::-1].astype(np.int64)  # (F, 2) (x, y)
        t0 = time.perf_counter()
        self._build()
        self.build_s = time.perf_counter() - t0
        log.info("roadmap: %d milestones, %d edges in %.2f s", len(self.vertices), self.n_edges, self.build_s)

    # --- roadmap -------------------------------------------------------------------------
    def _build(self) -> None:
        ob, og = _ompl()
        g = self.grid
        sp = ob.RealVectorStateSpace(2)
        b = ob.RealVectorBounds(2)
        b.setLow(0, -0.5)
        b.setHigh(0, g.width_cells - 0.5)
        b.setLow(1, -0.5)
        b.setHigh(1, g.height_cells - 0.5)
        sp.setBounds(b)
        si = ob.SpaceInformation(sp)

        def cell(s):
            return np.array([int(round(s[0])), int(round(s[1]))], dtype=np.int64)

        si.setStateValidityChecker(lambda s: bool(free(g, cell(s))))

        class _Motion(ob.MotionValidator):
            def checkMotion(self, s1, s2):  # noqa: N802 - OMPL API
                return not bool(trap(g, cell(s1), cell(s2)))

        gen = np.random.Generator(np.random.PCG64(self.cfg.seed))
        cells = self._free_cells

        class _Sampler(ob.ValidStateSampler):
            def sample(self, s):  # free cells uniformly; sub-cell jitter breaks k-NN distance ties
                c = cells[gen.integers(len(cells))] + gen.uniform(-0.3, 0.3, 2)
                s[0], s[1] = float(c[0]), float(c[1])
                return True

            def sampleNear(self, s, near, dist):  # noqa: N802 - OMPL API
                return self.sample(s)

        keep = []

        def alloc(si_):
            smp = _Sampler(si_)
            keep.append(smp)
            return smp

        mv = _Motion(si)
        si.setMotionValidator(mv)
        si.setValidStateSamplerAllocator(alloc)
        si.setup()
        prm = og.PRM(si)
        prm.setMaxNearestNeighbors(int(self.cfg.roadmap_neighbours))
        pdef = ob.ProblemDefinition(si)
        prm.setProblemDefinition(pdef)
        prm.setup()
        n_target = int(self.cfg.roadmap_vertices)
        # size = milestone count, never wall time: the sampler always returns a valid state, so
        # every PRM iteration adds one milestone and the roadmap is a function of (map, seed, size)
        prm.growRoadmapPtc(ob.PlannerTerminationCondition(lambda: prm.milestoneCount() >= n_target))
        pd = ob.PlannerData(si)
        prm.getPlannerData(pd)
        nv = pd.numVertices()
        verts = np.array([[pd.getVertex(i).getState()[0], pd.getVertex(i).getState()[1]] for i in range(nv)])
        self.vertices = np.rint(verts).astype(np.int64)
        rows, cols = [], []
        for i in range(nv):
            for j in pd.getEdges(i):
                rows.append(i)
                cols.append(j)
        rows = np.asarray(rows, dtype=np.int64)
        cols = np.asarray(cols, dtype=np.int64)
        wts = np.linalg.norm((self.vertices[rows] - self.vertices[cols]).astype(float), axis=1) + 1e-9
        self.n_edges = len(rows) // 2
        self.edges = np.stack([rows, cols], axis=1)  # (2E, 2) vertex index pairs, both directions
        graph = csr_matrix((wts, (rows, cols)), shape=(nv, nv))
        self.dist, self.pred = shortest_path(graph, method="D", directed=False, return_predecessors=True)
        self._ob, self._og, self._si, self._prm, self._keep = ob, og, si, prm, (keep, mv)
        self._vertices_f = self.vertices.astype(float)
        self._vis_vv = np.zeros((nv, nv), dtype=np.int8)  # vertex-pair visibility: 0 unknown, 1 free, 2 blocked
        self._hops_vv: dict = {}  # (vertex, vertex) -> densified hops (or _FAIL)

    @property
    def roadmap_vertex_count(self) -> int:
        return int(self._prm.milestoneCount())

    def roadmap_digest(self) -> str:
        """SHA-256 of the roadmap's vertices and (sorted) edges: equal digests, equal roadmaps."""
        import hashlib

        e = self.edges[np.lexsort((self.edges[:, 1], self.edges[:, 0]))] if len(self.edges) else self.edges
        h = hashlib.sha256(np.ascontiguousarray(self.vertices, dtype=np.int64).tobytes())
        h.update(np.ascontiguousarray(e, dtype=np.int64).tobytes())
        return h.hexdigest()

    # --- queries -------------------------------------------------------------------------
    def plan(self, start_cell, goal_cell) -> np.ndarray | None:
        """Waypoints (K, 2) int64 from ``start_cell`` (excluded) toward ``goal_cell``, or None."""
        return self.plan_many(np.asarray(start_cell)[None, :], np.asarray(goal_cell)[None, :])[0]

    def plan_many(self, starts, goals) -> list:
        """``plan`` for M queries at once (same results; the validity checks of all cache
        misses share a few vectorised calls). Returns a list of (K, 2) arrays or None."""
        starts = np.asarray(starts, dtype=np.int64).reshape(-1, 2)
        goals = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
        out: list = [None] * len(starts)
        miss: dict = {}
        for q, (st, gl) in enumerate(zip(starts, goals)):
            key = (int(st[0]), int(st[1]), int(gl[0]), int(gl[1]))
            if key in self._cache:
                self._cache.move_to_end(key)
                self.hits += 1
                r = self._cache[key]
                out[q] = None if r is None else r.copy()
            else:
                miss.setdefault(key, []).append(q)
        if miss:
            keys = list(miss)
            self.misses += len(keys)
            results = self._plan_batch([np.array(k[:2], dtype=np.int64) for k in keys],
                                       [np.array(k[2:], dtype=np.int64) for k in keys])
            for key, r in zip(keys, results):
                self._cache[key] = r
                if len(self._cache) > self._cache_size:
                    self._cache.popitem(last=False)
                for q in miss[key]:
                    out[q] = None if r is None else r.copy()
        return out

    def _nearest_free(self, cell: np.ndarray) -> np.ndarray:
        if bool(free(self.grid, cell)):
            return cell
        d = np.abs(self._free_cells - cell).sum(axis=1)
        return self._free_cells[int(np.argmin(d))]

    def _link_order(self, cell: np.ndarray):
        diff = (self.vertices - cell).astype(float)
        d = np.hypot(diff[:, 0], diff[:, 1])
        m = min(2 * int(self.cfg.connect_k), len(d) - 1)
        near = np.argpartition(d, m)[: m + 1] if m > 0 else np.arange(len(d))
        return near[np.lexsort((near, d[near]))], d

    def _links_far(self, cell: np.ndarray, d: np.ndarray):
        """Sparse area: no visible milestone among the nearest, look further."""
        order = np.argsort(d, kind="stable")[: 16 * int(self.cfg.connect_k)]
        vis = ~trap(self.grid, np.broadcast_to(cell, (len(order), 2)), self.vertices[order])
        idx = order[vis][: int(self.cfg.connect_k)]
        return idx, d[idx]

    def _links(self, cell: np.ndarray):
        """Visible milestones near ``cell``: (indices, costs)."""
        order, d = self._link_order(cell)
        vis = ~trap(self.grid, np.broadcast_to(cell, (len(order), 2)), self.vertices[order])
        if not vis.any() and len(order) < len(d):
            return self._links_far(cell, d)
        idx = order[vis][: int(self.cfg.connect_k)]
        return idx, d[idx]

    def _goal_link(self, goal: np.ndarray):
        gkey = (int(goal[0]), int(goal[1]))
        if gkey not in self._goal_links:
            if len(self._goal_links) > self._cache_size:
                self._goal_links.clear()
            self._goal_links[gkey] = self._links(goal)
        return self._goal_links[gkey]

    def _link_orders(self, cells: np.ndarray) -> list:
        """``_link_order`` for M cells (M, 2) at once (same results)."""
        vf = self._vertices_f
        cf = cells.astype(float)
        d = np.hypot(vf[None, :, 0] - cf[:, None, 0], vf[None, :, 1] - cf[:, None, 1])  # (M, V), exact ints
        m = min(2 * int(self.cfg.connect_k), d.shape[1] - 1)
        if m <= 0:
            return [self._link_order(c) for c in cells]
        near = np.argpartition(d, m, axis=-1)[:, : m + 1]
        dn = np.take_along_axis(d, near, axis=-1)
        order = np.take_along_axis(near, np.lexsort((near, dn), axis=-1), axis=-1)
        return [(order[i], d[i]) for i in range(len(cells))]

    def _goal_free(self, goal: np.ndarray) -> np.ndarray:
        key = (int(goal[0]), int(goal[1]))
        g = self._goal_free_cache.get(key)
        if g is None:
            if len(self._goal_free_cache) > self._cache_size:
                self._goal_free_cache.clear()
            g = self._goal_free_cache[key] = self._nearest_free(np.asarray(goal, dtype=np.int64))
        return g

    def _plan_batch(self, starts: list, goals: list) -> list:
        res: list = [None] * len(starts)
        live, gl = [], []
        st_free = free(self.grid, np.array(starts, dtype=np.int64).reshape(-1, 2))
        for q, (st, g) in enumerate(zip(starts, goals)):
            if not st_free[q]:
                continue
            g = self._goal_free(g)
            if st[0] != g[0] or st[1] != g[1]:
                live.append(q)
                gl.append(g)
        if not live:
            return res
        st_live = np.array([starts[q] for q in live], dtype=np.int64)
        in_sight = ~trap(self.grid, st_live, np.array(gl, dtype=np.int64))  # one check for all
        links = self._start_links_many([st_live[j] for j in np.flatnonzero(~in_sight)])
        paths, owners = [], []
        for j, q in enumerate(live):
            st, g = starts[q], gl[j]
            if in_sight[j]:  # goal in sight
                paths.append(([st, g], [-1, -1]))
                owners.append(q)
                continue
            si_, sc = links[(int(st[0]), int(st[1]))]
            r = self._route(st, g, si_, sc)
            if r is not None:
                paths.append(r)
                owners.append(q)
        for q, r in zip(owners, self._finish_many(paths)):
            res[q] = r
        return res

    def _start_links_many(self, cells: list) -> dict:
        """``_links`` of many start cells: {(x, y): (milestone indices, costs)}. A pure function
        of the cell, cached (``_start_links``); the misses share one visibility check."""
        out, todo = {}, []
        for c in cells:
            key = (int(c[0]), int(c[1]))
            hit = self._start_links.get(key)
            if hit is not None:
                out[key] = hit
            elif key not in out:
                out[key] = None
                todo.append(c)
        if not todo:
            return out
        orders = self._link_orders(np.array(todo, dtype=np.int64))
        cnt = np.array([len(o) for o, _ in orders])
        frm = np.repeat(np.array(todo, dtype=np.int64), cnt, axis=0)
        vis_all = ~trap(self.grid, frm, self.vertices[np.concatenate([o for o, _ in orders])])
        bounds = np.concatenate([[0], np.cumsum(cnt)])
        if len(self._start_links) > _HOPS_CACHE:
            self._start_links.clear()
        for j, c in enumerate(todo):
            order, d = orders[j]
            vis = vis_all[bounds[j] : bounds[j + 1]]
            if not vis.any() and len(order) < len(d):
                link = self._links_far(c, d)
            else:
                si_ = order[vis][: int(self.cfg.connect_k)]
                link = (si_, d[si_])
            out[(int(c[0]), int(c[1]))] = self._start_links[(int(c[0]), int(c[1]))] = link
        return out

    def _route(self, start, goal, si_, sc):
        """Roadmap route start -> goal (or the reachable milestone closest to it) as points."""
        if len(si_) == 0:
            return None
        gi, gc = self._goal_link(goal)
        if len(gi) > 0:
            total = sc[:, None] + self.dist[np.ix_(si_, gi)] + gc[None, :]
            a, b = np.unravel_index(np.argmin(total), total.shape)
            end = goal if np.isfinite(total[a, b]) else None
        else:
            end = None
        if end is None:  # goal unreachable: the reachable milestone closest to the goal
            reach = np.isfinite(self.dist[si_]).any(axis=0)
            cand = np.flatnonzero(reach)
            dg = np.linalg.norm((self.vertices[cand] - goal).astype(float), axis=1)
            vb = cand[int(np.argmin(dg))]
            a = int(np.argmin(sc + self.dist[si_, vb]))
            gi, b = np.array([vb]), 0
        va, vb = int(si_[a]), int(gi[b])
        chain = [vb]
        while chain[-1] != va:
            p = int(self.pred[va, chain[-1]])
            if p < 0:
                return None
            chain.append(p)
        chain.reverse()
        pts = [start] + [self.vertices[i] for i in chain] + ([end] if end is not None else [])
        return pts, [-1] + chain + ([-1] if end is not None else [])

    def _finish_many(self, paths: list) -> list:
        """Dedup, prefix, shortcut and densify many point lists with shared vectorised checks.

        ``paths`` holds (points, labels): label = roadmap vertex index, -1 for start/goal.
        Visibility and densified hops between two roadmap vertices are pure functions of the
        pair and are cached (``_vis_vv``, ``_hops_vv``): routes toward the same goal share
        most of their chain, so most checks are answered from the caches (same results)."""
        prepared, labels = [], []
        for pts, lab in paths:
            arr = np.array(pts, dtype=np.int64).reshape(-1, 2)
            keep = np.ones(len(arr), dtype=bool)
            keep[1:] = np.any(arr[1:] != arr[:-1], axis=1)
            pts = list(arr[keep])
            lab = [lab[i] for i in np.flatnonzero(keep)]
            if len(pts) >= 2:
                pts = self._prefix(pts)
                lab = lab[: len(pts)]
                prepared.append(pts)
            else:
                prepared.append(None)
            labels.append(lab)
        ok = [i for i, p in enumerate(prepared) if p is not None]
        if self.cfg.simplify and ok:
            for i, (p, lb) in zip(ok, self._shortcut_many([prepared[i] for i in ok], [labels[i] for i in ok])):
                prepared[i], labels[i] = p, lb
        out: list = [None] * len(paths)
        if ok:
            for i, r in zip(ok, self._densify_many([prepared[i] for i in ok], [labels[i] for i in ok])):
                if r is not None and len(r):
                    out[i] = r[: int(self.cfg.max_detour_waypoints)]
        return out

    def _visible(self, frm: np.ndarray, to: np.ndarray, la: np.ndarray, lb: np.ndarray) -> np.ndarray:
        """~trap(frm, to), answered from the vertex-pair cache where both labels are vertices."""
        vv = (la >= 0) & (lb >= 0)
        out = np.empty(len(frm), dtype=bool)
        code = np.zeros(len(frm), dtype=np.int8)
        code[vv] = self._vis_vv[la[vv], lb[vv]]
        todo = code == 0
        if todo.any():
            out[todo] = ~trap(self.grid, frm[todo], to[todo])
            new = todo & vv
            self._vis_vv[la[new], lb[new]] = np.where(out[new], 1, 2).astype(np.int8)
        known = ~todo
        out[known] = code[known] == 1
        return out

    def _prefix(self, pts):
        """Only the part of the path the agent can fly in ``max_detour_waypoints`` hops matters."""
        budget = (int(self.cfg.max_detour_waypoints) + 2) * self.v_max_cells
        arr = np.array(pts, dtype=float)
        seg = np.hypot(*(arr[1:] - arr[:-1]).T)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        k = int(np.searchsorted(cum, budget)) + 1  # keep one vertex beyond the budget
        return pts[: max(2, k + 1)]

    def _shortcut_many(self, paths: list, labels: list) -> tuple:
        """Greedy shortcut: from each kept waypoint jump to the farthest visible one of the
        next ``_SHORTCUT_LOOKAHEAD`` (visibility of all pairs of all paths in one check).
        Returns a list of (points, labels)."""
        la = _SHORTCUT_LOOKAHEAD
        frm, to, lfrm, lto, where = [], [], [], [], []
        for pi, pts in enumerate(paths):
            n = len(pts)
            if n <= 2:
                continue
            arr = np.array(pts, dtype=np.int64)
            lab = np.asarray(labels[pi], dtype=np.int64)
            ia, ja, valid = _pairs(n, la)
            frm.append(arr[ia])
            to.append(arr[ja])
            lfrm.append(lab[ia])
            lto.append(lab[ja])
            where.append((pi, n, valid))
        out = [(p, lb) for p, lb in zip(paths, labels)]
        if not where:
            return out
        vis_all = self._visible(np.concatenate(frm), np.concatenate(to), np.concatenate(lfrm), np.concatenate(lto))
        pos = 0
        for pi, n, valid in where:
            vis = np.zeros((n, la), dtype=bool)
            k = int(valid.sum())
            vis[valid] = vis_all[pos : pos + k]
            pos += k
            # farthest visible of the lookahead per waypoint (i + 1 when none is visible)
            last = la - 1 - np.argmax(vis[:, ::-1], axis=1)
            jump = np.where(vis.any(axis=1), np.arange(n) + 2 + last, np.arange(n) + 1).tolist()
            pts, lab = paths[pi], labels[pi]
            kept, klab = [pts[0]], [lab[0]]
            i = 0
            while i < n - 1:
                j = jump[i]
                kept.append(pts[j])
                klab.append(lab[j])
                i = j
            out[pi] = (kept, klab)
        return out

    def _densify_many(self, paths: list, labels: list | None = None) -> list:
        """Split every segment of every path into hops <= v_max, each a valid straight move.

        Every segment is cut uniformly into k0 = ceil(length / v_max) pieces, all checked in
        one vectorised call; the failing ones (rounding can cut an obstacle corner) try
        k0+1..k0+5 pieces in a second call (smallest valid k wins), else a greedy walk.
        """
        arrs = [np.array(p, dtype=np.int64) for p in paths]
        a = np.concatenate([x[:-1] for x in arrs])
        b = np.concatenate([x[1:] for x in arrs])
        nseg = [len(x) - 1 for x in arrs]
        if len(a) == 0:
            return [None] * len(paths)
        if labels is None:
            labels = [[-1] * len(x) for x in arrs]
        la = np.concatenate([np.asarray(lb[:-1], dtype=np.int64) for lb in labels])
        lb_ = np.concatenate([np.asarray(lb[1:], dtype=np.int64) for lb in labels])
        vkeys = [(int(x), int(y)) if x >= 0 and y >= 0 else None for x, y in zip(la, lb_)]
        seg = (b - a).astype(float)
        k0 = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / self.v_max_cells - 1e-9).astype(np.int64))
        hops: list = [self._hops_vv.get(k) if k is not None else None for k in vkeys]
        cached = [h is not None for h in hops]
        # k0 pieces for every segment first; the 5 finer cuts only for the segments that failed
        first = np.array([s_i for s_i in range(len(a)) if hops[s_i] is None], dtype=np.int64)
        for opts, todo in ((np.arange(1), first), (np.arange(1, _K_OPTS), None)):
            if todo is None:
                todo = np.array([s_i for s_i in range(len(a)) if hops[s_i] is None], dtype=np.int64)
                if len(todo) == 0:
                    break
            if len(todo) == 0:
                continue
            no = len(opts)
            seg_of = np.repeat(todo, no)
            kk = k0[seg_of] + np.tile(opts, len(todo))
            to, sid, bad = self._cut(a[seg_of], b[seg_of], kk)
            bad_opt = np.zeros(len(kk), dtype=bool)
            np.logical_or.at(bad_opt, sid, bad)
            bounds = np.concatenate([[0], np.cumsum(kk)])
            ok = ~bad_opt.reshape(len(todo), no)
            for t_i, s_i in enumerate(todo):
                good = np.flatnonzero(ok[t_i])
                if len(good):
                    c = t_i * no + int(good[0])
                    hops[s_i] = to[bounds[c] : bounds[c + 1]]
        for s_i in range(len(a)):
            if hops[s_i] is None:
                g = self._greedy(a[s_i], b[s_i])
                hops[s_i] = None if g is None else np.array(g, dtype=np.int64).reshape(-1, 2)
                if hops[s_i] is None:
                    hops[s_i] = _FAIL
        if len(self._hops_vv) > _HOPS_CACHE:
            self._hops_vv.clear()
        for s_i, k in enumerate(vkeys):
            if k is not None and not cached[s_i]:
                self._hops_vv[k] = hops[s_i] if hops[s_i] is _FAIL else hops[s_i].copy()
        out, pos = [], 0
        for n in nseg:
            part = hops[pos : pos + n]
            pos += n
            out.append(None if any(h is _FAIL for h in part) else np.concatenate(part).reshape(-1, 2))
        return out

    def _cut(self, a, b, k):
        """Uniform cuts of segments a->b into k pieces: (points, segment id, hop invalid)."""
        seg = (b - a).astype(float)
        sid = np.repeat(np.arange(len(a)), k)
        piece = np.arange(len(sid)) - (np.cumsum(k) - k)[sid] + 1
        to = np.rint(a[sid] + seg[sid] * (piece / k[sid])[:, None]).astype(np.int64)
        last = piece == k[sid]
        to[last] = b[sid[last]]
        frm = np.empty_like(to)
        frm[1:] = to[:-1]
        first = piece == 1
        frm[first] = a[sid[first]]
        st = to - frm
        bad = trap(self.grid, frm, to) | (np.hypot(st[:, 0], st[:, 1]) > self.v_max_cells + 1e-9)
        return to, sid, bad

    def _greedy(self, prev, nxt):
        """Farthest valid hop <= v_max along the segment, repeatedly (rounding corner cases).

        The hops between all pairs of sample cells within v_max are checked in one call."""
        vmax = self.v_max_cells
        seg = (nxt - prev).astype(float)
        n = max(2, int(np.ceil(2.0 * np.hypot(*seg))))
        samples = np.rint(prev + seg[None, :] * (np.arange(0, n + 1)[:, None] / n)).astype(np.int64)
        keep = np.ones(len(samples), dtype=bool)
        keep[1:] = np.any(samples[1:] != samples[:-1], axis=1)
        samples = samples[keep]  # samples[0] == prev, samples[-1] == nxt
        m = len(samples)
        w = max(1, int(np.ceil(vmax)) * 2 + 2)  # samples ahead that can lie within v_max
        ii, kk = np.meshgrid(np.arange(m), np.arange(1, w + 1), indexing="ij")
        jj = ii + kk
        valid = jj < m
        st = samples[np.minimum(jj, m - 1)] - samples[ii]
        valid &= np.hypot(st[..., 0], st[..., 1]) <= vmax + 1e-9
        ok = np.zeros((m, w), dtype=bool)
        ok[valid] = ~trap(self.grid, samples[ii[valid]], samples[jj[valid]])
        hops, i = [], 0
        while i < m - 1:
            far = np.flatnonzero(ok[i])
            if len(far) == 0:
                return None
            i = i + 1 + int(far[-1])
            hops.append(samples[i])
        return hops


def make_planner(grid: OccupancyGrid, planner_config, v_max_cells: float = 5.0):
    """The planner ``planner.roadmap`` selects: one global PRM (``"global"``) or the paper's
    incremental visibility roadmap grown per query (``"incremental"``)."""
    if getattr(planner_config, "roadmap", "global") == "incremental":
        from gcs_mec.incremental_planner import IncrementalPlanner

        return IncrementalPlanner(grid, planner_config, v_max_cells=v_max_cells)
    return DetourPlanner(grid, planner_config, v_max_cells=v_max_cells)
