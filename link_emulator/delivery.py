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


def _check_per(p: np.ndarray) -> None:
    if not (p.size == 0 or (float(p.min()) >= 0.0 and float(p.max()) <= 1.0)):
        raise ValueError("per must be in [0, 1]")


def single_attempt_ok(per, u) -> np.ndarray:
    """Delivery of one try from its uniform ``u`` in [0, 1): success iff u > per (always at PER 0).

    The same decision as the geometric draw of :func:`transmit_u` with one attempt
    (k = floor(log u / log per) + 1 <= 1 <=> u > per), without the logarithms.
    ``per`` and ``u`` broadcast against each other.
    """
    p = np.asarray(per, dtype=float)
    # PER <= 0 always delivers (even for u == 0): compare with -1 there, one pass over u
    return u > np.where(p <= 0.0, -1.0, p)


def first_success_try(per, u) -> np.ndarray:
    """The try (1, 2, ..., inf) at which an exchange with per-try PER ``per`` first succeeds,
    from one uniform ``u`` in (0, 1): P(k) = per^(k-1) (1 - per), k = floor(log u / log per) + 1.
    ``k == 1`` iff ``u > per`` (:func:`single_attempt_ok`)."""
    p = np.asarray(per, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.floor(np.log(u) / np.log(p)) + 1.0
    k = np.where(p <= 0.0, 1.0, np.where(p >= 1.0, np.inf, k))
    return np.where(np.isnan(k), 1.0, k)


def attempt_delivered(per: float, u: float, attempt: int) -> bool:
    """Fate of try ``attempt`` (0-based) of an exchange whose uniform is ``u``: delivered iff it
    is the first successful try. The link emulator decides each datagram of a keyed exchange
    this way, so its datagrams reproduce :func:`transmit` of the batch engine exactly."""
    if attempt == 0:
        return bool(single_attempt_ok(per, u))
    return bool(first_success_try(per, u) == attempt + 1)


def transmit_u(per, u, attempts=1) -> tuple[np.ndarray, np.ndarray]:
    """:func:`transmit` from pre-drawn uniforms ``u`` (one per sender, shape of the broadcast
    of ``per`` and ``attempts``)."""
    p = np.asarray(per, dtype=float)
    _check_per(p)
    a = np.asarray(attempts)
    if not np.issubdtype(a.dtype, np.integer) or (a.size and int(a.min()) < 0):
        raise ValueError(f"attempts must be non-negative integers, got {attempts!r}")
    a = a.astype(np.int64, copy=False)
    if a.size == 0 or int(a.max()) <= 1:  # one try (or none): no geometric draw needed
        ok = single_attempt_ok(p, u) & (a >= 1)
        tries = np.broadcast_to(a, ok.shape).copy()
        return ok, tries
    p, a = np.broadcast_arrays(p, a)
    k = first_success_try(p, u)
    ok = k <= a
    tries = np.where(ok, k, a).astype(np.int64)
    return ok, tries


def transmit(per, rng: np.random.Generator, attempts=1) -> tuple[np.ndarray, np.ndarray]:
    """Send one packet per sender with up to ``attempts`` tries (int or array, broadcast).

    Each try succeeds independently with probability ``1 - per``; tries stop at the first
    success. Returns ``(ok, tries)``: bool delivered and int64 tries used (= attempts on
    failure, 0 where attempts is 0). The number of tries is geometric, so one uniform
    draw per sender suffices: tries = ceil(log(u) / log(per)); with a single attempt the
    test is simply u > per.
    """
    p = np.asarray(per, dtype=float)
    a = np.asarray(attempts)
    shape = np.broadcast_shapes(p.shape, a.shape)
    return transmit_u(p, rng.random(shape), a)
