"""The incremental planner's fast paths equal what they replace (candidate pairs, components)."""

from __future__ import annotations

import numpy as np

from gcs_mec.incremental_planner import _new_pairs


def test_new_pairs_equal_filtered_triu_indices():
    for m in range(0, 50):
        for m0 in range(0, m + 2):
            ii, jj = np.triu_indices(m, 1)
            keep = jj >= m0
            a, b = _new_pairs(m, m0)
            np.testing.assert_array_equal(a, ii[keep])
            np.testing.assert_array_equal(b, jj[keep])


def test_components_partition_equals_scipy():
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from gcs_mec.incremental_planner import _components

    rng = np.random.default_rng(0)
    for _ in range(1000):
        n = int(rng.integers(1, 80))
        e = rng.integers(0, n, (int(rng.integers(0, 120)), 2))
        got = _components(n, e)
        want = connected_components(coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)), directed=False)[1]
        np.testing.assert_array_equal(got[:, None] == got[None, :], want[:, None] == want[None, :])
