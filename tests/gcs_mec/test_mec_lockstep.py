"""The lockstep round ledger (gcs_mec.mec.lockstep.RoundLedger) as a plain state machine:
events in (frames, emulator records, detour outcomes), commands out; no sockets or clocks."""

from __future__ import annotations

from gcs_mec.mec.lockstep import CLOSE, END, GBEST, PLAN, RETRY, RoundLedger


def rec(direction, sysid, msg, ok, peer=250, ul_leg=None):
    return {"dir": direction, "sysid": sysid, "peer": peer, "msg": msg, "delivered": ok, "ul_leg": ul_leg}


def test_dt1_round_closes_after_every_upload_is_settled():
    lg = RoundLedger(3, [1, 2, 3], mec=True, attempts=1)
    assert lg.on_upload(1) == []
    assert lg.on_located(2) == []
    # the emulator recorded 3's upload dropped: END (decide without a downlink), then the collection closes
    assert lg.on_record(rec("up", 3, "SWARM_STATE", False)) == [(END, 3), (CLOSE, None)]
    assert lg.dl_pending == 1  # one SWARM_GBEST (to 1)
    assert lg.on_record(rec("down", 1, "SWARM_GBEST", True)) == []
    assert not lg.complete
    for s in (1, 2, 3):
        lg.on_done(s, 3)
    assert lg.complete and lg.dl_pending == 0


def test_dt2_retries_both_directions_until_the_attempts_are_spent():
    lg = RoundLedger(0, [1], mec=True, attempts=3)
    assert lg.on_record(rec("up", 1, "SWARM_STATE", False)) == [(RETRY, 1)]
    assert lg.on_record(rec("up", 1, "SWARM_STATE", False)) == [(RETRY, 1)]
    assert lg.on_upload(1) == [(CLOSE, None)]
    assert lg.on_record(rec("down", 1, "SWARM_GBEST", False)) == [(GBEST, 1)]
    assert lg.on_record(rec("down", 1, "SWARM_GBEST", False)) == [(GBEST, 1)]
    assert lg.on_record(rec("down", 1, "SWARM_GBEST", False)) == [(END, 1)]  # third try lost: decide without
    assert lg.dl_pending == 0


def test_a_delivered_gbest_with_an_assistance_request_plans_before_the_agent_decides():
    lg = RoundLedger(5, [1, 2], mec=True, attempts=1)
    lg.on_assist(1)
    lg.on_upload(1)
    assert lg.on_upload(2) == [(CLOSE, None)]
    assert lg.on_record(rec("down", 1, "SWARM_GBEST", True)) == [(PLAN, 1)]
    assert lg.open_agents()[1] == "detour"
    assert lg.on_detour(1, False) == [(END, 1)]  # no path: the agent must not wait for a mission
    assert lg.on_record(rec("down", 2, "SWARM_GBEST", False)) == [(END, 2)]


def test_stale_or_foreign_events_change_nothing():
    lg = RoundLedger(4, [1, 2], mec=True, attempts=1)
    assert lg.on_done(1, 3) == [] and lg.open_agents() == {1: "ul", 2: "ul"}  # an old round's report
    assert lg.on_record(rec("down", 9, "SWARM_GBEST", True)) == []  # not a vehicle of the round
    assert lg.on_record(rec("up", 1, "HEARTBEAT", False)) == []


def test_p2p_receiver_gets_end_only_when_all_its_copies_are_recorded_and_one_was_lost():
    lg = RoundLedger(1, [1, 2, 3], mec=False, attempts=1)
    assert lg.on_record(rec("peer", 2, "SWARM_STATE", False, peer=1, ul_leg=True)) == []
    assert lg.on_record(rec("peer", 3, "SWARM_STATE", True, peer=1, ul_leg=True)) == [(END, 1)]
    assert lg.on_record(rec("peer", 1, "SWARM_STATE", True, peer=2)) == []
    assert lg.on_record(rec("peer", 3, "SWARM_STATE", True, peer=2)) == []  # 2 heard everyone: decides alone
    for s in (1, 2, 3):
        lg.on_done(s, 1)
    assert not lg.complete  # receiver 3's copies are not all recorded yet
    lg.on_record(rec("peer", 1, "SWARM_STATE", False, peer=3, ul_leg=False))
    lg.on_record(rec("peer", 2, "SWARM_STATE", True, peer=3))
    assert lg.complete and lg.peer_ul_ok == 5


def test_downlink_attempts_can_differ_from_the_uplink_ones():
    lg = RoundLedger(0, [1], mec=True, attempts=3, dl_attempts=1)  # e.g. only uploads retry
    lg.on_record(rec("up", 1, "SWARM_STATE", False))
    assert lg.on_upload(1) == [(CLOSE, None)]
    assert lg.on_record(rec("down", 1, "SWARM_GBEST", False)) == [(END, 1)]
