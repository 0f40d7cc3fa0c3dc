"""The compiled p2p round (gcs_mec.batch._p2p_jit) equals the numpy reference p2p_round."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_mec.batch import _p2p_jit
from gcs_mec.batch.modes import p2p_round
from missions.draws import KeyedDraws
from uav_firmware_sim.brain import init_agents

pytestmark = pytest.mark.skipif(not _p2p_jit.AVAILABLE, reason="numba not installed")


def _agents(r, n, seed):
    rng = np.random.default_rng(seed)
    a = init_agents(rng.integers(0, 12, size=(r, n, 2)))
    d = rng.uniform(1, 50, (r, n))
    d[:, ::3] = np.round(d[:, ::3])  # ties between readings: the lower sender index wins
    d[:, 1::5] = d[:, :1]
    has = rng.random((r, n)) < 0.6
    return a.__class__(**{**a.__dict__, "d": d, "has_gbest": has, "gbest": rng.integers(0, 12, size=(r, n, 2)),
                          "gbest_d": np.where(rng.random((r, n)) < 0.2, d, rng.uniform(1, 50, (r, n)))})


def _per(seed):
    rng = np.random.default_rng(seed)
    per = rng.random((12, 12))
    per[rng.random((12, 12)) < 0.2] = 0.0
    per[rng.random((12, 12)) < 0.1] = 1.0
    return per


@pytest.mark.parametrize("r,n,seed", [(3, 17, 0), (40, 10, 1), (5, 60, 2), (1, 2, 3)])
def test_compiled_round_equals_reference(r, n, seed):
    a = _agents(r, n, seed)
    per_ul, per_dl = _per(seed), _per(seed + 100)
    for rng in (lambda: np.random.default_rng(seed), lambda: KeyedDraws(7, np.arange(r)[:, None], np.arange(n), 3)):
        ref = p2p_round(a, per_ul, per_dl, rng(), _jit_ok=False)
        got = p2p_round(a, per_ul, per_dl, rng())
        for f in ("got_gbest", "gbest", "gbest_d", "assist_rx", "ul_tx", "dl_tx", "ul_ok", "dl_ok"):
            np.testing.assert_array_equal(getattr(got, f), getattr(ref, f), err_msg=f)
    # the compiled pass itself, also below the size threshold
    u_s, u_r = np.random.default_rng(seed).random((2, r, n, n))
    sp, rp = np.random.default_rng(seed + 1).random((2, r, n))
    bp, bd, ul, dl = _p2p_jit.p2p_exchange(sp, rp, u_s, u_r, a.pos, a.d, a.gbest, a.gbest_d, a.has_gbest)
    off = ~np.eye(n, dtype=bool)
    s_ok = (np.swapaxes(u_s, -1, -2) > sp[:, None, :]) & off
    heard = s_ok & (u_r > rp[:, :, None])
    assert ul.tolist() == s_ok.sum((-1, -2)).tolist() and dl.tolist() == heard.sum((-1, -2)).tolist()
    assert bp.shape == (r, n, 2) and bp.dtype == np.int64 and bd.shape == (r, n)


def test_round_drawing_inside_equals_prefetched_draws():
    """The engine's p2p path (peer uniforms drawn inside the kernel) against the pre-drawn
    uniforms of one prefetch pass (the path before): same round."""
    r, n = 6, 23
    a = _agents(r, n, 9)
    per_ul, per_dl = _per(9), _per(10)
    rr = KeyedDraws(2**40 + 11, np.arange(r)[:, None] * 7, np.arange(n), 41)
    inside = p2p_round(a, per_ul, per_dl, rr)
    pre = p2p_round(a, per_ul, per_dl, rr.prefetch({"sensor": 1, "peer_ul": n, "peer_dl": n}))
    for f in ("gbest", "gbest_d", "ul_ok", "dl_ok"):
        np.testing.assert_array_equal(getattr(inside, f), getattr(pre, f), err_msg=f)
