"""A liveness lease in a file: the MEC of a ``--swarm`` run renews it, its children watch it.

The MEC touches ``<run>/proc/mec.lease`` every second (:class:`LeaseKeeper`, a daemon
thread, so it stops with the process, ``kill -9`` included). The link emulator and the
vehicle hosts watch its modification time (:class:`LeaseWatch`): when it is older than
their orphan time-out they stop on their own, so they are never orphaned for good; a
``--resume``-d MEC renews the same file and so re-attaches them (docs/faults.md).
Shared by the three packages' CLIs, so it lives in the bottom package.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from pathlib import Path
from typing import Callable

log = logging.getLogger(__name__)


def touch(path: Path) -> None:
    """Create or renew the lease (modification time = now)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a"):
        pass
    os.utime(path)


class LeaseKeeper:
    """Renews ``path`` every ``period_s`` wall seconds from a daemon thread until :meth:`stop`."""

    def __init__(self, path: Path, period_s: float = 1.0) -> None:
        self.path = Path(path)
        self.period_s = float(period_s)
        self._stop = threading.Event()
        touch(self.path)
        self._thread = threading.Thread(target=self._run, name="mec-lease", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                touch(self.path)
            except OSError as exc:  # a full disk must not stop the MEC
                log.warning("cannot renew %s: %s", self.path, exc)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    close = stop


class LeaseWatch:
    """``expired()``: the lease has not been renewed for ``timeout_s`` (wall clock injected)."""

    def __init__(self, path: Path, timeout_s: float, wall: Callable[[], float] = time.time) -> None:
        self.path = Path(path)
        self.timeout_s = float(timeout_s)
        self.wall = wall
        self.t_start = wall()

    def age_s(self) -> float:
        """Seconds since the last renewal (since this watch started while the file is missing)."""
        try:
            last = self.path.stat().st_mtime
        except OSError:
            last = self.t_start
        return self.wall() - last

    def expired(self) -> bool:
        return self.age_s() > self.timeout_s


def watch_in_thread(path: Path, timeout_s: float, on_expired: Callable[[], None], period_s: float = 1.0) -> threading.Thread:
    """Call ``on_expired()`` once, from a daemon thread, when the lease at ``path`` expires."""
    watch = LeaseWatch(path, timeout_s)

    def run() -> None:
        while not watch.expired():
            time.sleep(period_s)
        log.warning("MEC lease %s not renewed for %.0f s (orphan time-out %.0f s): stopping", path, watch.age_s(),
                    timeout_s)
        on_expired()

    t = threading.Thread(target=run, name="mec-lease-watch", daemon=True)
    t.start()
    return t


__all__ = ["LeaseKeeper", "LeaseWatch", "touch", "watch_in_thread"]
