"""The compiled MEC round (gcs_mec.batch._mec_jit) equals the numpy reference mec_round."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gcs_mec.batch import _mec_jit
from gcs_mec.batch.modes import MODES, mec_round
from gcs_mec.twin import init_twin
from missions.draws import KeyedDraws
from uav_firmware_sim.brain import init_agents

pytestmark = pytest.mark.skipif(not _mec_jit.AVAILABLE, reason="numba not installed")


def _agents(rng, r, n):
    a = init_agents(rng.integers(-2, 14, size=(r, n, 2)))  # some off the 12 x 12 map: PER 1
    d = np.round(rng.uniform(1, 30, (r, n)))  # ties: the first least reading wins
    return dataclasses.replace(a, d=d, located=rng.random((r, n)) < 0.2, assist_pending=rng.random((r, n)) < 0.3)


def _per(rng):
    per = rng.random((12, 12)) * 0.9
    per[rng.random((12, 12)) < 0.2] = 0.0
    per[rng.random((12, 12)) < 0.1] = 1.0
    return per


@pytest.mark.parametrize("mode,tau,attempts,dl_attempts", [
    ("dt1", 0, 1, None), ("dt1", 3, 1, None), ("rw1", 1, 1, None), ("dt2", 0, 9, None), ("dt2", 2, 9, 1),
    ("rw2", 0, 5, None),
])
@pytest.mark.parametrize("keyed", [True, False])
def test_compiled_round_equals_reference(mode, tau, attempts, dl_attempts, keyed):
    rng = np.random.default_rng(attempts * 10 + tau)
    r, n = 9, 11
    per_ul, per_dl = _per(rng), _per(rng)
    tw_ref = tw_jit = init_twin((r,), n, 3)
    for t in range(8):
        a = _agents(rng, r, n)
        draws = (lambda: KeyedDraws(5, np.arange(r)[:, None], np.arange(n), t)) if keyed else \
            (lambda: np.random.default_rng(100 + t))
        tw_ref, ref = mec_round(MODES[mode], tw_ref, a, per_ul, per_dl, draws(), t, tau, attempts, dl_attempts, _jit_ok=False)
        tw_jit, got = mec_round(MODES[mode], tw_jit, a, per_ul, per_dl, draws(), t, tau, attempts, dl_attempts)
        for f in dataclasses.fields(ref):
            x, y = getattr(got, f.name), getattr(ref, f.name)
            assert x.shape == y.shape and x.dtype == y.dtype and np.array_equal(x, y), f.name
        for f in dataclasses.fields(tw_ref):
            x, y = getattr(tw_jit, f.name), getattr(tw_ref, f.name)
            assert x.shape == y.shape and x.dtype == y.dtype and np.array_equal(x, y), f.name
    assert tw_ref.has_best.any()


def test_compiled_round_rejects_bad_input():
    rng = np.random.default_rng(0)
    a = _agents(rng, 8, 10)
    with pytest.raises(ValueError, match="tau"):
        mec_round(MODES["dt1"], init_twin((8,), 10, 1), a, np.zeros((12, 12)), np.zeros((12, 12)), rng, 0, 2, 1)
    with pytest.raises(ValueError, match="per"):
        mec_round(MODES["dt1"], init_twin((8,), 10, 0), a, np.full((12, 12), 1.5), np.zeros((12, 12)), rng, 0, 0, 1)
