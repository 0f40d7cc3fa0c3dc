"""Counter-based draws (missions.draws): Philox4x32-10 known answers, key layout, spawn."""

from __future__ import annotations

import numpy as np
import pytest

from missions import builtin_mission, load_mission
from missions.draws import (_philox_scalar, KeyedDraws, philox4x32, purpose_id, spawn_agents, uniform_at, uniforms,
                            uniforms_at, uniforms_many)

# Random123's kat_vectors (counter[4], key[2] -> output[4])
KAT = [
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((0xFFFFFFFF,) * 4, (0xFFFFFFFF, 0xFFFFFFFF), (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    ((0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344), (0xA4093822, 0x299F31D0),
     (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1)),
]


@pytest.mark.parametrize("ctr, key, out", KAT)
def test_philox_known_answers(ctr, key, out):
    assert tuple(int(w) for w in philox4x32(*ctr, *key)) == out
    assert _philox_scalar(*ctr, *key) == out  # the emulator's per-datagram path


def test_one_key_one_number_whatever_the_batch():
    runs, agents = np.arange(5)[:, None], np.arange(7)
    u = uniforms(3, runs, agents, 11, "pso", 0, 6)
    assert u.shape == (5, 7, 6) and 0.0 < u.min() and u.max() < 1.0
    assert np.array_equal(u[2, 4], uniforms(3, 2, 4, 11, "pso", 0, 6))  # one vehicle draws the same
    assert uniform_at(3, 2, 4, 11, "pso", 0, 5) == u[2, 4, 5]
    many = uniforms_many(3, runs, agents, 11, {"sensor": 1, "pso": 6, "walk": 16})
    assert np.array_equal(many["pso"], u)
    assert np.array_equal(many["walk"], uniforms(3, runs, agents, 11, "walk", 0, 16))
    for other in (uniforms(4, runs, agents, 11, "pso", 0, 6), uniforms(3, runs, agents, 12, "pso", 0, 6),
                  uniforms(3, runs, agents, 11, "walk", 0, 6), uniforms(3, runs, agents, 11, "pso", 1, 6)):
        assert not np.any(other == u)  # seed, iteration, purpose and attempt all change the numbers


def test_keyed_draws_facade_and_subset():
    k = KeyedDraws(9, np.arange(4)[:, None], np.arange(3)).at(2)
    assert np.array_equal(k.for_purpose("walk").random((4, 3, 8, 2)).reshape(4, 3, 16), uniforms(9, np.arange(4)[:, None], np.arange(3), 2, "walk", 0, 16))
    sub = k.subset(np.array([False, True, False, True]))
    assert np.array_equal(sub.for_purpose("sensor").random((2, 3)), k.for_purpose("sensor").random((4, 3))[[1, 3]])
    with pytest.raises(ValueError, match="batch shape"):
        k.for_purpose("pso").random((3, 3, 6))
    with pytest.raises(ValueError, match="unknown draw purpose"):
        k.for_purpose("nope")


def test_uniforms_are_uniform_and_independent():
    u = uniforms(1, np.arange(400)[:, None, None], np.arange(10)[None, :, None], np.arange(25), "pso", 0, 6)
    assert abs(u.mean() - 0.5) < 0.005 and abs(u.var() * 12 - 1) < 0.01
    c = np.corrcoef(u.reshape(-1, 6).T)
    assert np.abs(c - np.eye(6)).max() < 0.02


def test_spawn_distinct_free_and_prefix_stable():
    m = load_mission(builtin_mission("paper_plant"))
    cells = m.spawn_cells
    s20 = spawn_agents(cells, 20, 5, [0, 1, 2])
    assert s20.shape == (3, 20, 2)
    for r in range(3):
        assert len({tuple(c) for c in s20[r]}) == 20 and m.grid.is_free(s20[r]).all()
    assert np.array_equal(spawn_agents(cells, 5, 5, [1])[0], s20[1, :5])  # agent i's cell does not depend on n
    assert not np.array_equal(s20[0], s20[1])
    with pytest.raises(ValueError, match="fewer than"):
        spawn_agents(cells[:3], 4, 0, [0])


def test_uniforms_at_equals_uniform_at_key_by_key():
    rng = np.random.default_rng(5)
    n, seed = 400, 2**40 + 17
    run, agent, it = rng.integers(0, 50, n), rng.integers(0, 1000, n), rng.integers(0, 300, n)
    purpose, attempt, index = rng.choice(["ul", "dl", "peer_ul", "peer_dl"], n), rng.integers(0, 20, n), rng.integers(0, 999, n)
    got = uniforms_at(seed, run, agent, it, [purpose_id(p) for p in purpose], attempt, index)
    want = [uniform_at(seed, *map(int, (r, a, t)), str(p), int(k), int(j))
            for r, a, t, p, k, j in zip(run, agent, it, purpose, attempt, index)]
    assert got.tolist() == want
