"""Compiled p2p round: both peer legs and the p2p gbest rule in one pass over the pairs.

:func:`gcs_mec.batch.modes.p2p_round` (numpy) is the reference. It materialises, per round,
the (R, N, N) delivery masks of both legs (``link_emulator.delivery.single_attempt_ok``:
a try succeeds iff u > PER, always at PER <= 0), their conjunction ``heard`` and the rank
arrays of ``brain.modes.peer_gbest``: O(R N^2) temporaries and a dozen passes. This kernel
walks the ordered pairs (receiver j, sender i != j) once and keeps, per receiver, only the
best sender heard (least reading, ties to the lower index: the order of peer_gbest's stable
argsort), then applies peer_gbest's merge (own reading strictly better than memory, then
the peer strictly better). Same comparisons on the same numbers: results are equal
(tests/gcs_mec/test_batch_p2p_jit.py).

numba is imported and the kernel loaded (numba's on-disk cache, or compiled) on the first
call only; ``p2p_round`` sends only batches of at least ``MIN_PAIRS`` pairs here.
"""

from __future__ import annotations

import importlib.util

import numpy as np

AVAILABLE = importlib.util.find_spec("numba") is not None
MIN_PAIRS = 256  # smaller rounds stay on numpy
_kernel = None


def _p2p(send_per, recv_per, u_send, u_recv, pos, d, gbest, gbest_d, has, out_p, out_d, ul_ok, dl_ok):
    """Flat runs (R, N): ``u_send[r, i, j]`` is sender i's uniform for receiver j, ``u_recv[r, j, i]``
    receiver j's for sender i. Fills ``out_p`` (R, N, 2), ``out_d`` (R, N), ``ul_ok``/``dl_ok`` (R,).
    The pair loop is branch-free (selects, no jumps on the random outcomes)."""
    nr, n = d.shape
    thr_s = np.empty(n)
    for r in range(nr):
        for i in range(n):
            ps = send_per[r, i]
            thr_s[i] = -1.0 if ps <= 0.0 else ps
        cnt_s = 0
        cnt_h = 0
        for j in range(n):
            pr = recv_per[r, j]
            thr_r = -1.0 if pr <= 0.0 else pr
            best_k = -1
            best_kd = np.inf
            for i in range(n):
                s_ok = (u_send[r, i, j] > thr_s[i]) & (i != j)
                h = s_ok & (u_recv[r, j, i] > thr_r)
                di = d[r, i]
                better = h & (di < best_kd)
                cnt_s += s_ok
                cnt_h += h
                best_kd = di if better else best_kd
                best_k = i if better else best_k
            bd = gbest_d[r, j] if has[r, j] else np.inf
            bx, by = gbest[r, j, 0], gbest[r, j, 1]
            if d[r, j] < bd:
                bd = d[r, j]
                bx, by = pos[r, j, 0], pos[r, j, 1]
            if best_k >= 0 and best_kd < bd:
                bd = best_kd
                bx, by = pos[r, best_k, 0], pos[r, best_k, 1]
            out_p[r, j, 0], out_p[r, j, 1] = bx, by
            out_d[r, j] = bd
        ul_ok[r] = cnt_s
        dl_ok[r] = cnt_h


def p2p_exchange(send_per, recv_per, u_send, u_recv, pos, d, gbest, gbest_d, has):
    """The compiled pass for batch shape B (any leading axes before the agent axis N):
    ``(gbest (B, N, 2) int64, gbest_d (B, N), ul_ok (B,), dl_ok (B,))``; ``u_send`` is sender
    i's uniforms ``[..., i, j]``, ``u_recv`` receiver j's ``[..., j, i]`` (both (B, N, N))."""
    global _kernel
    if _kernel is None:
        from numba import njit

        _kernel = njit(cache=True)(_p2p)
    n = d.shape[-1]
    b = d.shape[:-1]
    m = int(np.prod(b, dtype=np.int64))

    def flat(x, tail, dtype):
        return np.broadcast_to(np.asarray(x, dtype=dtype), b + tail).reshape((m,) + tail)

    out_p = np.empty((m, n, 2), dtype=np.int64)
    out_d = np.empty((m, n), dtype=float)
    ul_ok = np.empty(m, dtype=np.int64)
    dl_ok = np.empty(m, dtype=np.int64)
    f8, i8 = np.float64, np.int64
    _kernel(flat(send_per, (n,), f8), flat(recv_per, (n,), f8), flat(u_send, (n, n), f8), flat(u_recv, (n, n), f8),
            flat(pos, (n, 2), i8), flat(d, (n,), f8), flat(gbest, (n, 2), i8), flat(gbest_d, (n,), f8),
            flat(has, (n,), np.bool_), out_p, out_d, ul_ok, dl_ok)
    return out_p.reshape(b + (n, 2)), out_d.reshape(b + (n,)), ul_ok.reshape(b), dl_ok.reshape(b)
