"""``link_emulator.realtime``: the probe asks on a thread of its own and changes nothing else;
the CLI tests (test_emulator_cli.py, gcs_mec/test_sitl_e2e.py) run the real set and refusal."""

from __future__ import annotations

import os

from ci_helpers import skip_unless_ci
from link_emulator.realtime import RealtimeRefused, realtime_allowed


def test_probe_allows_root_and_leaves_this_thread_as_it_was():
    if os.geteuid() != 0:
        skip_unless_ci("real-time scheduling needs root here (CI runs as root)")
    before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    assert realtime_allowed(1) is None
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before == (os.SCHED_OTHER, 0)


def test_refusal_names_the_priority_the_reason_and_what_it_needs():
    exc = RealtimeRefused(7, "Operation not permitted")
    assert exc.priority == 7 and "priority 7" in str(exc) and "Operation not permitted" in str(exc)
    assert "CAP_SYS_NICE" in str(exc) and "ulimit -r" in str(exc)
