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

Per-request work (start linking, route, prefix, shortcut, densify) runs in the numba kernels of
:mod:`gcs_mec._planner_jit` for batches of requests; the numpy methods here and in
:mod:`gcs_mec.planner_paths` are the reference and give the same waypoints bit for bit.
"""

from __future__ import annotations

import logging
import time
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from gcs_mec import _planner_jit as _pj
from gcs_mec.planner_cache import LinkTable, ResultCache, request_keys
from gcs_mec.planner_paths import PathFinisher, grid_args
from missions.grid import OccupancyGrid
from uav_firmware_sim.brain.validation import free, trap

log = logging.getLogger("gcs_mec.planner")


def _ompl():
    from ompl import base as ob, geometric as og, util as ou

    ou.setLogLevel(ou.LOG_WARN)
    return ob, og


def _one_segment_test(grid: OccupancyGrid):
    """``blocked(a, b) -> bool`` for one segment between cells, the roadmap's motion check (tens
    of thousands of calls): the compiled exact test when numba is there (about 20x faster than
    ``validation.trap`` on one segment; the planner loads it for its queries anyway; same
    results on cell end points, tests/uav_firmware_sim/test_validation_jit.py), else ``trap``."""
    from uav_firmware_sim.brain import _jit
    from uav_firmware_sim.brain.validation import _blocked_compiled

    if not _jit.AVAILABLE:
        return lambda a, b: bool(trap(grid, a, b))
    return lambda a, b: bool(_blocked_compiled(grid, a[None].astype(float), b[None].astype(float))[0])


class DetourPlanner(PathFinisher):
    """Roadmap detours toward the gbest region; ``plan(start, goal) -> (K, 2) cells | None``.

    ``compiled``: batches of at least ``_planner_jit.MIN_REQUESTS`` cache misses are routed and
    finished by the numba kernels of :mod:`gcs_mec._planner_jit` (same answers); False keeps
    every request on the numpy reference methods."""

    def __init__(self, grid: OccupancyGrid, planner_config, v_max_cells: float = 5.0, cache_size: int = 4096,
                 compiled: bool = True):
        self.grid = grid
        self.compiled = bool(compiled)
        self.cfg = planner_config
        self.v_max_cells = float(v_max_cells)
        self._cache = ResultCache(cache_size)  # (start, goal) -> answer
        self._goal_free_cache: dict = {}
        self._link_table = LinkTable(grid.width_cells, grid.height_cells, int(planner_config.connect_k))  # cell -> milestones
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

        blocked_one = _one_segment_test(g)

        class _Motion(ob.MotionValidator):
            def checkMotion(self, s1, s2):  # noqa: N802 - OMPL API
                return not blocked_one(cell(s1), cell(s2))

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
        way, n = self.plan_arrays(starts, goals)
        return [way[q, :k].copy() if k > 0 else None for q, k in enumerate(n.tolist())]

    def plan_arrays(self, starts, goals) -> tuple[np.ndarray, np.ndarray]:
        """``plan_many`` as arrays: waypoints (M, K, 2) (K = ``planner.max_detour_waypoints``)
        and counts (M,), 0 where ``plan`` gives None; entries beyond a count are undefined.
        The batch engine's entry: answers found in the cache and the new ones go in and out
        with array operations, no Python object per request."""
        starts = np.asarray(starts, dtype=np.int64).reshape(-1, 2)
        goals = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
        way, n = self._out_buffers(len(starts))
        keys = request_keys(starts, goals)
        rows = self._cache.lookup(keys, way.shape[1])
        hit = rows >= 0
        self.hits += int(np.count_nonzero(hit))
        way[hit], n[hit] = self._cache.way[rows[hit]], self._cache.n[rows[hit]]
        miss = np.flatnonzero(~hit)
        if len(miss):
            first: dict = {}
            for q in miss.tolist():  # distinct requests, first seen first
                first.setdefault(keys[q], q)
            uq = np.fromiter(first.values(), dtype=np.int64, count=len(first))
            self.misses += len(uq)
            w_u, n_u = self._plan_batch(starts[uq], goals[uq])
            self._cache.store(list(first), w_u, n_u)
            at = np.fromiter((first[keys[q]] for q in miss.tolist()), dtype=np.int64, count=len(miss))
            pos = np.searchsorted(uq, at)  # uq ascends (first-seen indices of the ascending misses)
            way[miss], n[miss] = w_u[pos], n_u[pos]
        return way, n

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
        """``_links`` of a goal cell through the link table (a pure function of the cell)."""
        hit = self._table().get(goal)
        if hit is None:
            hit = self._links(goal)
            self._table().add_lists(np.asarray(goal, dtype=np.int64).reshape(1, 2), [hit])
        return hit

    def _table(self) -> LinkTable:
        """The link table, emptied when ``planner.connect_k`` changed (its row width)."""
        if self._link_table.k != int(self.cfg.connect_k):
            self._link_table = LinkTable(self.grid.width_cells, self.grid.height_cells, int(self.cfg.connect_k))
        return self._link_table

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

    def _plan_batch(self, starts: np.ndarray, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Answers of distinct requests (M, 2) -> (M, 2) as ``plan_arrays``' (waypoints, counts)."""
        way, n = self._out_buffers(len(starts))
        st_free = free(self.grid, starts)
        gl = goals.copy()
        for q in np.flatnonzero(st_free & ~free(self.grid, goals)).tolist():  # an occupied goal: its nearest free cell
            gl[q] = self._goal_free(gl[q])
        live = np.flatnonzero(st_free & np.any(starts != gl, axis=1))
        if not len(live):
            return way, n
        st_live, gl_live = starts[live], gl[live]
        in_sight = ~trap(self.grid, st_live, gl_live)  # one check for all
        if self._use_kernels(len(live)):
            way[live], n[live] = self._plan_compiled(st_live, gl_live, in_sight)
            return way, n
        links = self._start_links_many(st_live[~in_sight])
        paths, owners = [], []
        for j, q in enumerate(live.tolist()):
            st, g = st_live[j], gl_live[j]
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
            if r is not None and len(r):
                way[q, : len(r)], n[q] = r, len(r)
        return way, n

    def _plan_compiled(self, starts: np.ndarray, goals: np.ndarray, in_sight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Route and finish live requests (free start != free goal) in one compiled call:
        the same answers as ``_route`` + ``_finish_many`` (:mod:`gcs_mec._planner_jit`); the
        start and goal links come from the link table (rows -1: in sight, none needed)."""
        s_row = np.full(len(starts), -1, dtype=np.int64)
        g_row = np.full(len(starts), -1, dtype=np.int64)
        far = np.flatnonzero(~in_sight)
        if len(far):
            self._fill_links(np.concatenate([starts[far], goals[far]]))
            s_row[far], g_row[far] = self._link_table.rows_of(starts[far]), self._link_table.rows_of(goals[far])
        t = self._link_table
        out, out_len = self._out_buffers(len(starts))
        _pj.plan_all(starts, goals, np.ascontiguousarray(in_sight), s_row, g_row, t.idx.reshape(-1), t.cost.reshape(-1),
                     t.n, t.k, self.dist, self.pred, self.vertices, *self._finish_args(), out, out_len)
        return out, out_len

    def _fill_links(self, cells: np.ndarray) -> None:
        """Put the links of the cells (M, 2) the table lacks into it (the compiled kernel for
        the start links' batches, else the numpy reference)."""
        todo = self._table().missing(cells)
        if not len(todo):
            return
        if self._use_kernels(len(todo)):
            self._table().add(todo, *self._links_arrays(todo))
        else:
            self._table().add_lists(todo, self._links_numpy(todo))

    def _start_links_many(self, cells: np.ndarray) -> dict:
        """``_links`` of many start cells: {(x, y): (milestone indices, costs)}. A pure function
        of the cell, kept in the link table; the misses share one visibility check."""
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        self._fill_links(cells)
        return {(int(c[0]), int(c[1])): self._link_table.get(c) for c in cells}

    def _links_numpy(self, cells: np.ndarray) -> list:
        """``_links`` of M cells (M, 2), reference: one distance table, one visibility check."""
        orders = self._link_orders(cells)
        cnt = np.array([len(o) for o, _ in orders])
        frm = np.repeat(cells, cnt, axis=0)
        vis_all = ~trap(self.grid, frm, self.vertices[np.concatenate([o for o, _ in orders])])
        bounds = np.concatenate([[0], np.cumsum(cnt)])
        links = []
        for j, c in enumerate(cells):
            order, d = orders[j]
            vis = vis_all[bounds[j] : bounds[j + 1]]
            if not vis.any() and len(order) < len(d):
                links.append(self._links_far(c, d))
            else:
                si_ = order[vis][: int(self.cfg.connect_k)]
                links.append((si_, d[si_]))
        return links

    def _links_compiled(self, cells: np.ndarray) -> list:
        """:meth:`_links_numpy` by the kernel (same links), as a list of (indices, costs)."""
        idx, cost, n = self._links_arrays(cells)
        return [(idx[j, : n[j]].copy(), cost[j, : n[j]].copy()) for j in range(len(cells))]

    def _links_arrays(self, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_links_numpy` of cells (M, 2) by the kernel as (M, k) indices and costs and
        (M,) counts; the cells whose nearest set ``np.argpartition`` decides (a distance tie
        at the cut) and the sparse ones (none visible: ``_links_far``) take the numpy path."""
        k = int(self.cfg.connect_k)
        idx = np.zeros((len(cells), k), dtype=np.int64)
        cost = np.zeros((len(cells), k))
        n = np.zeros(len(cells), dtype=np.int64)
        m = min(2 * k, len(self.vertices) - 1)
        status = np.ones(len(cells), dtype=np.int64)
        if m > 0:
            _pj.start_links(cells, self.vertices, m, k, *grid_args(self.grid), idx, cost, n, status)
        redo = np.flatnonzero(status != 0)
        for j, (i_, c_) in zip(redo.tolist(), self._links_numpy(cells[redo]) if len(redo) else []):
            idx[j], cost[j], n[j] = 0, 0.0, len(i_)
            idx[j, : len(i_)], cost[j, : len(c_)] = i_, c_
        return idx, cost, n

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

def make_planner(grid: OccupancyGrid, planner_config, v_max_cells: float = 5.0):
    """The planner ``planner.roadmap`` selects: one global PRM (``"global"``) or the paper's
    incremental visibility roadmap grown per query (``"incremental"``)."""
    if getattr(planner_config, "roadmap", "global") == "incremental":
        from gcs_mec.incremental_planner import IncrementalPlanner

        return IncrementalPlanner(grid, planner_config, v_max_cells=v_max_cells)
    return DetourPlanner(grid, planner_config, v_max_cells=v_max_cells)
