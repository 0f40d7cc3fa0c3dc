"""The PSO velocity update of the paper (with perturbation and speed limit) and the move candidate.

v' = w v + c1 r1 (pbest - p) + c2 r2 (gbest - p) + xi,  ||v'|| <= v_max,  p' = round(p + v').
r1, r2 are drawn per axis (one draw per agent and dimension, the standard PSO form) from
U[r_low, r_high]; xi ~ U[-b, b]^2. All in cell units.
"""

from __future__ import annotations

import numpy as np


def clip_speed(vel: np.ndarray, v_max_cells: float) -> np.ndarray:
    """Scale velocities (..., 2) down to norm <= v_max_cells (direction kept)."""
    v = np.asarray(vel, dtype=float)
    n = np.hypot(v[..., 0], v[..., 1])
    scale = np.where(n > v_max_cells, v_max_cells / np.maximum(n, 1e-12), 1.0)
    return v * scale[..., None]


def pso_velocity(pos, vel, pbest, gbest, params, rng: np.random.Generator) -> np.ndarray:
    """New velocity (..., 2) in cells/iteration; ``params`` is a :class:`BrainParams`."""
    p = np.asarray(pos, dtype=float)
    shape = p.shape
    u = rng.random(size=shape[:-1] + (6,))
    r1 = params.r_low + (params.r_high - params.r_low) * u[..., 0:2]
    r2 = params.r_low + (params.r_high - params.r_low) * u[..., 2:4]
    xi = params.perturbation_cells * (2.0 * u[..., 4:6] - 1.0)
    v = (
        params.w * np.asarray(vel, dtype=float)
        + params.c1 * r1 * (np.asarray(pbest, dtype=float) - p)
        + params.c2 * r2 * (np.asarray(gbest, dtype=float) - p)
        + xi
    )
    return clip_speed(v, params.v_max_cells)


def candidate(pos, vel, v_max_cells: float | None = None) -> np.ndarray:
    """Next waypoint on the grid: p + round(v), int64 cells (..., 2).

    With ``v_max_cells`` the rounded step is truncated toward zero where rounding would
    make it longer than v_max (so grid moves also satisfy ||p' - p|| <= v_max).
    """
    v = np.asarray(vel, dtype=float)
    step = np.rint(v)
    if v_max_cells is not None:
        long = np.hypot(step[..., 0], step[..., 1]) > v_max_cells + 1e-9
        step = np.where(long[..., None], np.trunc(v), step)
    return np.asarray(pos, dtype=np.int64) + step.astype(np.int64)
