"""MAVLink 2 signing over real UDP on 127.0.0.1 with pymavlink framing and signing.

Shows the weakness of raw pymavlink 2.4.x (a forged frame with a high timestamp locks
the real sender out) and that ``uav_firmware_sim.signing.FrameGate`` does not have it.
"""

from __future__ import annotations

import logging
import socket

import pytest

from uav_firmware_sim.dialect import mavlink_module  # sets MAVLINK20 before pymavlink
from uav_firmware_sim import signing as sg

KEY = sg.key_from_passphrase("mission paper_plant test passphrase")
OTHER_KEY = sg.key_from_passphrase("not the mission key")
MAV = mavlink_module()


class Udp:
    """A receiving UDP socket on 127.0.0.1 and a sender socket aimed at it."""

    def __init__(self) -> None:
        self.rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rx.bind(("127.0.0.1", 0))
        self.rx.settimeout(2.0)
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def send(self, data: bytes) -> None:
        self.tx.sendto(data, self.rx.getsockname())

    def recv(self) -> bytes:
        return self.rx.recvfrom(65535)[0]

    def close(self) -> None:
        self.rx.close()
        self.tx.close()


@pytest.fixture
def udp():
    u = Udp()
    yield u
    u.close()


def sender(key: bytes | None, sysid: int = 7, link_id: int = 3, module=MAV):
    """A pymavlink MAVLink object signing with ``key`` like a vehicle would."""
    mav = module.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.link_id = link_id
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = sg.now_ticks()
    return mav


def heartbeat(mav) -> bytes:
    return mav.heartbeat_encode(2, 3, 0, 0, 4).pack(mav)


def receiver(config: sg.SigningConfig):
    mav = MAV.MAVLink(None, srcSystem=250, srcComponent=191)
    gate = sg.apply_to(mav, config, name="test")
    return mav, gate


def deliver(udp: Udp, mav, gate, data: bytes) -> list[sg.Verdict]:
    udp.send(data)
    return [gate.accept(m) for m in mav.parse_buffer(udp.recv()) or ()]


def raw_pymavlink_receiver():
    """pymavlink's own signing, set up the way mavutil.setup_signing does."""
    mav = MAV.MAVLink(None, srcSystem=250, srcComponent=191)
    mav.robust_parsing = True
    mav.signing.secret_key = KEY
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = sg.now_ticks()
    return mav


def test_raw_pymavlink_forged_high_timestamp_locks_out_real_sender(udp):
    """Documents the pymavlink 2.4.x behaviour that FrameGate fixes."""
    rx = raw_pymavlink_receiver()
    legit = sender(KEY)
    forger = sender(OTHER_KEY)
    forger.signing.timestamp = sg.now_ticks() + 1000 * sg.TICKS_PER_S  # 1000 s ahead
    udp.send(heartbeat(legit))
    assert [m.get_type() for m in rx.parse_buffer(udp.recv())] == ["HEARTBEAT"]
    udp.send(heartbeat(forger))
    assert [m.get_type() for m in rx.parse_buffer(udp.recv())] == ["BAD_DATA"]
    udp.send(heartbeat(legit))
    # the forged frame advanced the stream timestamp before its signature was checked
    assert [m.get_type() for m in rx.parse_buffer(udp.recv())] == ["BAD_DATA"]


def test_forged_high_timestamp_does_not_lock_out_real_sender(udp):
    rx, gate = receiver(sg.SigningConfig(KEY, require=True))
    legit = sender(KEY)
    forger = sender(OTHER_KEY)
    forger.signing.timestamp = sg.now_ticks() + 1000 * sg.TICKS_PER_S
    assert [v.reason for v in deliver(udp, rx, gate, heartbeat(legit))] == ["accepted"]
    assert [v.reason for v in deliver(udp, rx, gate, heartbeat(forger))] == ["bad_signature"]
    assert [v.reason for v in deliver(udp, rx, gate, heartbeat(legit))] == ["accepted"]
    assert gate.summary()["accepted"] == 2 and gate.summary()["bad_signature"] == 1


def test_wrong_key_unsigned_replay_unknown_rejected_and_counted(udp, caplog):
    rx, gate = receiver(sg.SigningConfig(KEY, require=True))
    legit = sender(KEY)
    caplog.set_level(logging.DEBUG, logger="uav_firmware_sim.signing")
    frame = heartbeat(legit)
    assert deliver(udp, rx, gate, frame)[0].accepted
    replayed = deliver(udp, rx, gate, frame)[0]  # the very same bytes again
    assert (replayed.accepted, replayed.reason, replayed.sysid) == (False, "replay", 7)
    assert deliver(udp, rx, gate, heartbeat(sender(OTHER_KEY)))[0].reason == "bad_signature"
    assert deliver(udp, rx, gate, heartbeat(sender(None)))[0].reason == "unsigned"
    # a frame whose id the receiver's dialect lacks: pymavlink returns MAVLink_unknown
    # before any signature check; it must be dropped, not passed on
    from pymavlink.dialects.v20 import common

    rx_common = common.MAVLink(None, srcSystem=250, srcComponent=191)
    gate.attach(rx_common)
    state = legit.swarm_state_encode(250, 191, 1, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 0).pack(legit)
    assert [v.reason for v in deliver(udp, rx_common, gate, state)] == ["unknown_id"]
    assert deliver(udp, rx, gate, heartbeat(legit))[0].accepted  # legitimate traffic unaffected
    assert gate.summary() == {"accepted": 2, "unsigned": 1, "bad_signature": 1, "replay": 1,
                              "future_timestamp": 0, "unknown_id": 1, "malformed": 0}
    text = caplog.text
    assert "replay" in text and "bad_signature" in text and "unsigned" in text
    assert KEY.hex() not in text and OTHER_KEY.hex() not in text


def test_far_future_correctly_signed_frame(udp):
    """A key holder's far-future frame: rejected (default 60 s bound), or poisons the stream."""
    rx, gate = receiver(sg.SigningConfig(KEY, require=True))
    legit = sender(KEY)
    insider = sender(KEY)
    insider.signing.timestamp = sg.now_ticks() + 3600 * sg.TICKS_PER_S
    assert deliver(udp, rx, gate, heartbeat(legit))[0].accepted
    assert deliver(udp, rx, gate, heartbeat(insider))[0].reason == "future_timestamp"
    assert deliver(udp, rx, gate, heartbeat(legit))[0].accepted
    # without the bound (pymavlink / spec behaviour) the key holder wins the stream
    rx2, gate2 = receiver(sg.SigningConfig(KEY, require=True, max_future_s=None))
    assert deliver(udp, rx2, gate2, heartbeat(insider))[0].accepted
    assert deliver(udp, rx2, gate2, heartbeat(legit))[0].reason == "replay"


def test_unsigned_accepted_without_require_but_bad_signature_never(udp):
    rx, gate = receiver(sg.SigningConfig(KEY, require=False))
    assert deliver(udp, rx, gate, heartbeat(sender(None)))[0].accepted
    assert deliver(udp, rx, gate, heartbeat(sender(OTHER_KEY)))[0].reason == "bad_signature"


def test_outgoing_frames_signed_monotonic_and_verifiable(udp):
    tx_mav, tx_gate = receiver(sg.SigningConfig(KEY, require=True, link_id=9))
    rx, gate = receiver(sg.SigningConfig(KEY, require=True))
    stamps = []
    for _ in range(5):
        frame = heartbeat(tx_mav)
        stamps.append(int.from_bytes(frame[-12:-6], "little"))
        assert frame[-13] == 9
        assert deliver(udp, rx, gate, frame)[0].accepted
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert abs(stamps[0] - sg.now_ticks()) < 5 * sg.TICKS_PER_S  # tracks the wall clock


def test_malformed_flood_counted_never_raises(udp):
    rx, gate = receiver(sg.SigningConfig(KEY, require=True))
    good = bytearray(heartbeat(sender(KEY)))
    good[12] ^= 0xFF  # corrupt the payload: CRC fails
    verdicts = []
    for _ in range(50):
        verdicts += deliver(udp, rx, gate, bytes(good))
    assert verdicts and not any(v.accepted for v in verdicts)
    assert gate.summary()["malformed"] == len(verdicts)


def test_key_sources(tmp_path):
    hex_file = tmp_path / "key.hex"
    hex_file.write_text(KEY.hex() + "\n")
    hex_file.chmod(0o600)
    assert sg.load_key("paper_plant", hex_file, env={}) == KEY
    phrase = tmp_path / "phrase"
    phrase.write_text("mission paper_plant test passphrase\n")
    assert sg.load_key(None, phrase, env={}) == KEY
    assert sg.load_key(None, None, env={sg.KEY_ENV: "mission paper_plant test passphrase"}) == KEY
    assert sg.load_key(None, None, env={}) is None
    with pytest.raises(sg.SigningError) as exc:
        sg.load_key(None, tmp_path / "missing", env={})
    assert "not found" in str(exc.value)
    with pytest.raises(sg.SigningError):
        sg.config_from(None, None, require=True, env={})
    cfg = sg.SigningConfig(KEY, require=True)
    assert KEY.hex() not in repr(cfg) and KEY.hex() not in cfg.describe()
    assert cfg.child_env() == {sg.KEY_ENV: KEY.hex()}


def test_gate_verifies_frames_from_parsers_it_never_attached(udp):
    """A consumer that only calls accept() (its parsers hold no key) still gets verification."""
    gate = sg.FrameGate(sg.SigningConfig(KEY, require=True), name="plain")
    plain = MAV.MAVLink(None)  # like an endpoint's per-address parser: no key, no hook
    plain.robust_parsing = True
    legit = sender(KEY)
    forger = sender(OTHER_KEY)
    forger.signing.timestamp = sg.now_ticks() + 1000 * sg.TICKS_PER_S
    frame = heartbeat(legit)
    reasons = [v.reason for d in (frame, heartbeat(forger), frame, heartbeat(sender(None)), heartbeat(legit))
               for v in deliver(udp, plain, gate, d)]
    assert reasons == ["accepted", "bad_signature", "replay", "unsigned", "accepted"]


def test_pymavlink_is_a_tested_version_with_the_hooks_the_gate_patches():
    """The gate patches pymavlink internals, so pymavlink is pinned to the versions tested here."""
    import inspect
    import re
    import tomllib
    from pathlib import Path

    import pymavlink

    assert pymavlink.__version__ in sg.TESTED_PYMAVLINK
    pin = [d for d in tomllib.loads((Path(__file__).parents[2] / "pyproject.toml").read_text())["project"]["dependencies"]
           if d.startswith("pymavlink")][0]
    low, high = re.fullmatch(r"pymavlink>=([\d.]+),<([\d.]+)", pin).groups()
    def ver(v):
        return tuple(int(x) for x in v.split("."))

    assert low == sg.TESTED_PYMAVLINK[0] and ver(high) > ver(sg.TESTED_PYMAVLINK[-1])
    sg.check_pymavlink(MAV.MAVLink(None))
    decode = inspect.getsource(MAV.MAVLink.decode)
    assert "self.check_signature(msgbuf, srcSystem, srcComponent)" in decode and '"Invalid signature"' in decode
    assert "allow_unsigned_callback" in decode


def test_gate_refuses_a_pymavlink_without_the_hooks():
    class Changed:
        robust_parsing = False
        signing = object()

        def check_signature(self, buf):
            return True

    with pytest.raises(RuntimeError, match="signing hooks changed"):
        sg.FrameGate(sg.SigningConfig(KEY)).attach(Changed())
