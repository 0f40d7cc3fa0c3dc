import numpy as np
import pytest

from gcs_mec.twin import init_twin, select_gbest, twin_update


@pytest.mark.parametrize("tau", [0, 1, 3])
def test_twin_delay_picks_position_at_t_minus_tau(tau):
    tw = init_twin((), 2, tau_max=5)
    for t in range(8):
        pos = np.array([[t, 0], [0, 10 + t]])
        tw = twin_update(tw, np.array([True, True]), pos, np.array([100.0 - t, 50.0]), t, tau)
        if t >= tau:
            assert tw.pos[0].tolist() == [t - tau, 0]
            assert tw.pos[1].tolist() == [0, 10 + t - tau]
        else:
            assert tw.t_sync.tolist() == [-1, -1]


def test_per_agent_tau_and_failed_upload_keeps_previous_sync():
    tw = init_twin((), 2, tau_max=2)
    ok = [np.array([True, True]), np.array([True, False]), np.array([True, True])]
    for t in range(3):
        tw = twin_update(tw, ok[t], np.array([[t, t], [t, t]]), np.array([5.0, 5.0]), t, np.array([0, 1]))
    assert tw.pos[0].tolist() == [2, 2]
    assert tw.pos[1].tolist() == [0, 0]  # sample of t=1 was lost, keeps t=0


def test_best_so_far_kept_after_agent_stops_uploading():
    tw = init_twin((3,), 4)
    rng = np.random.default_rng(0)
    tw = twin_update(tw, np.ones((3, 4), bool), rng.integers(0, 50, (3, 4, 2)), np.array([9.0, 2.0, 7.0, 8.0]) * np.ones((3, 1)), 0)
    cell0 = tw.pos[:, 1].copy()
    tw = twin_update(tw, np.array([True, False, True, True]) * np.ones((3, 1), bool), rng.integers(0, 50, (3, 4, 2)),
                     np.array([6.0, 0.5, 3.0, 9.0]) * np.ones((3, 1)), 1)
    g, gd, has = select_gbest(tw)
    assert np.array_equal(g, cell0) and np.all(gd == 2.0) and has.all()
