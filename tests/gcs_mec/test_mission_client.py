"""The MEC's mission-upload give-up: after ``max_resends`` wall-clock resends in real time,
never in lockstep (``max_resends=None``: control frames are reliable there, so a stalled
process must not change a run's detours). Sans-IO: a fake clock, no sockets."""

from __future__ import annotations

from gcs_mec.mec.mission_client import MissionUploader


def test_mec_gives_up_an_unanswered_upload_in_real_time_but_never_in_lockstep():
    for max_resends, failures in ((5, 1), (None, 0)):
        now, sent = [0.0], []
        up = MissionUploader(lambda sysid, msg: sent.append(msg), lambda: now[0], timeout_s=0.25,
                             max_resends=max_resends)
        up.start(4, [(45.0, 7.0, 10.0)], tag="detour")
        failed = []
        for _ in range(40):
            now[0] += 0.3
            failed += up.poll()
        assert len(failed) == failures and (4 in up.active) == (max_resends is None)
        assert len(sent) == (1 + 5 if max_resends else 1 + 40)
