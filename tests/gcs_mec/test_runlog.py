"""One run-folder writer for --swarm and serve: ids never collide, folders are never shared."""
from datetime import datetime, timezone

from gcs_mec.recording.runlog import new_run_dir


def test_two_runs_in_the_same_second_get_their_own_folders(tmp_path):
    now = datetime(2026, 12, 15, 17, 40, 1, tzinfo=timezone.utc)
    first = new_run_dir(tmp_path, "dt1_n20_s0", now)
    second = new_run_dir(tmp_path, "dt1_n20_s0", now)
    assert first == ("20261215T174001_dt1_n20_s0", tmp_path / "20261215T174001_dt1_n20_s0")
    assert second[0] == "20261215T174001_dt1_n20_s0-2" and second[1].is_dir() and first[1] != second[1]
    assert new_run_dir(tmp_path, "serve_dt1", now)[0] == "20261215T174001_serve_dt1"
