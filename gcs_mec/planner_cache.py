"""Array caches of the detour planners: answers per (start, goal) and milestone links per cell.

Both hold pure functions of their key (the planner's answer to a request, the visible
milestones of a cell), so what they hold never changes a result, only the work: they exist
so that a batch of requests is looked up and written back with a few array operations
instead of one Python object per request (the batch engine asks tens of thousands of
requests per configuration).

:class:`ResultCache`: (start, goal) -> waypoints ``(K, 2)`` and count (0: None), rows of one
ring buffer; a full ring overwrites its oldest rows. :class:`LinkTable`: map cell ->
(milestone indices, costs) rows of at most ``connect_k`` links, the layout the compiled
router reads (row ``s`` = links ``idx[s, :n[s]]``), grown as cells are added.
"""

from __future__ import annotations

import numpy as np

_PACK = 1 << 15  # cells with coordinates in [0, 2^15) pack into one int64 key (16 bits each)


def request_keys(starts: np.ndarray, goals: np.ndarray) -> list:
    """One hashable key per request (start (Q, 2), goal (Q, 2) int64): an int when every
    coordinate is in [0, 2^15) (the maps the engine plans on), else a 4-tuple."""
    k4 = np.concatenate([starts, goals], axis=1)
    if not k4.size:
        return []
    if int(k4.min()) >= 0 and int(k4.max()) < _PACK:
        return ((k4[:, 0] | (k4[:, 1] << 16)) | ((k4[:, 2] << 32) | (k4[:, 3] << 48))).tolist()
    return list(map(tuple, k4.tolist()))


class ResultCache:
    """Answers of ``size`` requests at most, as rows of ``way`` (waypoints, zero beyond the
    count) and ``n`` (counts; 0 = None), found by key (:func:`request_keys`)."""

    def __init__(self, size: int):
        self.size = max(int(size), 1)
        self._slot: dict = {}
        self._keys: list = [None] * self.size
        self.way = np.zeros((0, 0, 2), dtype=np.int64)
        self.n = np.zeros(self.size, dtype=np.int64)
        self._next = 0

    def __len__(self) -> int:
        return len(self._slot)

    def clear(self) -> None:
        self._slot.clear()
        self._keys = [None] * self.size
        self._next = 0

    def lookup(self, keys: list, width: int) -> np.ndarray:
        """Row of each key, -1 where unknown (``width``: the waypoint slots the caller uses;
        another width than the rows held empties the cache)."""
        if self.way.shape[1] != width:
            self.way = np.zeros((self.size, width, 2), dtype=np.int64)
            self.clear()
        get = self._slot.get
        return np.fromiter((get(k, -1) for k in keys), dtype=np.int64, count=len(keys))

    def store(self, keys: list, way: np.ndarray, n: np.ndarray) -> None:
        """Keep the answers ``way`` (M, K, 2) / ``n`` (M,) of the distinct ``keys``."""
        m = min(len(keys), self.size)
        keys, way, n = keys[-m:], way[len(way) - m:], n[len(n) - m:]
        rows = (self._next + np.arange(m)) % self.size
        self._next = int((self._next + m) % self.size)
        slot, old = self._slot, self._keys
        for r, k in zip(rows.tolist(), keys):
            if old[r] is not None:
                slot.pop(old[r], None)
            old[r] = k
            slot[k] = r
        self.way[rows] = np.where(np.arange(way.shape[1])[None, :, None] < n[:, None, None], way, 0)
        self.n[rows] = n


class LinkTable:
    """Visible milestones of map cells: ``row_of[y * width + x]`` (-1: not known yet) indexes
    ``idx`` (S, k) / ``cost`` (S, k) / ``n`` (S,), the first ``n[s]`` entries valid."""

    def __init__(self, width: int, height: int, k: int):
        self.width, self.k = int(width), int(k)
        self.row_of = np.full(int(width) * int(height), -1, dtype=np.int64)
        self.clear()

    def clear(self) -> None:
        self.row_of[:] = -1
        self.idx = np.zeros((64, self.k), dtype=np.int64)
        self.cost = np.zeros((64, self.k))
        self.n = np.zeros(64, dtype=np.int64)
        self.rows = 0

    def cell_index(self, cells: np.ndarray) -> np.ndarray:
        return cells[:, 1] * self.width + cells[:, 0]

    def get(self, cell) -> tuple[np.ndarray, np.ndarray] | None:
        """(indices, costs) of one map cell, or None."""
        r = int(self.row_of[int(cell[1]) * self.width + int(cell[0])])
        if r < 0:
            return None
        return self.idx[r, : self.n[r]].copy(), self.cost[r, : self.n[r]].copy()

    def missing(self, cells: np.ndarray) -> np.ndarray:
        """The distinct cells of ``cells`` (M, 2) not in the table, in first-seen order."""
        ci = self.cell_index(cells)
        unknown = np.flatnonzero(self.row_of[ci] < 0)
        if not len(unknown):
            return cells[:0]
        _, first = np.unique(ci[unknown], return_index=True)
        return cells[unknown[np.sort(first)]]

    def add(self, cells: np.ndarray, idx: np.ndarray, cost: np.ndarray, n: np.ndarray) -> None:
        """Rows for ``cells`` (M, 2) (distinct, not in the table): links ``idx[j, :n[j]]``."""
        m = len(cells)
        if self.rows + m > len(self.n):
            grow = max(2 * len(self.n), self.rows + m)
            self.idx = np.concatenate([self.idx, np.zeros((grow - len(self.n), self.k), dtype=np.int64)])
            self.cost = np.concatenate([self.cost, np.zeros((grow - len(self.n), self.k))])
            self.n = np.concatenate([self.n, np.zeros(grow - len(self.n), dtype=np.int64)])
        rows = self.rows + np.arange(m)
        self.idx[rows, : idx.shape[1]], self.cost[rows, : cost.shape[1]], self.n[rows] = idx, cost, n
        self.row_of[self.cell_index(cells)] = rows
        self.rows += m

    def add_lists(self, cells: np.ndarray, links: list) -> None:
        """:meth:`add` from a list of (indices, costs) pairs."""
        n = np.array([len(i) for i, _ in links], dtype=np.int64)
        idx, cost = np.zeros((len(links), self.k), dtype=np.int64), np.zeros((len(links), self.k))
        for j, (i, c) in enumerate(links):
            idx[j, : len(i)], cost[j, : len(c)] = i, c
        self.add(cells, idx, cost, n)

    def rows_of(self, cells: np.ndarray) -> np.ndarray:
        return self.row_of[self.cell_index(cells)]


__all__ = ["LinkTable", "ResultCache", "request_keys"]
