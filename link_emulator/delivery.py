"""Packet delivery draws over the PER map, shared by the batch engine and the Zenoh emulator."""

from __future__ import annotations

import numpy as np


def per_at(per_map: np.ndarray, cells) -> np.ndarray:
    """PER at integer cells ``(..., 2)`` = (x=col, y=row); off-map cells give PER 1."""
    per_map = np.asarray(per_map)
    c = np.asarray(cells)
    if c.shape[-1:] != (2,):
        raise ValueError(f"cells must have a last axis of length 2 (x, y), got shape {c.shape}")
    c = c.astype(np.int64)
    h, w = per_map.shape
    x, y = c[..., 0], c[..., 1]
    inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    val = per_map[np.clip(y, 0, h - 1), np.clip(x, 0, w - 1)]
    return np.where(inside, val, 1.0)


def transmit(per, rng: np.random.Generator, attempts=1) -> tuple[np.ndarray, np.ndarray]:
    """Send one packet per sender with up to ``attempts`` tries (int or array, broadcast).

    Each try succeeds independently with probability ``1 - per``; tries stop at the first
    success. Returns ``(ok, tries)``: bool delivered and int64 tries used (= attempts on
    failure, 0 where attempts is 0). The number of tries is geometric, so one uniform
    draw per sender suffices: tries = ceil(log(u) / log(per)).
    """
    p = np.asarray(per, dtype=float)
    if np.any(~((p >= 0.0) & (p <= 1.0))):
        raise ValueError("per must be in [0, 1]")
    a = np.asarray(attempts)
    if not np.issubdtype(a.dtype, np.integer) or np.any(a < 0):
        raise ValueError(f"attempts must be non-negative integers, got {attempts!r}")
    p, a = np.broadcast_arrays(p, a.astype(np.int64))
    u = rng.random(p.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        # First success at try k with P = per^(k-1) (1 - per): k = floor(log u / log per) + 1.
        k = np.floor(np.log(u) / np.log(p)) + 1.0
    k = np.where(p <= 0.0, 1.0, np.where(p >= 1.0, np.inf, k))
    k = np.where(np.isnan(k), 1.0, k)
    ok = k <= a
    tries = np.where(ok, k, a).astype(np.int64)
    return ok, tries
