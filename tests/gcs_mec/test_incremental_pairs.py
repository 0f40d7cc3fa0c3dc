"""The incremental planner's candidate pairs equal the filtered triu_indices they replace."""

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
