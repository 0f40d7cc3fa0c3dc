"""The flood limiter (link_emulator.ratelimit): token buckets on an injected clock."""

from __future__ import annotations

import logging
import math

import pytest

from link_emulator.ratelimit import DoublingLog, FloodGuard, RateLimit, TokenBuckets, default_limit, normal_rate_hz


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_bucket_allows_burst_then_rate_and_counts_rejections():
    clock = Clock()
    b = TokenBuckets(RateLimit(10.0, 5.0), clock)
    assert [b.allow("a") for _ in range(7)] == [True] * 5 + [False] * 2
    assert b.allow("other")  # keys are independent
    clock.t += 0.35  # 3.5 tokens
    assert [b.allow("a") for _ in range(4)] == [True] * 3 + [False]
    assert b.rejected == {"a": 3}


def test_ten_times_the_rate_is_cut_to_the_limit():
    clock = Clock()
    limit = default_limit(10.0)
    b = TokenBuckets(limit, clock)
    offered_hz, seconds = 10 * normal_rate_hz(10.0), 10.0
    passed = 0
    for k in range(int(offered_hz * seconds)):
        clock.t = 100.0 + k / offered_hz
        passed += b.allow("flooder")
    assert passed <= limit.rate_hz * seconds + limit.burst + 1
    assert passed >= limit.rate_hz * seconds * 0.95
    assert b.total_rejected == int(offered_hz * seconds) - passed


def test_zero_rate_disables_and_bad_limits_are_refused():
    b = TokenBuckets(RateLimit(0.0, 1.0), Clock())
    assert all(b.allow("x") for _ in range(10_000))
    with pytest.raises(ValueError, match="rate limit"):
        RateLimit(math.nan, 5.0)
    with pytest.raises(ValueError, match="burst"):
        RateLimit(5.0, 0.0)


def test_key_table_is_bounded():
    b = TokenBuckets(RateLimit(1.0, 1.0), Clock(), max_keys=16)
    for port in range(1000):
        b.allow(("127.0.0.1", port))
    assert len(b._buckets) == 16


def test_doubling_log_warns_at_powers_of_two(caplog):
    warn = DoublingLog(logging.getLogger("test.ratelimit"))
    with caplog.at_level(logging.DEBUG, logger="test.ratelimit"):
        for _ in range(20):
            warn("k", "flood")
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert [r.getMessage() for r in warnings] == [f"flood ({n} so far)" for n in (1, 2, 4, 8, 16)]


def test_guard_snapshot_counts_by_reason():
    clock = Clock()
    g = FloodGuard(RateLimit(1.0, 2.0), clock, logging.getLogger("test.ratelimit"), "here")
    results = [g.admit_address(("10.0.0.1", 5)) for _ in range(5)] + [g.admit_sysid(7) for _ in range(3)]
    assert results == [True, True, False, False, False, True, True, False]
    snap = g.snapshot()
    assert snap["rate_limited_address"] == 3 and snap["rate_limited_sysid"] == 1
    assert snap["by_address"] == {"10.0.0.1:5": 3} and snap["by_sysid"] == {"7": 1}
