"""Per-run random streams behind one Generator-like object (leading axis = runs).

``RunRngs(gens).random(size=(R, ...))`` returns, for every run r, the next
``prod(size[1:])`` doubles of ``gens[r]``, so every run draws only from its own generator
and results do not depend on how runs are batched.

Speed: a Generator's double stream does not depend on how it is chunked
(``g.random(a + b)`` == ``concat(g.random(a), g.random(b))``), so the facade pre-draws a
block of doubles per run (one call per run and block, not one per run and draw) and hands
out consecutive slices. Every run consumes the same number of doubles per call (the core's
draws have fixed shapes), so one cursor serves all runs. The values a run receives are
exactly those of drawing each request directly from its generator. Draw from ``gens``
directly only before the first facade draw (the engine's spawn does).
"""

from __future__ import annotations

import numpy as np

_BLOCK_DOUBLES = 1 << 20  # at most this many pre-drawn doubles per refill over all runs (8 MB)
_BLOCK_REQUESTS = 64  # a refill holds about this many requests of the size that triggered it
_MIN_PER_RUN = 256


def run_generator(seed: int, mode_index: int, n_agents: int, tau: int, run: int) -> np.random.Generator:
    """The run's Generator: SeedSequence(seed, spawn_key=(mode_index, n_agents, tau, run))."""
    ss = np.random.SeedSequence(int(seed), spawn_key=(int(mode_index), int(n_agents), int(tau), int(run)))
    return np.random.Generator(np.random.PCG64(ss))


class RunRngs:
    """Generator facade over a list of per-run generators (the only methods the core uses)."""

    def __init__(self, gens: list[np.random.Generator], _buf: np.ndarray | None = None, _cur: int = 0):
        self.gens = list(gens)
        self._buf = np.zeros((len(self.gens), 0)) if _buf is None else _buf  # (R, M) pre-drawn doubles
        self._cur = _cur  # next unused column of _buf

    def __len__(self) -> int:
        return len(self.gens)

    def _shape(self, size) -> tuple:
        size = (size,) if np.isscalar(size) else tuple(size)
        if not size or size[0] != len(self.gens):
            raise ValueError(f"draw shape {size} does not start with the run axis ({len(self.gens)})")
        return size[1:]

    def _refill(self, need: int) -> None:
        r = len(self.gens)
        left = self._buf[:, self._cur :]
        block = max(need, _MIN_PER_RUN, min(_BLOCK_REQUESTS * need, _BLOCK_DOUBLES // max(r, 1)))
        buf = np.empty((r, left.shape[1] + block))
        buf[:, : left.shape[1]] = left
        for i, g in enumerate(self.gens):
            g.random(out=buf[i, left.shape[1] :])
        buf.flags.writeable = False  # handed out as views: nobody may write into them
        self._buf, self._cur = buf, 0

    def random(self, size=None):
        rest = self._shape(size)
        k = int(np.prod(rest, dtype=np.int64))
        if not self.gens:
            return np.zeros((0,) + rest)
        if self._cur + k > self._buf.shape[1]:
            self._refill(k)
        out = self._buf[:, self._cur : self._cur + k].reshape((len(self.gens),) + rest)
        self._cur += k
        return out

    def uniform(self, low=0.0, high=1.0, size=None):
        return low + (high - low) * self.random(size)

    def subset(self, keep) -> "RunRngs":
        keep = np.asarray(keep, dtype=bool)
        return RunRngs([g for g, k in zip(self.gens, keep) if k], self._buf[keep, self._cur :], 0)
