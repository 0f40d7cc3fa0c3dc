"""``gcs_mec.swarm.session`` pieces that need no running stack: the release-lateness summary
read from the emulator's final stats (``link_stats.json`` ``timing``)."""

from __future__ import annotations

import json
import logging

from gcs_mec.swarm.session import LATE_RELEASE_WARN_MS, release_lateness


def _stats(tmp_path, p99_ms: float):
    late = {"shared": True, "n": 1000, "p50_ms": 0.1, "p99_ms": p99_ms, "p999_ms": 2 * p99_ms, "max_ms": 3 * p99_ms}
    path = tmp_path / "link_stats.json"
    path.write_text(json.dumps({"timing": {"bs_edge": {"release_late": late, "ingress_wait": {"n": 1}}}}))
    return path


def test_late_releases_summarised_and_warned_with_the_remedy(tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="gcs_mec.swarm.session"):
        out = release_lateness(_stats(tmp_path, 4 * LATE_RELEASE_WARN_MS))
    p99 = 4 * LATE_RELEASE_WARN_MS
    assert out == {"n": 1000, "p50_ms": 0.1, "p99_ms": p99, "p999_ms": 2 * p99, "max_ms": 3 * p99}
    assert len(caplog.records) == 1 and "--emulator-rt-priority" in caplog.records[0].getMessage()


def test_on_time_or_unwarned_or_unreadable_stats_log_nothing(tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="gcs_mec.swarm.session"):
        assert release_lateness(_stats(tmp_path, 0.5 * LATE_RELEASE_WARN_MS))["p99_ms"] == 0.5 * LATE_RELEASE_WARN_MS
        late = 4 * LATE_RELEASE_WARN_MS
        assert release_lateness(_stats(tmp_path, late), warn=False)["p99_ms"] == late  # lockstep, or already real-time
        (tmp_path / "bad.json").write_text("{")
        assert release_lateness(tmp_path / "bad.json") is None
        assert release_lateness(tmp_path / "missing.json") is None
    assert caplog.records == []
