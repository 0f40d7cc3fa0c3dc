"""Pure, vectorised point-mass kinematics in local ENU metres (any leading batch shape)."""

from __future__ import annotations

import numpy as np


def step_toward(pos: np.ndarray, target: np.ndarray, max_step: np.ndarray | float) -> np.ndarray:
    """Move ``pos (..., k)`` in a straight line toward ``target`` by at most ``max_step``."""
    pos = np.asarray(pos, float)
    delta = np.asarray(target, float) - pos
    dist = np.linalg.norm(delta, axis=-1, keepdims=True)
    step = np.asarray(max_step, float)[..., None] if np.ndim(max_step) else float(max_step)
    scale = np.where(dist > step, step / np.where(dist > 0, dist, 1.0), 1.0)
    return pos + delta * scale


def fly(pos_m: np.ndarray, target_m: np.ndarray, dt_s: float, v_h_m_s: float, v_z_m_s: float) -> np.ndarray:
    """One integration step of ``(..., 3)`` positions: horizontal and vertical rate limits."""
    pos_m = np.asarray(pos_m, float)
    out = np.empty_like(pos_m)
    out[..., :2] = step_toward(pos_m[..., :2], np.asarray(target_m, float)[..., :2], v_h_m_s * dt_s)
    out[..., 2:] = step_toward(pos_m[..., 2:], np.asarray(target_m, float)[..., 2:], v_z_m_s * dt_s)
    return out


def reached(pos_m: np.ndarray, target_m: np.ndarray, radius_m: float = 0.05) -> np.ndarray:
    """True where the 3-D distance to the target is within ``radius_m``."""
    return np.linalg.norm(np.asarray(target_m, float) - np.asarray(pos_m, float), axis=-1) <= radius_m


def heading_rad(vel_m_s: np.ndarray) -> np.ndarray:
    """Yaw in NED convention (0 = north, clockwise positive) of ENU velocities ``(..., 2)``."""
    v = np.asarray(vel_m_s, float)
    return np.arctan2(v[..., 0], v[..., 1])
