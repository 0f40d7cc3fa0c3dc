"""Real-time scheduling for the emulator's process (Linux ``SCHED_RR``).

On cores shared with busy processes (vehicle hosts, the MEC, a recorder) the emulator's
releases wait for the scheduler, not for its own work (docs/link-emulator.md, "Precision on a
shared machine"). ``SCHED_RR`` lets it take a core as soon as it wakes. It needs root,
CAP_SYS_NICE or an RLIMIT_RTPRIO (``ulimit -r``) of at least the priority.
"""

from __future__ import annotations

import os
import threading

NEEDS = "root, CAP_SYS_NICE or ulimit -r of at least the priority"


class RealtimeRefused(RuntimeError):
    """The process may not use real-time scheduling at this priority (``reason``: the OS's word)."""

    def __init__(self, priority: int, reason: str):
        super().__init__(f"real-time scheduling at priority {priority} refused ({reason}); it needs {NEEDS}")
        self.priority, self.reason = priority, reason


def set_realtime_priority(priority: int) -> None:
    """``SCHED_RR`` at ``priority`` for every thread of the process (an import may have started
    one) and, inherited, every thread started later (the link loop, Zenoh's, the flusher)."""
    me = threading.get_native_id()
    try:
        for tid in [0] + sorted(int(t) for t in os.listdir("/proc/self/task") if int(t) != me):
            try:
                os.sched_setscheduler(tid, os.SCHED_RR, os.sched_param(priority))
            except ProcessLookupError:  # a thread that ended meanwhile
                pass
    except (OSError, AttributeError) as exc:  # EPERM; no /proc or no sched_setscheduler off Linux
        raise RealtimeRefused(priority, getattr(exc, "strerror", None) or str(exc)) from None


def realtime_allowed(priority: int) -> str | None:
    """None if this process may use ``SCHED_RR`` at ``priority``, else why not. Probed on a
    short-lived thread of its own, so nothing else changes scheduling."""
    why: list[str | None] = []

    def probe() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(priority))
            why.append(None)
        except (OSError, AttributeError) as exc:
            why.append(getattr(exc, "strerror", None) or str(exc))

    t = threading.Thread(target=probe, name="rt-probe")
    t.start()
    t.join()
    return why[0] if why else "probe failed"
