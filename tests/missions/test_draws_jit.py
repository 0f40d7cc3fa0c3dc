"""The compiled Philox4x32-10 (missions._draws_jit) gives the numpy reference's bits, and the
sparse spawn shuffle gives the dense Fisher-Yates' cells."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from missions import _draws_jit, builtin_mission, load_mission
from missions.draws import _unit_blocks, spawn_agents, uniforms, uniforms_many

pytestmark = pytest.mark.skipif(not _draws_jit.AVAILABLE, reason="numba not installed")


@pytest.fixture
def numpy_only(monkeypatch):
    """Draw through the numpy reference only (``path(True)`` switches to the kernel)."""
    def path(jit: bool):
        monkeypatch.setattr(_draws_jit, "MIN_BLOCKS", 0 if jit else 2**62)
    path(False)
    return path


# (seed, run, agent, iteration, attempt, count): scalars, broadcasts, wrap-around counters
CASES = [
    (0, 0, 0, 0, 0, 1),
    (2**64 - 1, 2**32 - 1, -1, 2**31, 65535, 7),
    (12345678901234, np.arange(9)[:, None], np.arange(13), 4, 0, 6),
    (5, np.arange(3)[:, None, None], np.arange(4)[None, :, None], np.arange(5), np.arange(5) * 13, 16),
    (2**40 + 3, np.arange(6)[:, None], np.arange(100), 499, 0, 101),
    (77, -np.arange(4)[:, None], np.arange(2), np.array([0, 2**32 - 1]), 3, 1024),
    (3, 1, 2, 3, np.array([[0], [1], [2]]), 5),
]


@pytest.mark.parametrize("seed, run, agent, iteration, attempt, count", CASES)
def test_kernel_uniforms_equal_numpy(numpy_only, seed, run, agent, iteration, attempt, count):
    ref = uniforms(seed, run, agent, iteration, "pso", attempt, count)
    numpy_only(True)
    got = uniforms(seed, run, agent, iteration, "pso", attempt, count)
    assert got.shape == ref.shape and got.dtype == ref.dtype
    assert np.array_equal(got, ref)


@pytest.mark.parametrize("n", [1, 10, 37, 100])
def test_kernel_uniforms_many_equal_numpy(numpy_only, n):
    counts = {"sensor": 1, "pso": 6, "walk": 16, "peer_ul": n, "peer_dl": n, "ul": 1}
    for seed, it in ((1, 0), (2**33 + 9, 317)):
        ref = uniforms_many(seed, np.arange(7)[:, None] * 5, np.arange(n), it, counts)
        numpy_only(True)
        got = uniforms_many(seed, np.arange(7)[:, None] * 5, np.arange(n), it, counts)
        numpy_only(False)
        assert set(got) == set(ref)
        for p in counts:
            assert got[p].shape == ref[p].shape and np.array_equal(got[p], ref[p]), p


def test_kernel_random_keys_and_block_patterns(numpy_only):
    """Many random counters and keys, block offsets that are not 0..B-1, every tail length."""
    g = np.random.default_rng(0)
    for _ in range(20):
        m, b = int(g.integers(1, 40)), int(g.integers(1, 9))
        c = [g.integers(0, 2**32, size=m, dtype=np.uint64) for _ in range(4)]
        blocks = g.integers(0, 2**32, size=b, dtype=np.uint64)
        seed = int(g.integers(0, 2**63)) * 2 + int(g.integers(0, 2))
        count = int(g.integers(1, 4 * b + 1))
        ref = _unit_blocks(*c[:1], blocks, *c[1:], seed, count)
        numpy_only(True)
        assert np.array_equal(_unit_blocks(*c[:1], blocks, *c[1:], seed, count), ref)
        numpy_only(False)


def test_any_size_switch_holds_in_its_block_and_thread_only():
    """``_draws_jit.any_size()`` (a vehicle host that loaded numba) sends small draws to the
    kernel inside its block, in its thread only; the bits are the reference's."""
    import threading

    ref = uniforms(9, 1, np.arange(3), 4, "sensor", 0, 1)
    assert not _draws_jit.wanted(1) and _draws_jit.wanted(_draws_jit.MIN_BLOCKS)
    other = []
    with _draws_jit.any_size():
        assert _draws_jit.wanted(1)
        t = threading.Thread(target=lambda: other.append(_draws_jit.wanted(1)))
        t.start()
        t.join()
        got = uniforms(9, 1, np.arange(3), 4, "sensor", 0, 1)
        with _draws_jit.any_size(False):
            assert not _draws_jit.wanted(1)
        assert _draws_jit.wanted(1)
    assert other == [False] and not _draws_jit.wanted(1)
    assert got.shape == ref.shape and np.array_equal(got, ref)


def test_small_draws_do_not_load_numba():
    """A vehicle's draws (a few uniforms per call) stay on numpy: numba is never imported."""
    code = ("import sys, numpy as np; from missions.draws import KeyedDraws, uniforms, spawn_agents;"
            "k = KeyedDraws(3, np.int64(2), np.int64(5)).at(7);"
            "k.for_purpose('walk').random((8, 2)); k.for_purpose('pso').random(6); uniforms(3, 1, 2, 3, 'ul', 4, 1);"
            "spawn_agents(np.arange(40).reshape(20, 2), 5, 1, [0]);"
            "assert 'numba' not in sys.modules, 'numba imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def _spawn_dense(cells, n_agents, seed, runs):
    """The dense partial Fisher-Yates over an (R, K) permutation (spawn_agents before
    2026-12-15): the reference of the sparse one."""
    cells = np.asarray(cells, dtype=np.int64)
    k = len(cells)
    runs = np.asarray(runs, dtype=np.int64).reshape(-1)
    u = uniforms(seed, runs[:, None], np.arange(n_agents), 0, "spawn")[..., 0]
    order = np.broadcast_to(np.arange(k), (len(runs), k)).copy()
    rows = np.arange(len(runs))
    for i in range(n_agents):
        j = i + np.minimum((u[:, i] * (k - i)).astype(np.int64), k - i - 1)
        a, b = order[rows, i].copy(), order[rows, j].copy()
        order[rows, i], order[rows, j] = b, a
    return cells[order[:, :n_agents]]


def test_sparse_spawn_equals_dense_small_boxes():
    """Boxes of a few cells: tail positions drawn again and again, j == i, n == K."""
    for k in (1, 2, 3, 5, 8, 13, 50):
        cells = np.stack([np.arange(k), 3 * np.arange(k)], axis=1)
        for n in sorted({0, 1, k // 3, k // 2, k - 1, k}):
            for seed in (0, 1, 2**40 + 7):
                assert np.array_equal(spawn_agents(cells, n, seed, range(60)), _spawn_dense(cells, n, seed, range(60))), (k, n, seed)


def test_sparse_spawn_equals_dense_on_the_plant():
    cells = load_mission(builtin_mission("paper_plant")).spawn_cells
    for n, seed, runs in ((100, 1, range(40)), (40, 9, [3, 299, 1000, 7])):
        assert np.array_equal(spawn_agents(cells, n, seed, runs), _spawn_dense(cells, n, seed, runs))
