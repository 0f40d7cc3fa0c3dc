"""One thread for both edges of one process: read, decide, release (``LinkLoop``).

With both edges in one process (role both, one Zenoh session, not lockstep), the datagram
path used to cross four Python threads: each edge's UDP reader, the decider, each edge's
release thread. Every crossing is a condition wake-up and a GIL hand-over, and a thread
that wants the GIL waits for whoever holds it (up to a switch interval per contender):
that was most of the emulator's CPU per datagram at moderate rates, and its added latency
tail (5.6 ms at p99 at 15 k datagrams/s on the quiet machine).

``LinkLoop`` is a :class:`~.udp_io.UdpReactor` whose thread also runs the releases: it
waits in ``epoll`` until a datagram arrives or the next release is due, reads what arrived
(``recvmmsg``, kernel receive stamps, at most :attr:`LinkLoop.MAX_READ` per turn), decides
it as one batch (``on_pass``: ``BaseStationEdge.decide_pass``) and sends everything due.
After a turn that read something it reads again only a gather window later (releases go on
meanwhile): at high rates a turn then decides dozens of datagrams, not two, at a few µs each
instead of 20. The kernel's stamps keep the wait out of the added latency, and the window is
at most half the smallest modelled delay, so a datagram is decided well before it is due.
No other thread is on the path, so the GIL is free when the loop wakes. ``InlineScheduler``
is the release heap it serves (the ``ReleaseScheduler`` interface without a thread).
"""

from __future__ import annotations

import heapq
import itertools
import logging
import math
import threading
import time
from collections.abc import Callable

from . import udp_batch
from .latency import _tight_timer_slack, name_os_thread, run_releases
from .timing import TimingHistogram
from .udp_io import UdpReactor

log = logging.getLogger(__name__)


class InlineScheduler:
    """A release heap (FIFO on ties) whose callbacks run on :class:`LinkLoop`'s thread.

    Same interface as ``ReleaseScheduler``; scheduling from another thread (a Zenoh
    callback, the decider) wakes the loop when the new entry is the earliest. After
    ``stop`` nothing is queued any more: late entries are counted and returned by the next
    ``stop`` (both edges share one scheduler and each stops it).
    """

    def __init__(self, clock: Callable[[], float], wake: Callable[[], None]) -> None:
        self._clock, self._wake = clock, wake
        self._heap: list = []
        self._seq = itertools.count()
        self._lock = threading.Lock()
        self._stopped = False
        self._late = 0  # scheduled after stop (discarded)
        self.loop_thread: int | None = None  # ident of the serving thread (no wake-up from there)
        self.errors = 0
        self.max_lateness_s = 0.0
        self.lateness = TimingHistogram()

    def start(self) -> None:
        """Nothing to start: :class:`LinkLoop` serves the heap."""

    def schedule(self, t_s: float, fn: Callable, *args) -> None:
        self.schedule_many([(t_s, fn, *args)])

    def schedule_many(self, entries: list[tuple]) -> None:
        """Queue ``(t_s, fn, *args)`` entries."""
        if not entries:
            return
        with self._lock:
            if self._stopped:
                self._late += len(entries)
                return
            heap, seq = self._heap, self._seq
            head = heap[0][0] if heap else math.inf
            for t_s, fn, *args in entries:
                heapq.heappush(heap, (t_s, next(seq), fn, args))
            earlier = not heap[0][0] >= head
        if earlier and threading.get_ident() != self.loop_thread:
            self._wake()

    def pending(self) -> int:
        with self._lock:
            return len(self._heap)

    def stop(self, drain: bool = False) -> int:
        """Discard what is queued (``drain``: run it now first); returns how many were
        discarded, on a later call how many were scheduled since."""
        with self._lock:
            if self._stopped:
                late, self._late = self._late, 0
                return late
            self._stopped = True
            due, self._heap = self._heap, []
        if drain:
            self._run(sorted(due))
            return 0
        return len(due)

    def wait_s(self) -> float | None:
        """Seconds until the next release (<= 0: due), None when nothing is queued."""
        heap = self._heap
        return heap[0][0] - self._clock() if heap else None

    def run_due(self) -> int:
        """Send everything due; returns how many callbacks ran."""
        heap = self._heap
        if not heap:
            return 0
        with self._lock:
            now = self._clock()
            due = []
            while heap and heap[0][0] <= now:
                due.append(heapq.heappop(heap))
        return self._run(due)

    def _run(self, due: list) -> int:
        return run_releases(self, due, self._clock)


def loop_usable(clock: Callable[[], float]) -> bool:
    """``LinkLoop`` needs the kernel's stamps on the emulator's clock and ``recvmmsg``."""
    return clock is time.time and udp_batch.available()


def selector_timeout_s(wait_s: float) -> float:
    """The longest whole-millisecond ``selectors`` timeout that does not wake after ``wait_s``.

    ``selectors.EpollSelector`` passes ``ceil(t * 1e3) * 1e-3`` to ``epoll.poll``, which rounds
    up again through nanoseconds. For some k (9, 13, 18, 26, 36, ... ms) ``k * 1e-3`` is a hair
    above k ms, so a k ms timeout waited k + 1 ms and every release behind it was 1 ms late
    (the median lateness at low rates). Those k ask for k - 1 ms; the rest of the wait is a
    precise sleep in the next turn.
    """
    ms = math.floor(wait_s * 1e3)
    if math.ceil(ms * 1e-3 * 1e9) > ms * 1_000_000:
        ms -= 1
    return ms / 1e3


class LinkLoop(UdpReactor):
    """The reactor and release thread of both edges (see the module docstring).

    Each edge calls ``start`` and ``stop`` once; the thread starts with the first start and
    stops (closing every socket) with the last stop.
    """

    MAX_READ = 128  # datagrams per turn: bounds a turn (read + decide) so releases stay on time

    def __init__(self, clock: Callable[[], float], gather_s: float = 0.0, name: str = "link-loop") -> None:
        """``gather_s``: under load, read at most once per this long (``config.gather_window_s``:
        at most half the smallest modelled delay), so a turn decides a batch, not a datagram."""
        super().__init__(name=name, stamped=True)
        self.gather_s = gather_s
        self._wake_w.setblocking(False)
        self.timers = InlineScheduler(clock, self._wake_up)
        self._users = 0
        self._started = False

    def _wake_up(self) -> None:
        try:
            self._wake_w.send(b"w")
        except OSError:  # closed at stop, or the wake-up buffer is full (a wake-up is pending anyway)
            pass

    def start(self) -> None:
        self._users += 1
        if not self._started:
            self._started = True
            super().start()

    def stop(self) -> None:
        self._users -= 1
        if self._users <= 0:
            super().stop()

    def _run(self) -> None:
        name_os_thread()
        _tight_timer_slack()
        timers, mono = self.timers, time.monotonic
        timers.loop_thread = threading.get_ident()
        stop, next_read = self._stop, 0.0
        while not stop.is_set():
            wait, t = timers.wait_s(), mono()
            if t >= next_read:
                if self._read_turn(wait) and self.gather_s > 0.0:
                    next_read = mono() + self.gather_s  # under load: the next read one window later
            else:  # gathering: only releases until the window ends
                pause = next_read - t if wait is None else min(wait, next_read - t)
                if pause > 0.0:
                    time.sleep(pause)
            timers.run_due()

    def _read_turn(self, wait: float | None) -> bool:
        """Wait for a datagram or the next release, read and decide; True when a full window's
        worth (not the MAX_READ backlog) was read, so the next read may wait a window."""
        if wait is None:
            timeout = 0.5
        elif wait >= 0.001:  # epoll counts whole ms, rounded up: ask for the ms below, never late
            timeout = selector_timeout_s(min(wait, 0.5))
        else:
            timeout = 0.0
        try:
            read = self._turn(self._sel.select(timeout=timeout))
        except Exception:
            self.handler_errors += 1
            log.exception("link loop turn failed")
            return False
        if not read and timeout == 0.0 and wait is not None and wait > 0.0:
            time.sleep(wait)  # nothing to read and the head within a ms: a precise sleep (1 us timer slack)
        return 0 < read < self.MAX_READ

    def _turn(self, events) -> int:
        """Read at most MAX_READ datagrams of the ready sockets, decide them, send what is due;
        returns how many were read."""
        budget, reader = self.MAX_READ, self._batch
        for key, _ in events:
            if key.data is None:  # a wake-up: an earlier release was scheduled from another thread
                try:
                    self._wake_r.recv(4096)
                except OSError:
                    pass
                continue
            if budget > 0:
                budget -= reader.drain(key.fileobj, key.data, budget)
        self.handler_errors = reader.errors
        if budget < self.MAX_READ and self.on_pass is not None:
            self.timers.run_due()  # what fell due while reading goes first
            self.on_pass()
        return self.MAX_READ - budget
