import numpy as np
import pytest

from gcs_mec.twin import multilaterate


@pytest.mark.parametrize("m", [3, 5, 40])
def test_exact_on_noiseless_data(m):
    rng = np.random.default_rng(m)
    x = rng.uniform(0, 600, (7, 2))
    p = rng.uniform(0, 600, (7, m, 2))
    d = np.linalg.norm(p - x[:, None], axis=-1)
    est, res = multilaterate(p, d)
    assert np.allclose(est, x, atol=1e-6)
    assert np.all(res < 1e-6)


def test_noisy_refinement_close_and_nan_when_degenerate():
    rng = np.random.default_rng(0)
    x = np.array([338.5, 271.5])
    p = rng.uniform(200, 500, (100, 2))
    d = np.linalg.norm(p - x, axis=-1) + rng.uniform(-1, 1, 100)
    est, res = multilaterate(p, d)
    assert np.linalg.norm(est - x) < 1.0 and 0 < res < 1.0
    d2 = d.copy()
    d2[2:] = np.nan
    assert np.isnan(multilaterate(p, d2)[0]).all()  # < 3 readings
    line = np.stack([np.arange(5.0), np.arange(5.0)], -1)
    assert np.isnan(multilaterate(line, np.ones(5))[0]).all()  # collinear
