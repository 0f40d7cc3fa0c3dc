"""transmit(): binomial statistics, retries, determinism; per_at() lookups."""

from __future__ import annotations

import numpy as np
import pytest

from link_emulator.delivery import per_at, transmit

N = 200_000


@pytest.mark.parametrize("per", [0.0, 0.05, 0.3, 0.7, 1.0])
@pytest.mark.parametrize("attempts", [1, 3])
def test_success_rate_within_binomial_bound(per, attempts):
    ok, tries = transmit(np.full(N, per), np.random.default_rng(11), attempts=attempts)
    p_ok = 1.0 - per**attempts
    bound = 5.0 * np.sqrt(max(p_ok * (1 - p_ok), 1e-12) / N) + 1e-12
    assert abs(ok.mean() - p_ok) <= bound
    assert ok.dtype == bool and tries.dtype == np.int64
    assert np.all((tries >= 1) & (tries <= attempts))
    assert np.all(tries[~ok] == attempts)


def test_tries_are_geometric_and_stop_at_first_success():
    per = 0.4
    ok, tries = transmit(np.full(N, per), np.random.default_rng(3), attempts=4)
    freq = np.bincount(tries[ok], minlength=5)[1:] / N
    expect = np.array([(1 - per) * per**k for k in range(4)])
    np.testing.assert_allclose(freq, expect, atol=5 * np.sqrt(0.25 / N))


def test_deterministic_for_a_seed_and_broadcast_attempts():
    per = np.linspace(0.0, 1.0, 50)
    att = np.arange(50) % 4
    a = transmit(per, np.random.default_rng(42), attempts=att)
    b = transmit(per, np.random.default_rng(42), attempts=att)
    c = transmit(per, np.random.default_rng(43), attempts=att)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])
    assert not a[0][att == 0].any() and np.all(a[1][att == 0] == 0)


def test_scalar_and_batch_shapes():
    ok, tries = transmit(0.5, np.random.default_rng(0))
    assert ok.shape == () and tries.shape == ()
    ok, tries = transmit(np.full((3, 7), 0.2), np.random.default_rng(0), attempts=2)
    assert ok.shape == (3, 7) == tries.shape


@pytest.mark.parametrize("per, attempts, match", [
    (np.array([0.2, 1.5]), 1, "per must be in"),
    (np.array([0.2, np.nan]), 1, "per must be in"),
    (0.2, -1, "attempts must be non-negative"),
    (0.2, 1.5, "attempts must be non-negative"),
])
def test_bad_input(per, attempts, match):
    with pytest.raises(ValueError, match=match):
        transmit(per, np.random.default_rng(0), attempts=attempts)


def test_per_at_indexes_x_col_y_row_and_off_map_is_one():
    pm = np.arange(12, dtype=float).reshape(3, 4) / 20.0  # pm[row, col]
    cells = np.array([[[0, 0], [3, 0]], [[1, 2], [4, 0]]])
    got = per_at(pm, cells)
    np.testing.assert_array_equal(got, [[pm[0, 0], pm[0, 3]], [pm[2, 1], 1.0]])
    assert float(per_at(pm, np.array([-1, 1]))) == 1.0
    with pytest.raises(ValueError, match="last axis of length 2"):
        per_at(pm, np.array([1, 2, 3]))
