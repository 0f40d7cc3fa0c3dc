"""The emulator's frame inspector classifies every input class as pymavlink does."""

from __future__ import annotations

import numpy as np

from link_emulator.emulator.frames import UNPARSED, FrameInspector
from uav_firmware_sim.dialect import mavlink_module

MAV = mavlink_module()


def _frames() -> list[bytes]:
    v = MAV.MAVLink(None, srcSystem=7, srcComponent=1)
    mec = MAV.MAVLink(None, srcSystem=250, srcComponent=191)
    out = [
        v.heartbeat_encode(2, 3, 0, 5, 0).pack(v),
        v.swarm_state_encode(250, 191, 3, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 0).pack(v),
        v.swarm_state_encode(0, 0, 3, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 0).pack(v),  # broadcast: target 0 truncated away
        v.swarm_state_encode(12, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0).pack(v),
        mec.command_long_encode(7, 1, 400, 0, 1.0, 0, 0, 0, 0, 0, 0).pack(mec),
        mec.mission_item_int_encode(7, 1, 2, 6, 16, 0, 1, 0, 0, 0, 0, 490000000, 70000000, 10.0, 0).pack(mec),
        mec.mission_count_encode(7, 1, 4, 0).pack(mec),
        v.named_value_float_encode(1000, b"LEAK_D", 12.5).pack(v),
        v.global_position_int_encode(1, 2, 3, 4, 5, 6, 7, 8, 9).pack(v),
        mec.system_time_encode(1_700_000_000_000_000, 1200).pack(mec),
    ]
    signer = MAV.MAVLink(None, srcSystem=9, srcComponent=1)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.link_id, signer.signing.sign_outgoing, signer.signing.timestamp = 1, True, 42
    out.append(signer.swarm_state_encode(250, 191, 4, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 0).pack(signer))
    return out


def _variants(frames: list[bytes], rng: np.random.Generator) -> list[bytes]:
    out = list(frames)
    out += [frames[0] + frames[1], frames[1] + frames[4] + frames[7], frames[-1] + frames[0]]  # several frames
    for f in frames:
        out += [f[:-1], f[:5], f + b"\x00", f + b"garbage", b"\x00" + f, f[:3] + bytes([f[3] ^ 1]) + f[4:]]
        for _ in range(6):  # random single-byte corruptions anywhere (header, payload, CRC)
            b = bytearray(f)
            b[int(rng.integers(len(b)))] ^= int(rng.integers(1, 256))
            out.append(bytes(b))
    v1 = MAV.MAVLink(None, srcSystem=3, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    out += [b"", b"\xfd", b"\xfd" + bytes(20), bytes(rng.integers(0, 256, 64, dtype=np.uint8)),
            v1.heartbeat_encode(2, 3, 0, 0, 0).pack(v1, force_mavlink1=True)]
    unknown = bytearray(frames[0])
    unknown[7:10] = (52999).to_bytes(3, "little")  # unknown id (CRC no longer matches either)
    out.append(bytes(unknown))
    return out


def _reference(data: bytes):
    """What a plain pymavlink parser of the dialect makes of the datagram."""
    parser = MAV.MAVLink(None)
    parser.robust_parsing = True
    try:
        msgs = parser.parse_buffer(data) or []
    except Exception:
        return None
    return [m for m in msgs if m.get_type() != "BAD_DATA"]


def test_inspector_never_raises_and_agrees_with_pymavlink():
    fi = FrameInspector()
    rng = np.random.default_rng(1)
    for data in _variants(_frames(), rng):
        info = fi.inspect(data)
        good = _reference(data)
        if not good:
            assert info.msg == UNPARSED and info.bad_bytes, data.hex()
        else:
            assert (info.msg, info.sysid, info.n_frames) == (good[0].get_type(), good[0].get_srcSystem(), len(good)), data.hex()


def test_inspector_reads_target_name_sysid_and_signing():
    fi = FrameInspector()
    frames = _frames()
    info = fi.inspect(frames[1])
    assert (info.msg, info.msg_id, info.sysid, info.target_system, info.signed) == ("SWARM_STATE", 64200, 7, 250, False)
    assert fi.inspect(frames[2]).target_system == 0
    assert fi.inspect(frames[0]).target_system is None and fi.inspect(frames[0]).msg == "HEARTBEAT"
    assert fi.inspect(frames[4]).target_system == 7 and fi.inspect(frames[4]).sysid == 250
    signed = fi.inspect(frames[-1])
    assert signed.signed and signed.sysid == 9 and signed.target_system == 250
    two = fi.inspect(frames[0] + frames[1])
    assert two.n_frames == 2 and two.msg == "HEARTBEAT" and not two.bad_bytes
    assert fi.inspect(b"junk").msg == UNPARSED and fi.inspect(frames[1] + b"x").bad_bytes


def _every_message() -> list[bytes]:
    """One frame of every message of the dialect (target_system 5 where there is one)."""
    out = []
    for cls in MAV.mavlink_map.values():
        for order in (cls.fieldnames, cls.ordered_fieldnames):  # the array lengths' order differs by version
            lengths = dict(zip(order, cls.array_lengths))
            args = [b"ab" if typ == "char" else [1] * lengths[name] if lengths[name] else 5 if name == "target_system" else 1
                    for name, typ in zip(cls.fieldnames, cls.fieldtypes)]
            try:
                out.append(cls(*args).pack(MAV.MAVLink(None, srcSystem=7, srcComponent=1)))
                break
            except Exception:
                continue
    return out


def test_header_fast_path_equals_the_pymavlink_parse():
    """The fast path (one clean MAVLink 2 frame) gives the very FrameInfo of pymavlink's parse,
    and declines (None) everything else, which then goes through pymavlink."""
    fi = FrameInspector()
    every = _every_message()
    assert len(every) == len(MAV.mavlink_map)
    fast = 0
    for data in every + _variants(_frames(), np.random.default_rng(2)):
        quick, full = fi.header.read(data), fi.parse(data)
        if quick is not None:
            fast += 1
            assert quick == full, data.hex()
        assert fi.inspect(data) == full, data.hex()
    assert fast >= len(every)  # every message of the dialect takes the fast path when clean
    assert sum(fi.inspect(f).target_system == 5 for f in every) >= 60


def test_header_field_reads_the_round_of_a_swarm_exchange():
    fi = FrameInspector()
    v = MAV.MAVLink(None, srcSystem=7, srcComponent=1)
    state = v.swarm_state_encode(250, 191, 123456, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 0).pack(v)
    zero = v.swarm_state_encode(0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0).pack(v)  # payload truncated to 1 byte
    assert fi.header.field(state, ("SWARM_STATE", "SWARM_GBEST"), "round") == ("SWARM_STATE", 123456)
    assert fi.header.field(zero, ("SWARM_STATE",), "round") == ("SWARM_STATE", 0)
    assert fi.header.field(state, ("SWARM_GBEST",), "round") is None
    assert fi.header.field(state + state, ("SWARM_STATE",), "round") is None  # two frames: pymavlink's job
