"""``sweep --cluster``: a real Dask cluster (scheduler + 2 worker processes) started here gives
the local run's rows, and resume still skips what runs.csv holds."""

from __future__ import annotations

import pytest

from ci_helpers import skip_unless_ci
from gcs_mec.__main__ import main
from mission_helpers import write_tiny_mission
from test_sweep_cli import _rows

try:
    from distributed import LocalCluster
except ImportError:  # the `cluster` extra (also in `test`)
    LocalCluster = None


@pytest.fixture(scope="module")
def cluster():
    if LocalCluster is None:
        skip_unless_ci("Dask distributed is not installed (pip install -e '.[test]')")
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      host="127.0.0.1", worker_dashboard_address=None) as lc:
        yield lc


def _sweep(mission, out, runs, *extra):
    return main(["sweep", "--mission", str(mission), "--modes", "dt1,p2p", "--sizes", "3,5", "--runs", str(runs),
                 "--seed", "5", "--out", str(out), "--chunk", "2", "--no-progress", *extra])


def test_cluster_rows_equal_local_and_resume(cluster, tmp_path, capsys):
    mission = write_tiny_mission(tmp_path, max_it=40)
    assert _sweep(mission, tmp_path / "local", 5, "--workers", "1") == 0
    address = cluster.scheduler_address
    assert _sweep(mission, tmp_path / "dask", 3, "--cluster", address) == 0  # a first, partial study ...
    assert _sweep(mission, tmp_path / "dask", 5, "--cluster", address) == 0  # ... resumed with more runs
    err = capsys.readouterr().err
    assert "8 runs in" in err and "12 already in" in err  # only the missing runs went to the cluster
    local, dask = _rows(tmp_path / "local" / "runs.csv"), _rows(tmp_path / "dask" / "runs.csv")
    assert len(local) == 2 * 2 * 5 and dask == local
    workers = cluster.scheduler_info["workers"]
    assert len(workers) == 2


def test_unreachable_scheduler_is_one_line_error():
    if LocalCluster is None:
        skip_unless_ci("Dask distributed is not installed")
    from gcs_mec.batch.parallel import ClusterError, connect_cluster

    with pytest.raises(ClusterError, match=r"^cannot reach the Dask scheduler at tcp://127.0.0.1:9: ") as info:
        connect_cluster("tcp://127.0.0.1:9", timeout_s=1.0)  # sweep turns this into a usage error (exit 2)
    assert "\n" not in str(info.value)
