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


class _Drawn:
    """A stand-in generator that hands out pre-drawn uniforms (the walk's fixed-shape draw)."""

    def __init__(self, u) -> None:
        self._u = u

    def random(self, size=None):
        return self._u


def independent_walk(grid: OccupancyGrid, pos, v_max_cells: float, u):
    """The paper's walk, from pre-drawn uniforms ``u`` (..., K, 2): every step is the first
    valid of K fresh uniform samples in the v_max disc, with no memory of the last step
    (the paper: "feasible neighboring positions sampled within a bounded movement region
    constrained by the maximum UAV velocity"). ``pos`` where no sample is valid."""
    return random_walk(grid, pos, v_max_cells, _Drawn(u), candidates=u.shape[-2])


def correlated_walk(grid: OccupancyGrid, pos, heading, v_max_cells: float, u, candidates: int | None = None):
    """Random walk with heading persistence, from pre-drawn uniforms ``u`` (..., K, 2).

    Keeps going a full v_max step along ``heading`` (unit vectors (..., 2); zero = none)
    while that straight move is valid; otherwise takes the first valid of the K uniform
    disc samples (as :func:`random_walk`) and adopts its direction. Returns
    ``(cells, heading)``; ``cells == pos`` where nothing is valid.
    """
    p = np.asarray(pos, dtype=np.int64)
    h = np.asarray(heading, dtype=float)
    step = np.rint(h * v_max_cells)
    long = np.hypot(step[..., 0], step[..., 1]) > v_max_cells + 1e-9
    step = np.where(long[..., None], np.trunc(h * v_max_cells), step).astype(np.int64)
    ahead = p + step
    keep = np.any(step != 0, axis=-1) & ~trap(grid, p, ahead)

    out = ahead.copy()
    redo = ~keep
    if redo.any():
        out[redo] = independent_walk(grid, p[redo], v_max_cells, u[redo])
    disp = (out - p).astype(float)
    n = np.hypot(disp[..., 0], disp[..., 1])
    new_h = np.where(n[..., None] > 0, disp / np.maximum(n, 1e-12)[..., None], 0.0)
    return out, new_h
