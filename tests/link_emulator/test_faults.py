"""Injected link faults (link_emulator.emulator.faults): parsing, masking, no shifted draws."""

from __future__ import annotations

import json

import pytest

from link_emulator.emulator.faults import FaultSchedule, Outage, parse_blackout, parse_fault_request

SYSIDS = frozenset({1, 2, 3})


def _tx(direction, sysid, t, peer=254):
    return (direction, sysid, peer, None, b"", t)


def test_parse_blackout():
    assert parse_blackout("5:30") == (5.0, 30.0)
    for bad in ("5", "x:3", "-1:3", "1:0", "1:inf", "nan:2"):
        with pytest.raises(ValueError, match="blackout"):
            parse_blackout(bad)


def test_parse_fault_request_scales_sim_seconds_and_checks_fields():
    o = parse_fault_request(json.dumps({"per": 1.0, "duration_s": 30, "sysids": [2]}).encode(), 1000.0, 10.0, SYSIDS)
    assert (o.start_t_s, o.end_t_s, o.per, o.sysids) == (1000.0, 1003.0, 1.0, frozenset({2}))
    assert parse_fault_request(b'{"duration_s": 2}', 0.0, 1.0, SYSIDS).sysids is None
    for bad, what in ((b"{", "not JSON"), (b'{"per": 2, "duration_s": 1}', "per"), (b'{"per": 1}', "duration_s"),
                      (b'{"duration_s": 1, "sysids": [9]}', "not vehicles"), (b'{"duration_s": 1, "x": 0}', "unknown"),
                      (b'{"duration_s": 1, "sysids": "some"}', "sysids"), (b'[1]', "object")):
        with pytest.raises(ValueError, match=what):
            parse_fault_request(bad, 0.0, 1.0, SYSIDS)


def test_apply_masks_only_covered_transmissions():
    s = FaultSchedule()
    s.add(Outage(10.0, 20.0, 1.0, frozenset({2})))
    txs = [_tx("up", 1, 15.0), _tx("up", 2, 15.0), _tx("down", 2, 25.0), _tx("peer", 1, 12.0, peer=2),
           _tx("peer", 3, 12.0, peer=1), _tx("up", 2, 9.99)]
    ok = [True, True, True, True, True, False]
    assert s.apply(txs, ok) == 2
    assert ok == [True, False, True, False, True, False]
    assert s.snapshot(15.0)[0]["dropped"] == 2 and s.snapshot(15.0)[0]["active"]


def test_partial_per_drops_about_that_share_deterministically():
    def run():
        s = FaultSchedule(seed=3)
        s.add(Outage(0.0, 1.0, 0.5))
        ok = [True] * 2000
        s.apply([_tx("up", 1, 0.5)] * 2000, ok)
        return ok

    a = run()
    assert a == run() and 900 < a.count(False) < 1100


def test_schedule_is_bounded():
    s = FaultSchedule()
    results = [s.add(Outage(0.0, 1.0)) for _ in range(300)]
    assert results.count(True) == 256 and not results[-1]


def test_an_outage_overrides_fates_without_shifting_any_draw():
    """Same batches with and without an outage on vehicle 2: every datagram outside the outage
    gets the very same fate and release time (the outage is applied after all draws)."""
    import numpy as np

    from link_emulator.emulator.decide import BatchDecider
    from link_emulator.emulator.fate import FateModel
    from link_emulator.emulator.frames import FrameInfo
    from missions.schema import Latency, LatencyDirection

    lat = Latency(uplink=LatencyDirection(fixed_s=0.005, jitter_s=0.002),
                  downlink=LatencyDirection(fixed_s=0.003, jitter_s=0.004))
    rng, info, t = np.random.default_rng(4), FrameInfo("HEARTBEAT", 0, 1, None, 1), 1000.0
    txs = []
    for _ in range(600):
        t += float(rng.exponential(0.001))
        d, s = str(rng.choice(["up", "down", "peer"])), int(rng.choice([1, 2, 3]))
        txs.append((d, s, int(rng.choice([x for x in (1, 2, 3) if x != s])) if d == "peer" else 254, info, b"x", t))

    def decide(schedule):
        fate = FateModel((1, 2, 3), 11, truth=None, per_maps=None, base_station_cell=None, per_override=0.3)
        dec = BatchDecider(fate, lat, faults=schedule)
        return [dec.decide(txs[i : i + 50])[:2] for i in range(0, 600, 50)]

    window = (txs[200][5], txs[400][5])
    schedule = FaultSchedule()
    schedule.add(Outage(*window, 1.0, frozenset({2})))
    plain, faulted = decide(None), decide(schedule)
    ok0 = sum((b[0] for b in plain), [])
    ok1 = sum((b[0] for b in faulted), [])
    hit = [window[0] <= tx[5] < window[1] and 2 in (tx[1], tx[2] if tx[0] == "peer" else None) for tx in txs]
    assert sum(hit) > 30 and not any(o for o, h in zip(ok1, hit) if h)
    assert [o for o, h in zip(ok0, hit) if not h] == [o for o, h in zip(ok1, hit) if not h]
    assert schedule.snapshot(0.0)[0]["dropped"] == sum(o for o, h in zip(ok0, hit) if h)
