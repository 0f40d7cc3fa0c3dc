import numpy as np
import pytest

from gcs_mec.batch import run_batch, run_trace
from gcs_mec.batch.engine import ROW_FIELDS
from missions import load_mission
from mission_helpers import write_tiny_mission


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return load_mission(write_tiny_mission(tmp_path_factory.mktemp("tiny")))


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


@pytest.mark.parametrize("mode", ["dt1", "dt2", "p2p", "rw1", "rw2"])
def test_single_run_equals_batch(tiny, mode):
    batch = run_batch(tiny, mode, 6, 1 if mode == "dt1" else 0, [0, 1, 2, 3], seed=7)
    singles = [run_batch(tiny, mode, 6, 1 if mode == "dt1" else 0, [r], seed=7)[0] for r in (2, 0)]
    assert _strip([batch[2], batch[0]]) == _strip(singles)
    assert [r["run"] for r in batch] == [0, 1, 2, 3]
    for row in batch:
        assert set(ROW_FIELDS) <= set(row)
        assert 1 <= row["iterations"] <= tiny.config.convergence.max_iterations
        assert row["ul_ok"] <= row["ul_tx"] and row["dl_ok"] <= row["dl_tx"]
        assert 0.0 <= row["conv_fraction"] <= 1.0
        assert row["converged"] == (row["conv_fraction"] >= tiny.config.convergence.threshold)


def test_seed_changes_results(tiny):
    a = _strip(run_batch(tiny, "dt1", 6, 0, [0, 1], seed=1))
    b = _strip(run_batch(tiny, "dt1", 6, 0, [0, 1], seed=2))
    assert a != b


def test_dt_modes_converge_on_tiny_map(tiny):
    rows = run_batch(tiny, "dt1", 8, 0, list(range(30)), seed=3)
    assert sum(r["converged"] for r in rows) >= 15  # ~2/3 converge within the tiny mission's 80 iterations
    assert all(r["estimate_error_m"] < 5.0 for r in rows if r["converged"])


def test_trace_shapes_and_consistency(tiny):
    tr = run_trace(tiny, "dt1", 5, seed=7, run=1)
    t = len(tr["converged_share"])
    assert tr["positions"].shape == (t, 5, 2) and tr["gbest"].shape == (t, 2)
    row = run_batch(tiny, "dt1", 5, 0, [1], seed=7)[0]
    assert t - 1 == row["iterations"]
    moved = np.any(tr["positions"][1:] != tr["positions"][:-1], axis=-1).sum()
    assert moved == row["moves"]
    assert np.all(tiny.grid.is_free(tr["positions"]))
