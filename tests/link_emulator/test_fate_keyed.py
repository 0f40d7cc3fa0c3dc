"""Keyed fates: the emulator's datagram-by-datagram decisions equal the batch engine's draws."""

from __future__ import annotations

import numpy as np

from link_emulator.delivery import single_attempt_ok, transmit
from link_emulator.emulator.fate import FateModel
from missions.draws import KeyedDraws
from uav_firmware_sim.dialect import mavlink_module

mav = mavlink_module()
SEED, RUN, BASE, N = 21, 4, 1, 6


def _packer(sysid):
    p = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return p


def _state(sysid, rnd, target=250):
    return mav.MAVLink_swarm_state_message(target, 1, rnd, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 0).pack(_packer(sysid))


def _gbest(target, rnd):
    return mav.MAVLink_swarm_gbest_message(target, 1, rnd, 1.0, 2.0, 3.0, 0, 0, 0.0, 0.0).pack(_packer(250))


def _fates(per):
    return FateModel(range(BASE, BASE + N), SEED, truth=None, per_maps=None, base_station_cell=None,
                     per_override=per, draw_key=(SEED, RUN, BASE))


def _datagram_tries(fate, sysid, stream, payload, per, attempts):
    """Send tries until the first delivery (as a retrying sender does): (ok, tries)."""
    for a in range(attempts):
        if fate.draw(sysid, stream, per, payload, "SWARM_STATE" if stream == "up" else "SWARM_GBEST"):
            return True, a + 1
    return False, attempts


def test_uplink_and_downlink_tries_equal_batch_transmit():
    per, attempts = 0.45, 5
    fate = _fates(per)
    draws = KeyedDraws(SEED, np.int64(RUN), np.arange(N))
    for t in range(30):
        d = draws.at(t)
        ok_b, tries_b = transmit(np.full(N, per), d.for_purpose("ul"), np.full(N, attempts))
        dl_b, dl_tries_b = transmit(np.full(N, per), d.for_purpose("dl"), np.full(N, attempts))
        for i in range(N):
            s = BASE + i
            assert _datagram_tries(fate, s, "up", _state(s, t), per, attempts) == (ok_b[i], tries_b[i])
            assert _datagram_tries(fate, s, "down", _gbest(s, t), per, attempts) == (dl_b[i], dl_tries_b[i])


def test_peer_legs_equal_batch_pair_draws():
    per = 0.3
    fate = _fates(per)
    d = KeyedDraws(SEED, np.int64(RUN), np.arange(N)).at(7)
    u_send = d.for_purpose("peer_ul").random((N, N))  # [sender i, receiver j]
    u_recv = d.for_purpose("peer_dl").random((N, N))  # [receiver j, sender i]
    for i in range(N):
        for j in range(N):
            if i != j:
                frame = _state(BASE + i, 7, target=BASE + j)
                assert fate.draw(BASE + i, "peer_ul", per, frame, "SWARM_STATE", peer=BASE + j) == bool(single_attempt_ok(per, u_send[i, j]))
                assert fate.draw(BASE + j, "peer_dl", per, frame, "SWARM_STATE", peer=BASE + i) == bool(single_attempt_ok(per, u_recv[j, i]))


def test_other_frames_use_the_streams():
    fate = _fates(0.5)
    hb = mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(_packer(BASE))
    got = [fate.draw(BASE, "up", 0.5, hb, "HEARTBEAT") for _ in range(200)]
    assert 60 < sum(got) < 140  # drawn (not keyed: a keyed draw would repeat one fate per round)


def test_a_batch_of_keyed_fates_equals_one_draw_each_in_arrival_order():
    """``keyed_fates`` (the vectorised Philox pass from ``KEYED_VECTOR`` jobs on, retries
    included) decides what ``draw`` decides datagram by datagram."""
    per = 0.5
    rng = np.random.default_rng(3)
    jobs = []
    for _ in range(3 * FateModel.KEYED_VECTOR):
        s, r = BASE + int(rng.integers(N)), int(rng.integers(3))
        kind = ("up", "down", "peer_ul", "peer_dl")[int(rng.integers(4))]
        jobs.append((s, kind, per, r, BASE + (s - BASE + 1) % N if kind.startswith("peer") else None))
    one = _fates(per)
    want = []
    for s, kind, p, r, peer in jobs:
        payload = _gbest(s, r) if kind in ("down", "peer_dl") else _state(s, r)
        want.append(one.draw(s, kind, p, payload, "SWARM_GBEST" if kind == "down" else "SWARM_STATE", peer=peer))
    assert any(j[1] == "up" and jobs[:k].count(j) for k, j in enumerate(jobs))  # some retries (attempt > 0)
    assert _fates(per).keyed_fates(jobs) == want
    assert _fates(per).keyed_fates(jobs[:5]) == want[:5]  # the scalar path of a small batch
