"""Compiled MEC round: uplink, twin update, gbest selection and downlink in one pass.

:func:`gcs_mec.batch.modes.mec_round` (numpy) is the reference: it composes
``link_emulator.delivery.transmit`` (twice), ``gcs_mec.twin.twin_update`` and
``select_gbest`` in some sixty array operations per round, whose per-call overhead is the
wall at the batch engine's sizes (tens to thousands of agents). This kernel makes, per run
and agent, the same decisions with the same floating-point operations: a single try
succeeds iff u > PER (always at PER <= 0); with retries the first successful try is
``floor(log u / log PER) + 1`` from the logarithms numpy computed (passed in, so the bits
are numpy's), +inf at PER >= 1, 1 at PER <= 0 or NaN; the twin stores the successful
uploads in its ring and synchronises the sample stamped t - tau; the new gbest is the first
least synchronised reading when it beats the best-so-far (numpy's argmin order, NaN first).
Results are equal (tests/gcs_mec/test_batch_mec_jit.py).

numba is imported and the kernel loaded (numba's on-disk cache, or compiled) on the first
call only; ``mec_round`` sends only batches of at least ``MIN_AGENTS`` agents here.
"""

from __future__ import annotations

import importlib.util
import math

import numpy as np

from link_emulator.delivery import per_at

AVAILABLE = importlib.util.find_spec("numba") is not None
MIN_AGENTS = 64  # smaller rounds stay on numpy
_kernel = None


def _try(p, u, lu, lp, a):
    """(delivered, tries) of one exchange with ``a`` allowed tries (``transmit_u`` per element)."""
    if a <= 0:
        return False, 0
    if a == 1:
        return u > (-1.0 if p <= 0.0 else p), 1
    k = math.floor(lu / lp) + 1.0
    if p <= 0.0:
        k = 1.0
    elif p >= 1.0:
        k = math.inf
    if math.isnan(k):
        k = 1.0
    if k <= a:
        return True, int(k)
    return False, a


def _per_at(per_map, x, y):
    """``link_emulator.delivery.per_at`` for one cell: the map's PER, 1 off the map."""
    h, w = per_map.shape
    if 0 <= x < w and 0 <= y < h:
        return per_map[y, x]
    return 1.0


def _round(located, assist, pos, d, map_ul, u_ul, lu_ul, lp_ul, map_dl, u_dl, lu_dl, lp_dl, att, dl_att, obstacle,
           t, slot, want, s, ring_pos, ring_d, ring_t, tw_pos, tw_d, tw_t, best_cell, best_d, has_best,
           got, assist_rx, counts):
    """Flat runs (R, N). The ring arrays and the twin's per-run best are updated in place (the
    caller passes copies); ``tw_*`` are the new synchronised states; ``counts`` (R, 4) gets
    ul_tx, dl_tx, ul_ok, dl_ok. Returns False (and stops) at a PER outside [0, 1]."""
    nr, n = d.shape
    ul_ok = np.empty(n, dtype=np.bool_)
    p_ul = np.empty(n)
    p_dl = np.empty(n)
    for r in range(nr):
        for i in range(n):
            p_ul[i] = _per_at(map_ul, pos[r, i, 0], pos[r, i, 1])
            p_dl[i] = _per_at(map_dl, pos[r, i, 0], pos[r, i, 1])
            if not (0.0 <= p_ul[i] <= 1.0 and 0.0 <= p_dl[i] <= 1.0):
                return False
        ul_tx = 0
        n_ul = 0
        for i in range(n):
            ok, tries = _try(p_ul[i], u_ul[r, i], lu_ul[r, i], lp_ul[r, i], 0 if located[r, i] else att)
            ul_ok[i] = ok
            ul_tx += tries
            n_ul += ok
            if ok:
                ring_pos[r, i, slot, 0], ring_pos[r, i, slot, 1] = pos[r, i, 0], pos[r, i, 1]
                ring_d[r, i, slot] = d[r, i]
                ring_t[r, i, slot] = t
        k, kd = 0, math.inf
        for i in range(n):
            fresh = ring_t[r, i, s] == want and want >= 0
            gd = ring_d[r, i, s]
            if fresh:
                tw_pos[r, i, 0], tw_pos[r, i, 1] = ring_pos[r, i, s, 0], ring_pos[r, i, s, 1]
                tw_d[r, i] = gd
                tw_t[r, i] = want
            cd = gd if fresh else math.inf
            if i == 0:
                kd = cd
            elif not math.isnan(kd) and (cd < kd or math.isnan(cd)):
                k, kd = i, cd
        if kd < best_d[r]:
            best_cell[r, 0], best_cell[r, 1] = ring_pos[r, k, s, 0], ring_pos[r, k, s, 1]
            best_d[r] = kd
            has_best[r] = True
        dl_tx = 0
        n_dl = 0
        for i in range(n):
            ok, tries = _try(p_dl[i], u_dl[r, i], lu_dl[r, i], lp_dl[r, i],
                             dl_att if ul_ok[i] and has_best[r] else 0)
            got[r, i] = ok
            assist_rx[r, i] = obstacle and assist[r, i] and ul_ok[i] and ok
            dl_tx += tries
            n_dl += ok
        counts[r, 0], counts[r, 1], counts[r, 2], counts[r, 3] = ul_tx, dl_tx, n_ul, n_dl
    return True


def _load():
    global _kernel, _try, _per_at
    if _kernel is None:
        from numba import njit

        # error_model="numpy": x / 0 gives inf or NaN as in numpy (log PER = 0 at PER 1), no exception
        _try = njit(cache=True, inline="always", error_model="numpy")(_try)
        _per_at = njit(cache=True, inline="always")(_per_at)
        _kernel = njit(cache=True, error_model="numpy")(_round)
    return _kernel


def _logs(per_map, pos, u, attempts: int):
    """numpy's log u and log PER for the geometric tries (unused, zeros, at one attempt)."""
    if attempts <= 1:
        z = np.zeros(u.shape)
        return z, z
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.log(u), np.log(per_at(per_map, pos))


def mec_exchange(twin, agents, per_ul, u_ul, per_dl, u_dl, t: int, tau: int, attempts: int, dl_attempts: int,
                 obstacle_twin: bool):
    """One MEC round for agents of batch shape (R, N) with scalar ``tau``: ``(twin, got_gbest,
    assist_rx, counts (R, 4) = ul_tx, dl_tx, ul_ok, dl_ok)``; ``per_*`` are the PER maps
    (``link_emulator.delivery.per_at`` is looked up inside), ``u_*`` the round's uniforms
    (one per agent and direction). ValueError at a PER outside [0, 1], as ``transmit``."""
    r, n = agents.d.shape
    h = twin.ring_t.shape[-1]
    want = int(t) - int(tau)
    i8, f8 = np.int64, np.float64
    new = {k: np.array(getattr(twin, k), dtype=dt, order="C") for k, dt in (
        ("ring_pos", i8), ("ring_d", f8), ("ring_t", i8), ("pos", i8), ("d", f8), ("t_sync", i8),
        ("best_cell", i8), ("best_d", f8), ("has_best", np.bool_))}
    got = np.empty((r, n), dtype=bool)
    assist_rx = np.empty((r, n), dtype=bool)
    counts = np.empty((r, 4), dtype=np.int64)

    def c(x, dtype=f8):
        return np.ascontiguousarray(x, dtype=dtype)

    ok = _load()(c(agents.located, bool), c(agents.assist_pending, bool), c(agents.pos, i8), c(agents.d),
                 c(per_ul), c(u_ul), *map(c, _logs(per_ul, agents.pos, u_ul, attempts)), c(per_dl), c(u_dl),
                 *map(c, _logs(per_dl, agents.pos, u_dl, dl_attempts)), int(attempts), int(dl_attempts), bool(obstacle_twin),
            int(t), int(t) % h, want, want % h, new["ring_pos"], new["ring_d"], new["ring_t"], new["pos"], new["d"],
                 new["t_sync"], new["best_cell"], new["best_d"], new["has_best"], got, assist_rx, counts)
    if not ok:
        raise ValueError("per must be in [0, 1]")
    return type(twin)(**new), got, assist_rx, counts
