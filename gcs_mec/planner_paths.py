"""Reference path finishing of the MEC detour planners: dedup, flyable prefix, greedy
shortcut, densification into valid hops <= v_max (numpy, vectorised across paths).

:class:`PathFinisher` is a mixin of :class:`gcs_mec.planner.DetourPlanner` (and so of the
incremental planner); it needs ``grid``, ``cfg``, ``v_max_cells`` and the vertex-pair caches
``_vis_vv`` / ``_hops_vv``. These methods are the reference for the compiled kernels in
:mod:`gcs_mec._planner_jit` (same waypoints bit for bit, tests/gcs_mec/test_planner_jit.py).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from gcs_mec import _planner_jit as _pj
from uav_firmware_sim.brain import validation
from uav_firmware_sim.brain.validation import trap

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


def grid_args(grid) -> tuple:
    """The padded occupancy arguments of the brain's compiled segment kernel for ``grid``."""
    flat, stride = validation._padded(grid)
    pad = validation._PAD
    return flat, stride, pad, grid.width_cells + pad - 1, grid.height_cells + pad - 1


class PathFinisher:
    """Dedup, prefix, shortcut and densify planned point lists (reference numpy methods)."""

    compiled = False  # set by the planner: batches of >= _planner_jit.MIN_REQUESTS use the kernels

    def _use_kernels(self, n_requests: int) -> bool:
        """Kernels for batches of >= MIN_REQUESTS, and for any batch once they are loaded."""
        return bool(self.compiled) and _pj.AVAILABLE and n_requests > 0 and (n_requests >= _pj.MIN_REQUESTS or _pj.loaded())

    def _finish_args(self) -> tuple:
        """Scalar and table arguments the kernels share (same values as the methods below)."""
        from uav_firmware_sim.brain import _jit_step

        return (bool(self.cfg.simplify), _SHORTCUT_LOOKAHEAD, (int(self.cfg.max_detour_waypoints) + 2) * self.v_max_cells,
                float(self.v_max_cells), _K_OPTS, self._vis_vv, *grid_args(self.grid),
                *_jit_step.seg_args(self.grid, self.v_max_cells)[1:])

    def _out_buffers(self, n: int) -> tuple:
        return np.zeros((n, int(self.cfg.max_detour_waypoints), 2), dtype=np.int64), np.zeros(n, dtype=np.int64)

    def _finish_many(self, paths: list) -> list:
        """:meth:`_finish_reference`, by the compiled kernel for large batches (same results)."""
        if not self._use_kernels(len(paths)):
            return self._finish_reference(paths)
        lens = [len(p) for p, _ in paths]
        off = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
        pts = np.concatenate([np.asarray(p, dtype=np.int64).reshape(-1, 2) for p, _ in paths]) if off[-1] else \
            np.zeros((0, 2), dtype=np.int64)
        lab = np.concatenate([np.asarray(lb, dtype=np.int64).reshape(-1) for _, lb in paths]) if off[-1] else \
            np.zeros(0, dtype=np.int64)
        out, out_len = self._out_buffers(len(paths))
        _pj.finish_all(pts, lab, off, *self._finish_args(), out, out_len)
        return [out[i, :k].copy() if k > 0 else None for i, k in enumerate(out_len.tolist())]

    def _finish_reference(self, paths: list) -> list:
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
