"""Obstacle-constrained random walk: a uniformly drawn valid straight move within v_max."""

from __future__ import annotations

import numpy as np

from missions.grid import OccupancyGrid

from .validation import trap


def random_walk(grid: OccupancyGrid, pos, v_max_cells: float, rng: np.random.Generator, candidates: int = 8):
    """One random-walk step per agent; returns cells (..., 2) (``pos`` when no sample is valid).

    Draws ``candidates`` points uniformly in the disc of radius v_max around each agent,
    rounds them to cells and takes the first one that is a valid straight move (not a
    Trap) and differs from the current cell.
    """
    p = np.asarray(pos, dtype=np.int64)
    u = rng.random(size=p.shape[:-1] + (candidates, 2))
    r = v_max_cells * np.sqrt(u[..., 0])
    phi = 2.0 * np.pi * u[..., 1]
    off = np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)
    cand = np.rint(p[..., None, :] + off).astype(np.int64)  # (..., K, 2)
    step = cand - p[..., None, :]
    short = np.hypot(step[..., 0], step[..., 1]) <= v_max_cells + 1e-9
    ok = short & np.any(step != 0, axis=-1) & ~trap(grid, p[..., None, :], cand)
    first = np.argmax(ok, axis=-1)
    pick = np.take_along_axis(cand, first[..., None, None], axis=-2)[..., 0, :]
    return np.where(np.any(ok, axis=-1)[..., None], pick, p)
