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
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from gcs_mec.planner import DetourPlanner
from uav_firmware_sim.brain.validation import free, trap

_DRAW_FACTOR = 4  # uniform cells drawn per wanted free sample (rejection of obstacle cells)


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

    def _plan_batch(self, starts: list, goals: list) -> list:
        res: list = [None] * len(starts)
        paths, owners = [], []
        st_free = free(self.grid, np.array(starts, dtype=np.int64).reshape(-1, 2))
        for q, (st, g) in enumerate(zip(starts, goals)):
            if not st_free[q]:
                continue
            g = self._goal_free(g)
            if st[0] == g[0] and st[1] == g[1]:
                continue
            pts = self._grow(np.asarray(st, dtype=np.int64), np.asarray(g, dtype=np.int64))
            if pts is not None:
                paths.append((pts, [-1] * len(pts)))
                owners.append(q)
        for q, r in zip(owners, self._finish_many(paths)):
            res[q] = r
        return res

    def _samples(self, rng: np.random.Generator, start, goal, k: int) -> np.ndarray:
        """Up to ``incremental_batch`` free cells in the k-th (wider) box around start and goal."""
        g = self.grid
        span = float(np.hypot(*(goal - start).astype(float)))
        margin = max(2.0 * self.v_max_cells, 0.5 * span) * (1.0 + 0.5 * k)
        lo = np.maximum(np.minimum(start, goal) - margin, 0)
        hi = np.minimum(np.maximum(start, goal) + margin, [g.width_cells - 1, g.height_cells - 1])
        want = int(self.cfg.incremental_batch)
        u = rng.random((_DRAW_FACTOR * want, 2))
        cells = np.rint(lo + u * (hi - lo)).astype(np.int64)
        return cells[free(g, cells)][:want]

    def _grow(self, start: np.ndarray, goal: np.ndarray):
        """Node path start -> goal (or toward it) over the grown visibility graph, or None."""
        ss = np.random.SeedSequence([int(self.cfg.seed) & 0xFFFFFFFF, *map(int, start), *map(int, goal)])
        rng = np.random.Generator(np.random.PCG64(ss))
        nodes = np.stack([start, goal])
        rows, cols = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
        if not trap(self.grid, start, goal):
            return [start, goal]
        k, drawn = 0, 0
        while drawn < int(self.cfg.incremental_max_samples):
            new = self._samples(rng, start, goal, k)
            k += 1
            drawn += int(self.cfg.incremental_batch)
            if len(new) == 0:
                continue
            m0 = len(nodes)
            nodes = np.concatenate([nodes, new])
            ii, jj = np.meshgrid(np.arange(m0, len(nodes)), np.arange(len(nodes)), indexing="ij")
            ii, jj = ii.ravel(), jj.ravel()
            keep = jj < ii
            ii, jj = ii[keep], jj[keep]
            d = np.hypot(*(nodes[ii] - nodes[jj]).astype(float).T)
            near = (d <= self._radius) & (d > 0)
            ii, jj = ii[near], jj[near]
            vis = ~trap(self.grid, nodes[ii], nodes[jj])
            rows.append(ii[vis])
            cols.append(jj[vis])
            graph = self._graph(nodes, rows, cols)
            _, comp = connected_components(graph, directed=False)
            if comp[0] == comp[1]:
                return self._path(graph, nodes, 1)
        graph = self._graph(nodes, rows, cols)
        _, comp = connected_components(graph, directed=False)
        reach = np.flatnonzero(comp == comp[0])
        if len(reach) <= 1:
            return None
        dg = np.hypot(*(nodes[reach] - goal).astype(float).T)
        return self._path(graph, nodes, int(reach[np.lexsort((reach, dg))[0]]))

    @staticmethod
    def _graph(nodes, rows, cols):
        r, c = np.concatenate(rows), np.concatenate(cols)
        w = np.hypot(*(nodes[r] - nodes[c]).astype(float).T) + 1e-9
        return coo_matrix((w, (r, c)), shape=(len(nodes), len(nodes))).tocsr()

    @staticmethod
    def _path(graph, nodes, target: int) -> list:
        _, pred = dijkstra(graph, directed=False, indices=0, return_predecessors=True)
        chain = [target]
        while chain[-1] != 0:
            chain.append(int(pred[chain[-1]]))
        return [nodes[i] for i in reversed(chain)]
