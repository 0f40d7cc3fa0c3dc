"""Latency model (fixed + U[0, jitter]), order-keeping release times and a precise scheduler."""

from __future__ import annotations

import heapq
import itertools
import logging
import math
import threading
import time
from collections.abc import Callable

import numpy as np

from .timing import TimingHistogram

log = logging.getLogger(__name__)


def draw_latency_s(fixed_s, jitter_s, rng: np.random.Generator, size=None, speedup: float = 1.0) -> np.ndarray:
    """One-way delay ``(fixed_s + U[0, jitter_s]) / speedup`` (vectorised, one uniform per packet)."""
    return latency_from_u(fixed_s, jitter_s, rng.random(size), speedup)


def latency_from_u(fixed_s, jitter_s, u, speedup: float = 1.0) -> np.ndarray:
    """:func:`draw_latency_s` from pre-drawn uniforms ``u`` (broadcast against the legs)."""
    return (np.asarray(fixed_s) + np.asarray(u) * np.asarray(jitter_s)) / speedup


def release_time_s(ingress_t_s, latency_s, prev_release_t_s, reorder: bool):
    """When a packet leaves: ingress + latency, not before the previous one unless ``reorder``."""
    own = np.asarray(ingress_t_s) + np.asarray(latency_s)
    return own if reorder else np.maximum(own, prev_release_t_s)


def release_times_s(ingress_t_s, latency_s, prev_release_t_s: float, reorder: bool, delivered):
    """:func:`release_time_s` over one stream's packets in arrival order (vectorised).

    Packet i leaves at ``max(ingress_i + latency_i, latest release of the delivered packets
    before it, prev_release_t_s)`` (lost packets hold nobody up). Returns ``(t, prev)``:
    the release times and the stream's new previous release. Same values as calling
    :func:`release_time_s` packet by packet. One packet may be given as plain floats (then
    ``t`` is a float).
    """
    if isinstance(ingress_t_s, float):  # one packet as plain floats (no numpy call overhead)
        own1 = ingress_t_s + latency_s
        t1 = own1 if reorder else max(own1, prev_release_t_s)
        return t1, (max(prev_release_t_s, t1) if delivered else prev_release_t_s)
    own = np.asarray(ingress_t_s, dtype=float) + np.asarray(latency_s, dtype=float)
    ok = np.asarray(delivered, dtype=bool)
    if reorder:
        t = own
    else:
        # the running max of delivered release times equals the running max of their own times
        held = np.maximum.accumulate(np.where(ok, own, -np.inf))
        before = np.concatenate(([prev_release_t_s], np.maximum(held[:-1], prev_release_t_s)))
        t = release_time_s(own, 0.0, before, reorder)
    last = t[ok].max() if ok.any() else -np.inf
    return t, max(prev_release_t_s, float(last))


def name_os_thread() -> None:
    """Linux: give the calling thread's OS name its Python name (first 15 bytes), so per-thread
    CPU in /proc and top tells the emulator's threads apart (profiling only)."""
    try:
        import ctypes

        name = threading.current_thread().name.encode()[:15]
        ctypes.CDLL(None, use_errno=True).prctl(15, ctypes.c_char_p(name), 0, 0, 0)  # PR_SET_NAME
    except (OSError, AttributeError):
        pass


def _tight_timer_slack(slack_ns: int = 1000) -> None:
    """Linux: shrink this thread's timer slack (default 50 us) so timed waits wake on time."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(29, slack_ns, 0, 0, 0)  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        pass


class ReleaseScheduler:
    """Runs callbacks at absolute times of ``clock`` on one thread (heap, FIFO on ties).

    Waits on a condition (1 us timer slack) until ``spin_s`` before the deadline, then yields
    in a loop, so a release is typically within 0.1 ms of its time (median ~20-50 us on a
    shared 2-core VM). Spinning is capped at ``spin_budget`` of wall time (per 100 ms window):
    under a high packet rate the head is almost always within ``spin_s``, and unbounded
    spinning took a core from the other threads; past the budget it waits on the timer only
    (typically 0.05-0.1 ms late). Everything due is released in one batch.
    """

    def __init__(self, clock: Callable[[], float] = time.time, spin_s: float = 0.0002, name: str = "release",
                 spin_budget: float = 0.02) -> None:
        self._clock = clock
        self._spin_s = spin_s
        self._heap: list = []
        self._seq = itertools.count()
        self._cv = threading.Condition()
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.errors = 0
        self.max_lateness_s = 0.0
        self.lateness = TimingHistogram()  # send time - release time, per callback
        self.spin_budget = spin_budget  # at most this share of wall time spent spinning
        self._window_t0 = time.monotonic()
        self._window_spin = 0.0
        self.spin_skips = 0  # waits that did not spin because the budget was used up

    def start(self) -> None:
        self._thread.start()

    def schedule(self, t_s: float, fn: Callable, *args) -> None:
        with self._cv:
            heap = self._heap
            head = heap[0][0] if heap else math.inf
            heapq.heappush(heap, (t_s, next(self._seq), fn, args))
            if not t_s >= head:  # the thread waits for the head: only an earlier one (or NaN) needs a wake-up
                self._cv.notify()

    def schedule_many(self, entries: list[tuple]) -> None:
        """Queue ``(t_s, fn, *args)`` entries under one lock (a batch from the bs edge)."""
        if not entries:
            return
        with self._cv:
            heap, seq = self._heap, self._seq
            head = heap[0][0] if heap else math.inf
            for t_s, fn, *args in entries:
                heapq.heappush(heap, (t_s, next(seq), fn, tuple(args)))
            if not heap[0][0] >= head:
                self._cv.notify()

    def pending(self) -> int:
        with self._cv:
            return len(self._heap)

    def stop(self, drain: bool = False) -> int:
        """Stop the thread; with ``drain`` run what is still queued (now) first.

        Returns how many queued callbacks were discarded.
        """
        with self._cv:
            self._stopping = True
            discarded = 0 if drain else len(self._heap)
            if not drain:
                self._heap.clear()
            self._cv.notify()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        return discarded

    def _spin_allowance(self) -> float:
        """``spin_s`` while this 100 ms window's spinning is under budget, else 0."""
        if self._spin_s <= 0.0:
            return 0.0
        now = time.monotonic()
        if now - self._window_t0 >= 0.1:
            self._window_t0, self._window_spin = now, 0.0
        if self._window_spin < self.spin_budget * 0.1:
            return self._spin_s
        self.spin_skips += 1
        return 0.0

    def _run(self) -> None:
        name_os_thread()
        _tight_timer_slack()
        heap, cv, clock = self._heap, self._cv, self._clock
        while True:
            with cv:
                while True:
                    if self._stopping and not heap:
                        return
                    if heap:
                        spin = self._spin_allowance()
                        wait = heap[0][0] - clock()
                        if wait <= spin or self._stopping:
                            break
                        cv.wait(wait - spin)
                    else:
                        cv.wait()
            if not self._stopping and heap and clock() < heap[0][0]:
                t_spin = time.monotonic()
                while not self._stopping and heap and clock() < heap[0][0]:
                    time.sleep(0)  # head re-read each turn: an earlier arrival is not delayed
                self._window_spin += time.monotonic() - t_spin
            # Everything due goes in one batch: under load (many releases per ms, other
            # threads holding the GIL) a lock round trip per callback made the thread fall behind.
            with cv:
                now = clock()
                due = []
                while heap and (heap[0][0] <= now or self._stopping):
                    due.append(heapq.heappop(heap))
            run_releases(self, due, clock)


def run_releases(sched, due: list, clock: Callable[[], float]) -> int:
    """Run heap entries ``(t_s, seq, fn, args)`` in order for scheduler ``sched`` (its
    ``lateness`` histogram, ``max_lateness_s`` and ``errors``); returns how many ran. A failing
    callback is logged and counted: it must not stop the releasing thread."""
    add_late = sched.lateness.add
    for t_s, _, fn, args in due:
        late = clock() - t_s
        add_late(late)
        if late > sched.max_lateness_s:
            sched.max_lateness_s = late
        try:
            fn(*args)
        except Exception:
            sched.errors += 1
            log.exception("release callback failed")
    return len(due)
