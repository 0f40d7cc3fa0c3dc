"""Correlated shadowing field: unit variance, exponential correlation, seeded."""

from __future__ import annotations

import numpy as np
import pytest

from link_emulator.shadowing import correlated_field


def test_unit_variance_and_exponential_correlation():
    f = correlated_field((400, 400), 1.0, 10.0, np.random.default_rng(5))
    assert abs(f.mean()) < 0.15
    assert 0.85 < f.std() < 1.15
    for lag, expect in ((10, np.exp(-1.0)), (30, np.exp(-3.0))):
        rho = np.mean(f[:, :-lag] * f[:, lag:]) / f.var()
        assert rho == pytest.approx(expect, abs=0.08)


def test_seeded_and_resolution_aware():
    a = correlated_field((50, 60), 2.0, 10.0, np.random.default_rng(1))
    b = correlated_field((50, 60), 2.0, 10.0, np.random.default_rng(1))
    c = correlated_field((50, 60), 2.0, 10.0, np.random.default_rng(2))
    assert a.shape == (50, 60)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_bad_correlation_distance():
    with pytest.raises(ValueError, match="corr_m and resolution_m must be positive"):
        correlated_field((5, 5), 1.0, 0.0, np.random.default_rng(0))
