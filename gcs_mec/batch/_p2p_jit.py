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

from missions import _draws_jit

AVAILABLE = importlib.util.find_spec("numba") is not None
MIN_PAIRS = 256  # smaller rounds stay on numpy
_kernel = None
_keyed = None


def _run_pairs(r, thr_s, u_send, u_recv, recv_per, pos, d, gbest, gbest_d, has, out_p, out_d, ul_ok, dl_ok):
    """Run ``r``: ``u_send[i, j]`` is sender i's uniform for receiver j, ``u_recv[j, i]``
    receiver j's for sender i, ``thr_s`` the senders' thresholds. Branch-free pair loop
    (selects, no jumps on the random outcomes)."""
    n = d.shape[1]
    cnt_s = 0
    cnt_h = 0
    for j in range(n):
        pr = recv_per[r, j]
        thr_r = -1.0 if pr <= 0.0 else pr
        best_k = -1
        best_kd = np.inf
        for i in range(n):
            s_ok = (u_send[i, j] > thr_s[i]) & (i != j)
            h = s_ok & (u_recv[j, i] > thr_r)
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


def _thresholds(send_per, r, thr_s):
    for i in range(thr_s.shape[0]):
        ps = send_per[r, i]
        thr_s[i] = -1.0 if ps <= 0.0 else ps


def _p2p(send_per, recv_per, u_send, u_recv, pos, d, gbest, gbest_d, has, out_p, out_d, ul_ok, dl_ok):
    """Flat runs (R, N): ``u_send[r, i, j]`` is sender i's uniform for receiver j, ``u_recv[r, j, i]``
    receiver j's for sender i. Fills ``out_p`` (R, N, 2), ``out_d`` (R, N), ``ul_ok``/``dl_ok`` (R,)."""
    thr_s = np.empty(d.shape[1])
    for r in range(d.shape[0]):
        _thresholds(send_per, r, thr_s)
        _run_pairs(r, thr_s, u_send[r], u_recv[r], recv_per, pos, d, gbest, gbest_d, has, out_p, out_d, ul_ok, dl_ok)


def _p2p_keyed(c0_send, c0_recv, c1, agent, run, keys0, keys1, send_per, recv_per, pos, d, gbest, gbest_d, has,
               out_p, out_d, ul_ok, dl_ok):
    """:func:`_p2p` drawing each run's peer uniforms itself (``missions._draws_jit``: key
    (c0 purpose, c1 iteration, c2 agent, c3 run)) into two (N, N) buffers that stay in cache,
    instead of reading an (R, N, 2 N) array drawn before."""
    n = d.shape[1]
    thr_s = np.empty(n)
    u_send = np.empty((n, n))
    u_recv = np.empty((n, n))
    for r in range(d.shape[0]):
        for i in range(n):
            _draws_jit._key_uniforms(c0_send, c1, agent[r, i], run[r, i], keys0, keys1, n, u_send[i])
            _draws_jit._key_uniforms(c0_recv, c1, agent[r, i], run[r, i], keys0, keys1, n, u_recv[i])
        _thresholds(send_per, r, thr_s)
        _run_pairs(r, thr_s, u_send, u_recv, recv_per, pos, d, gbest, gbest_d, has, out_p, out_d, ul_ok, dl_ok)


def _load():
    global _kernel, _keyed, _run_pairs, _thresholds
    if _kernel is None:
        from numba import njit

        _draws_jit.load()
        _run_pairs, _thresholds = njit(cache=True)(_run_pairs), njit(cache=True)(_thresholds)
        _kernel = njit(cache=True)(_p2p)
        _keyed = njit(cache=True)(_p2p_keyed)


def _flat(x, b, m, tail, dtype):
    return np.broadcast_to(np.asarray(x, dtype=dtype), b + tail).reshape((m,) + tail)


def _outputs(m, n):
    return (np.empty((m, n, 2), dtype=np.int64), np.empty((m, n), dtype=float), np.empty(m, dtype=np.int64),
            np.empty(m, dtype=np.int64))


def _shaped(outs, b, n):
    out_p, out_d, ul_ok, dl_ok = outs
    return out_p.reshape(b + (n, 2)), out_d.reshape(b + (n,)), ul_ok.reshape(b), dl_ok.reshape(b)


def p2p_exchange_keyed(rng, send_per, recv_per, pos, d, gbest, gbest_d, has):
    """:func:`p2p_exchange` with the "peer_ul" / "peer_dl" uniforms of the keyed draws ``rng``
    (``missions.draws.KeyedDraws`` at attempt 0) drawn inside the kernel: the same numbers."""
    from missions.draws import PURPOSES, _counter, _round_keys

    _load()
    n = d.shape[-1]
    b = d.shape[:-1]
    m = int(np.prod(b, dtype=np.int64))
    f8, i8 = np.float64, np.int64
    u8 = np.uint64
    seed = int(rng.seed)
    keys = [np.asarray(k, dtype=u8) for k in _round_keys(seed & 0xFFFFFFFF, seed >> 32)]
    agent = np.ascontiguousarray(_counter(np.broadcast_to(rng.agent, b + (n,))).reshape(m, n))
    run = np.ascontiguousarray(_counter(np.broadcast_to(rng.run, b + (n,))).reshape(m, n))
    outs = _outputs(m, n)
    _keyed(u8(PURPOSES["peer_ul"] << 24), u8(PURPOSES["peer_dl"] << 24), u8(int(_counter(rng.iteration))), agent, run,
           *keys, _flat(send_per, b, m, (n,), f8), _flat(recv_per, b, m, (n,), f8), _flat(pos, b, m, (n, 2), i8),
           _flat(d, b, m, (n,), f8), _flat(gbest, b, m, (n, 2), i8), _flat(gbest_d, b, m, (n,), f8),
           _flat(has, b, m, (n,), np.bool_), *outs)
    return _shaped(outs, b, n)


def p2p_exchange(send_per, recv_per, u_send, u_recv, pos, d, gbest, gbest_d, has):
    """The compiled pass for batch shape B (any leading axes before the agent axis N):
    ``(gbest (B, N, 2) int64, gbest_d (B, N), ul_ok (B,), dl_ok (B,))``; ``u_send`` is sender
    i's uniforms ``[..., i, j]``, ``u_recv`` receiver j's ``[..., j, i]`` (both (B, N, N))."""
    _load()
    n = d.shape[-1]
    b = d.shape[:-1]
    m = int(np.prod(b, dtype=np.int64))
    f8, i8 = np.float64, np.int64
    outs = _outputs(m, n)
    _kernel(_flat(send_per, b, m, (n,), f8), _flat(recv_per, b, m, (n,), f8), _flat(u_send, b, m, (n, n), f8),
            _flat(u_recv, b, m, (n, n), f8), _flat(pos, b, m, (n, 2), i8), _flat(d, b, m, (n,), f8),
            _flat(gbest, b, m, (n, 2), i8), _flat(gbest_d, b, m, (n,), f8), _flat(has, b, m, (n,), np.bool_), *outs)
    return _shaped(outs, b, n)
