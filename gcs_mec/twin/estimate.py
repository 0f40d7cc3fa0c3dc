"""Leak-source estimate on the MEC: multilateration from (position, distance) readings."""

from __future__ import annotations

import numpy as np


def multilaterate(positions_m, distances_m, weights=None, iterations: int = 3):
    """Least-squares source position from ranges, vectorised over leading batch axes.

    ``positions_m`` (..., M, 2), ``distances_m`` (..., M); readings with NaN/inf distance or
    zero weight are ignored. Linearisation: subtract the weighted mean of the equations
    ||x - p_j||^2 = d_j^2 (the "subtract one equation" trick, symmetric in j), solve the
    2x2 weighted normal equations, then ``iterations`` Gauss-Newton steps on
    ||x - p_j|| - d_j. Returns ``(estimate_m (..., 2), rms_residual_m (...))``; NaN where
    fewer than 3 usable readings or they are (near) collinear.
    """
    p = np.asarray(positions_m, dtype=float)
    d = np.asarray(distances_m, dtype=float)
    w = np.ones(d.shape) if weights is None else np.broadcast_to(np.asarray(weights, dtype=float), d.shape)
    valid = np.isfinite(d) & np.all(np.isfinite(p), axis=-1) & (w > 0)
    w = np.where(valid, w, 0.0)
    p = np.where(valid[..., None], p, 0.0)
    d = np.where(valid, d, 0.0)
    n = valid.sum(axis=-1)
    wsum = np.maximum(w.sum(axis=-1), 1e-300)
    pbar = (w[..., None] * p).sum(axis=-2) / wsum[..., None]
    q = (p * p).sum(axis=-1) - d * d
    qbar = (w * q).sum(axis=-1) / wsum
    a = 2.0 * (p - pbar[..., None, :])  # (..., M, 2)
    rhs = q - qbar[..., None]
    ata = np.einsum("...m,...mi,...mj->...ij", w, a, a)
    atb = np.einsum("...m,...mi,...m->...i", w, a, rhs)
    scale = np.trace(ata, axis1=-2, axis2=-1)
    det = ata[..., 0, 0] * ata[..., 1, 1] - ata[..., 0, 1] * ata[..., 1, 0]
    ok = (n >= 3) & (det > 1e-9 * np.maximum(scale, 1e-300) ** 2)
    x = _solve2(ata, atb, ok)
    for _ in range(iterations):
        diff = x[..., None, :] - p
        rng_ = np.maximum(np.hypot(diff[..., 0], diff[..., 1]), 1e-9)
        r = rng_ - d
        jac = diff / rng_[..., None]
        jtj = np.einsum("...m,...mi,...mj->...ij", w, jac, jac)
        jtr = np.einsum("...m,...mi,...m->...i", w, jac, r)
        jdet = jtj[..., 0, 0] * jtj[..., 1, 1] - jtj[..., 0, 1] * jtj[..., 1, 0]
        step_ok = ok & (jdet > 1e-12)
        x = x - np.where(step_ok[..., None], _solve2(jtj, jtr, step_ok), 0.0)
    diff = x[..., None, :] - p
    r = np.hypot(diff[..., 0], diff[..., 1]) - d
    rms = np.sqrt((w * r * r).sum(axis=-1) / wsum)
    x = np.where(ok[..., None], x, np.nan)
    return x, np.where(ok, rms, np.nan)


def _solve2(m, b, ok):
    det = m[..., 0, 0] * m[..., 1, 1] - m[..., 0, 1] * m[..., 1, 0]
    det = np.where(ok, det, 1.0)
    x0 = (m[..., 1, 1] * b[..., 0] - m[..., 0, 1] * b[..., 1]) / det
    x1 = (m[..., 0, 0] * b[..., 1] - m[..., 1, 0] * b[..., 0]) / det
    return np.stack([x0, x1], axis=-1)
