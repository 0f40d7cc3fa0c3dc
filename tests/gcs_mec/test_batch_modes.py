import numpy as np
import pytest

from gcs_mec.batch.modes import MODES, attempts_per_exchange, mec_round, p2p_round
from gcs_mec.twin import init_twin
from uav_firmware_sim.brain import init_agents


def _agents(r, n, located_share=0.0, seed=0):
    rng = np.random.default_rng(seed)
    a = init_agents(rng.integers(0, 10, size=(r, n, 2)))
    located = rng.random((r, n)) < located_share
    return a.__class__(**{**a.__dict__, "d": rng.uniform(1, 50, (r, n)), "located": located})


@pytest.mark.parametrize("mode", ["dt1", "rw1", "dt2", "rw2"])
@pytest.mark.parametrize("n", [2, 5, 12])
def test_mec_counting_at_per0(mode, n):
    a = _agents(3, n, located_share=0.3)
    per = np.zeros((10, 10))
    m = MODES[mode]
    att = attempts_per_exchange(m, n, "n-2")
    twin, res = mec_round(m, init_twin((3,), n), a, per, per, np.random.default_rng(1), 0, 0, att)
    uploading = (~a.located).sum(-1)
    assert res.ul_tx.tolist() == uploading.tolist()  # one attempt each, first one succeeds
    assert res.dl_tx.tolist() == uploading.tolist() and res.dl_ok.tolist() == uploading.tolist()
    assert np.array_equal(res.got_gbest, ~a.located)


@pytest.mark.parametrize("mode,n", [("dt1", 6), ("dt2", 6), ("dt2", 2), ("rw2", 9)])
def test_mec_counting_at_per1_counts_every_retry(mode, n):
    a = _agents(2, n)
    per = np.ones((10, 10))
    m = MODES[mode]
    att = attempts_per_exchange(m, n, "n-2")
    assert att == (max(n - 1, 1) if m.retries else 1)
    _, res = mec_round(m, init_twin((2,), n), a, per, per, np.random.default_rng(1), 0, 0, att)
    assert res.ul_tx.tolist() == [n * att] * 2
    assert res.dl_tx.tolist() == [0, 0]  # the MEC does not send to agents it did not hear
    assert not res.got_gbest.any()


@pytest.mark.parametrize("n", [2, 7, 20])
def test_p2p_counting_is_n_times_n_minus_1(n):
    a = _agents(4, n, located_share=0.5)
    per = np.zeros((10, 10))
    res = p2p_round(a, per, per, np.random.default_rng(0))
    assert res.ul_tx.tolist() == [n * (n - 1)] * 4 and res.dl_tx.tolist() == [n * (n - 1)] * 4
    assert res.dl_ok.tolist() == [n * (n - 1)] * 4
    # everyone heard everyone: every agent's gbest is the swarm's best reading
    best = a.pos[np.arange(4), np.argmin(a.d, -1)]
    assert np.array_equal(res.gbest, np.broadcast_to(best[:, None], res.gbest.shape))


def test_p2p_partial_delivery_uses_only_heard_peers():
    a = _agents(1, 3)
    a = a.__class__(**{**a.__dict__, "pos": np.array([[[0, 0], [5, 5], [9, 9]]]), "d": np.array([[30.0, 1.0, 20.0]])})
    per = np.zeros((10, 10))
    per[5, 5] = 1.0  # agent 1 (best reading) can neither send nor receive
    res = p2p_round(a, per, per, np.random.default_rng(0))
    assert res.gbest[0].tolist() == [[9, 9], [5, 5], [9, 9]]
    assert res.ul_ok.tolist() == [4] and res.dl_ok.tolist() == [2]
