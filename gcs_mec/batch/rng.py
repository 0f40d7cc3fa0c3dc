"""Per-run random streams behind one Generator-like object (leading axis = runs).

``RunRngs(gens).random(size=(R, ...))`` stacks ``gens[r].random(size[1:])``, so every run
draws only from its own generator and results do not depend on how runs are batched.
"""

from __future__ import annotations

import numpy as np


def run_generator(seed: int, mode_index: int, n_agents: int, tau: int, run: int) -> np.random.Generator:
    """The run's Generator: SeedSequence(seed, spawn_key=(mode_index, n_agents, tau, run))."""
    ss = np.random.SeedSequence(int(seed), spawn_key=(int(mode_index), int(n_agents), int(tau), int(run)))
    return np.random.Generator(np.random.PCG64(ss))


class RunRngs:
    """Generator facade over a list of per-run generators (the only methods the core uses)."""

    def __init__(self, gens: list[np.random.Generator]):
        self.gens = list(gens)

    def __len__(self) -> int:
        return len(self.gens)

    def _shape(self, size) -> tuple:
        size = (size,) if np.isscalar(size) else tuple(size)
        if not size or size[0] != len(self.gens):
            raise ValueError(f"draw shape {size} does not start with the run axis ({len(self.gens)})")
        return size[1:]

    def random(self, size=None):
        rest = self._shape(size)
        return np.stack([g.random(rest) for g in self.gens]) if self.gens else np.zeros((0,) + rest)

    def uniform(self, low=0.0, high=1.0, size=None):
        return low + (high - low) * self.random(size)

    def subset(self, keep) -> "RunRngs":
        return RunRngs([g for g, k in zip(self.gens, keep) if k])
