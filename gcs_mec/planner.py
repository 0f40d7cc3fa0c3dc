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

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from missions.grid import OccupancyGrid
from uav_firmware_sim.brain.validation import free, trap

log = logging.getLogger("gcs_mec.planner")

_K_OPTS = 6  # uniform subdivisions tried per segment before the greedy fallback
_SHORTCUT_LOOKAHEAD = 8  # waypoints ahead tried by the greedy shortcut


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
        deadline = time.perf_counter() + float(self.cfg.roadmap_seconds) * 10.0
        prm.growRoadmapPtc(
            ob.PlannerTerminationCondition(lambda: prm.milestoneCount() >= n_target or time.perf_counter() > deadline)
        )
        if prm.milestoneCount() < n_target:
            log.warning("roadmap stopped at %d of %d milestones (time cap)", prm.milestoneCount(), n_target)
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
        graph = csr_matrix((wts, (rows, cols)), shape=(nv, nv))
        self.dist, self.pred = shortest_path(graph, method="D", directed=False, return_predecessors=True)
        self._ob, self._og, self._si, self._prm, self._keep = ob, og, si, prm, (keep, mv)

    @property
    def roadmap_vertex_count(self) -> int:
        return int(self._prm.milestoneCount())

    # --- queries -------------------------------------------------------------------------
    def plan(self, start_cell, goal_cell) -> np.ndarray | None:
        """Waypoints (K, 2) int64 from ``start_cell`` (excluded) toward ``goal_cell``, or None."""
        key = (int(start_cell[0]), int(start_cell[1]), int(goal_cell[0]), int(goal_cell[1]))
        if key in self._cache:
            self._cache.move_to_end(key)
            self.hits += 1
            r = self._cache[key]
            return None if r is None else r.copy()
        self.misses += 1
        r = self._plan(np.array(key[:2], dtype=np.int64), np.array(key[2:], dtype=np.int64))
        self._cache[key] = r
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return None if r is None else r.copy()

    def _nearest_free(self, cell: np.ndarray) -> np.ndarray:
        if bool(free(self.grid, cell)):
            return cell
        d = np.abs(self._free_cells - cell).sum(axis=1)
        return self._free_cells[int(np.argmin(d))]

    def _links(self, cell: np.ndarray):
        """Visible milestones near ``cell``: (indices, costs)."""
        diff = (self.vertices - cell).astype(float)
        d = np.hypot(diff[:, 0], diff[:, 1])
        m = min(2 * int(self.cfg.connect_k), len(d) - 1)
        near = np.argpartition(d, m)[: m + 1] if m > 0 else np.arange(len(d))
        order = near[np.lexsort((near, d[near]))]
        vis = ~trap(self.grid, np.broadcast_to(cell, (len(order), 2)), self.vertices[order])
        if not vis.any() and len(order) < len(d):  # sparse area: look further
            order = np.argsort(d, kind="stable")[: 16 * int(self.cfg.connect_k)]
            vis = ~trap(self.grid, np.broadcast_to(cell, (len(order), 2)), self.vertices[order])
        idx = order[vis][: int(self.cfg.connect_k)]
        return idx, d[idx]

    def _plan(self, start: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
        if not bool(free(self.grid, start)):
            return None
        goal = self._nearest_free(goal)
        if np.array_equal(start, goal):
            return None
        if not bool(trap(self.grid, start, goal)):
            return self._finish([start, goal])
        si_, sc = self._links(start)
        gkey = (int(goal[0]), int(goal[1]))
        if gkey not in self._goal_links:
            if len(self._goal_links) > self._cache_size:
                self._goal_links.clear()
            self._goal_links[gkey] = self._links(goal)
        gi, gc = self._goal_links[gkey]
        if len(si_) == 0:
            return None
        if len(gi) > 0:
            total = sc[:, None] + self.dist[np.ix_(si_, gi)] + gc[None, :]
            a, b = np.unravel_index(np.argmin(total), total.shape)
            end = goal if np.isfinite(total[a, b]) else None
        else:
            total = np.full((1, 1), np.inf)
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
        pts = [start] + [self.vertices[i] for i in reversed(chain)] + ([end] if end is not None else [])
        return self._finish(pts)

    def _finish(self, pts) -> np.ndarray | None:
        pts = [np.asarray(p, dtype=np.int64) for p in pts]
        pts = [p for i, p in enumerate(pts) if i == 0 or not np.array_equal(p, pts[i - 1])]
        if len(pts) < 2:
            return None
        pts = self._prefix(pts)
        if self.cfg.simplify:
            pts = self._shortcut(pts)
        out = self._densify(pts)
        if out is None or len(out) == 0:
            return None
        return out[: int(self.cfg.max_detour_waypoints)]

    def _prefix(self, pts):
        """Only the part of the path the agent can fly in ``max_detour_waypoints`` hops matters."""
        budget = (int(self.cfg.max_detour_waypoints) + 2) * self.v_max_cells
        arr = np.array(pts, dtype=float)
        seg = np.hypot(*(arr[1:] - arr[:-1]).T)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        k = int(np.searchsorted(cum, budget)) + 1  # keep one vertex beyond the budget
        return pts[: max(2, k + 1)]

    def _shortcut(self, pts):
        """Greedy shortcut: from each kept waypoint jump to the farthest visible one of the
        next ``_SHORTCUT_LOOKAHEAD`` (visibility of all pairs in one vectorised check)."""
        n = len(pts)
        if n <= 2:
            return pts
        arr = np.array(pts, dtype=np.int64)
        la = _SHORTCUT_LOOKAHEAD
        ii, kk = np.meshgrid(np.arange(n), np.arange(2, la + 2), indexing="ij")
        jj = ii + kk
        valid = jj < n
        vis = np.zeros((n, la), dtype=bool)
        vis[valid] = ~trap(self.grid, arr[ii[valid]], arr[jj[valid]])
        out = [pts[0]]
        i = 0
        while i < n - 1:
            far = np.flatnonzero(vis[i])
            j = i + 2 + int(far[-1]) if len(far) else i + 1
            out.append(pts[j])
            i = j
        return out

    def _densify(self, pts) -> np.ndarray | None:
        """Split every segment into hops <= v_max, each a valid straight move.

        All segments are cut uniformly into k = ceil(length / v_max) pieces and checked in
        one vectorised call; segments where rounding cut an obstacle corner retry with
        k+1..k+5 pieces (again all at once), then fall back to a greedy walk.
        """
        arr = np.array(pts, dtype=np.int64)
        a, b = arr[:-1], arr[1:]
        if len(a) == 0:
            return np.zeros((0, 2), np.int64)
        seg = (b - a).astype(float)
        k0 = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / self.v_max_cells - 1e-9).astype(np.int64))
        result: list = [None] * len(a)
        todo = np.arange(len(a))
        for extra in range(_K_OPTS):
            if len(todo) == 0:
                break
            to, sid, bad = self._cut(a[todo], b[todo], k0[todo] + extra)
            bad_seg = np.zeros(len(todo), dtype=bool)
            np.logical_or.at(bad_seg, sid, bad)
            bounds = np.concatenate([[0], np.cumsum(k0[todo] + extra)])
            for j_, s_i in enumerate(todo):
                if not bad_seg[j_]:
                    result[s_i] = to[bounds[j_] : bounds[j_ + 1]]
            todo = todo[bad_seg]
        for s_i in todo:
            g = self._greedy(a[s_i], b[s_i])
            if g is None:
                return None
            result[s_i] = np.array(g, dtype=np.int64).reshape(-1, 2)
        return np.concatenate(result).reshape(-1, 2)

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
        """Farthest valid hop <= v_max along the segment, repeatedly (rounding corner cases)."""
        vmax = self.v_max_cells
        hops = []
        seg = (nxt - prev).astype(float)
        n = max(2, int(np.ceil(2.0 * np.hypot(*seg))))
        samples = np.rint(prev + seg[None, :] * (np.arange(1, n + 1)[:, None] / n)).astype(np.int64)
        keep = np.ones(len(samples), dtype=bool)
        keep[1:] = np.any(samples[1:] != samples[:-1], axis=1)
        samples = samples[keep]
        while not np.array_equal(prev, nxt) and len(samples):
            step = samples - prev
            near = (np.hypot(step[:, 0], step[:, 1]) <= vmax + 1e-9) & np.any(step != 0, axis=1)
            idx = np.flatnonzero(near)
            if len(idx) == 0:
                return None
            ok = ~trap(self.grid, np.broadcast_to(prev, (len(idx), 2)), samples[idx])
            if not ok.any():
                return None
            j = int(idx[np.flatnonzero(ok)[-1]])
            prev = samples[j]
            hops.append(prev)
            samples = samples[j + 1 :]
        return hops if np.array_equal(prev, nxt) else None
