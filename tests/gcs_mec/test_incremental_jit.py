"""The compiled growth loop (gcs_mec/_incremental_jit.py) gives the reference's node paths bit
for bit: the same samples, edges, components, shortest paths and fallbacks toward the goal."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_mec import _incremental_jit as kj
from gcs_mec.incremental_planner import _DRAW_FACTOR, IncrementalPlanner
from missions import builtin_mission, load_mission
from missions.grid import OccupancyGrid
from missions.profiles import apply_profile
from missions.schema import Planner

pytest.importorskip("numba")


@pytest.fixture(scope="module")
def plant():
    m = apply_profile(load_mission(builtin_mission("paper_plant")), "paper")
    return IncrementalPlanner(m.grid, m.config.planner, v_max_cells=m.v_max_cells)


@pytest.fixture(scope="module")
def walled():
    occ = np.zeros((60, 60), dtype=bool)
    occ[0:50, 30] = True
    occ[40, 5:30] = True
    occ[10:20, 10:20] = True
    occ[50:55, 45:50] = True
    occ[51:54, 46:49] = False  # a closed 3 x 3 pocket: its queries find no edge (or one)
    cfg = Planner(roadmap="incremental", incremental_batch=8, incremental_max_samples=60, incremental_radius_m=12.0)
    return IncrementalPlanner(OccupancyGrid(occ, 1.0, (0.0, 0.0)), cfg, v_max_cells=3.0)


def _queries(planner, n: int, seed: int) -> list:
    """Random free starts, half toward random goals, half toward one goal (a round's detours)."""
    rng = np.random.default_rng(seed)
    cells = planner._free_cells
    one = cells[rng.integers(len(cells))]
    pairs = [(cells[rng.integers(len(cells))], cells[rng.integers(len(cells))] if q % 2 else one) for q in range(n)]
    pocket = np.array([47, 52])
    if planner.grid.is_free(pocket) and not planner.grid.is_free(pocket + [0, 2]):
        pairs[::20] = [(pocket, g) for _, g in pairs[::20]]
    return pairs


def _same(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return np.array_equal(np.array(a, dtype=np.int64).reshape(-1, 2), np.array(b, dtype=np.int64).reshape(-1, 2))


@pytest.mark.parametrize("which,n", [("plant", 120), ("walled", 300)])
def test_kernel_paths_equal_reference(which, n, request):
    planner = request.getfixturevalue(which)
    pairs = _queries(planner, n, seed=7)
    got, want = planner._grow_many(pairs), planner._grow_reference(pairs)
    assert all(_same(a, b) for a, b in zip(got, want))
    kinds = {"none": 0, "direct": 0, "joined": 0, "toward": 0}
    for (s, g), p in zip(pairs, want):
        k = "none" if p is None else "direct" if len(p) == 2 and _same(p, [s, g]) else \
            "joined" if _same(p[-1], g) else "toward"
        kinds[k] += 1
    if which == "plant":  # far random pairs on the plant: rarely in sight (the walled map has those)
        kinds.pop("direct")
    assert min(kinds.values()) > 0, kinds  # every branch of the growth loop was compared


def test_queries_alone_equal_queries_batched(walled):
    pairs = _queries(walled, 40, seed=3)
    batched = walled._grow_many(pairs)
    assert all(_same(walled._grow_many([pq])[0], b) for pq, b in zip(pairs, batched))


def test_kernel_generator_is_numpys_seeded_pcg64():
    rng = np.random.default_rng(2)
    at = np.array([0, 1, 2, 9, 30, 31, 200, 777, 5000, 70_000])  # steps and jumps ahead (>= 8 outputs)
    for n_words in (1, 4, 5, 6):
        words = rng.integers(0, 2**32, (40, n_words), dtype=np.uint64)
        words[::3] = 0
        gens = [np.random.PCG64(np.random.SeedSequence([int(v) for v in w])) for w in words]
        want = np.stack([g.random_raw(at[-1] + 1) for g in gens])
        np.testing.assert_array_equal(kj.pcg64_raw(words, 70), want[:, :70])
        np.testing.assert_array_equal(kj.pcg64_raw(words, 0, at), want[:, at])


def test_boxes_and_seed_words_give_the_stepwise_samples(walled):
    want, steps = int(walled.cfg.incremental_batch), walled._steps()
    draws = _DRAW_FACTOR * want
    pairs = _queries(walled, 30, seed=5)
    st, gl = np.array([s for s, _ in pairs]), np.array([g for _, g in pairs])
    lo, size = walled._boxes(st, gl)
    raw = kj.pcg64_raw(walled._seed_words(st, gl), steps * draws * 2)
    u = ((raw >> np.uint64(11)).astype(float) * 2.0**-53).reshape(len(pairs), steps, -1, 2)
    cells = np.rint(lo[:, :, None, :] + u * size[:, :, None, :]).astype(np.int64)
    for q, (s, g) in enumerate(pairs):
        rng = np.random.Generator(np.random.PCG64(walled._seed(s, g)))
        for k in range(steps):
            c = cells[q, k]
            np.testing.assert_array_equal(c[~walled.grid.occupied[c[:, 1], c[:, 0]]][:want], walled._samples(rng, s, g, k))


def test_shortest_path_tie_between_cells_is_flagged_not_between_copies(walled):
    walled._grow_many(_queries(walled, 1, seed=1))  # loads the compiled kernels

    def chain(nodes):  # 0 -> (1, 0) or (0, 1) -> 3, all unit edges but 0 - 3
        nodes = np.array(nodes, dtype=np.int64)
        w = np.zeros((4, 4))
        for i, j in ((0, 1), (0, 2), (1, 3), (2, 3)):
            w[i, j] = w[j, i] = np.hypot(*(nodes[i] - nodes[j]).astype(float)) + 1e-9
        bufs = [np.empty(4), np.empty(4, np.int64), np.empty(4, np.bool_), np.empty(4, np.bool_), np.empty(4, np.int64)]
        n = kj._chain(nodes, np.arange(4), 4, w, 3, *bufs)  # the component: all four nodes
        return n, [tuple(nodes[i]) for i in bufs[-1][: max(n, 0)][::-1]]

    assert chain([(0, 0), (1, 0), (0, 1), (1, 1)])[0] == -1  # two cells, one distance: ask scipy
    n, path = chain([(0, 0), (1, 0), (1, 0), (2, 0)])  # the same cell drawn twice: same cells either way
    assert n == 3 and path == [(0, 0), (1, 0), (2, 0)]


def test_tie_queries_are_answered_by_the_reference(walled, monkeypatch):
    pairs = _queries(walled, 60, seed=11)
    want = walled._grow_reference(pairs)
    real = kj.grow

    def all_ties(*args):
        pts, lens, status = real(*args)
        return pts * 0, lens, np.full_like(status, kj.TIE)  # garbage paths: must not be used

    monkeypatch.setattr(kj, "grow", all_ties)
    assert all(_same(a, b) for a, b in zip(walled._grow_many(pairs), want))


def test_small_batches_stay_on_numpy_until_loaded(walled, monkeypatch):
    """A networked MEC answering a few requests at a time never loads the growth kernel."""
    from gcs_mec import _planner_jit

    def boom(*args):
        raise AssertionError("kernel called for a small batch")

    monkeypatch.setattr(kj, "loaded", lambda: False)
    monkeypatch.setattr(_planner_jit, "loaded", lambda: False)
    monkeypatch.setattr(kj, "grow", boom)
    pairs = _queries(walled, 40, seed=13)
    starts, goals = np.array([s for s, _ in pairs]), np.array([g for _, g in pairs])
    walled._cache.clear()
    small = walled.plan_many(starts[: _planner_jit.MIN_REQUESTS - 1], goals[: _planner_jit.MIN_REQUESTS - 1])
    assert any(r is not None for r in small)
    walled._cache.clear()
    with pytest.raises(AssertionError, match="small batch"):
        walled.plan_many(starts, goals)
