"""The fast MAVLink 2 header walk agrees with pymavlink's full parse on every input class."""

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


def test_fast_path_equals_full_pymavlink_parse():
    fi = FrameInspector()
    rng = np.random.default_rng(1)
    cases = _variants(_frames(), rng)
    fast_taken = 0
    for data in cases:
        fast = fi._fast(data)
        full = fi.parse(data)
        assert fi.inspect(data) == full, data.hex()
        if fast is not None:
            fast_taken += 1
            assert fast == full, data.hex()
    assert fast_taken >= 14  # every clean datagram (and multi-frame ones) took the fast path


def test_fast_path_reads_target_name_sysid_and_signing():
    fi = FrameInspector()
    frames = _frames()
    info = fi._fast(frames[1])
    assert (info.msg, info.msg_id, info.sysid, info.target_system, info.signed) == ("SWARM_STATE", 52000, 7, 250, False)
    assert fi._fast(frames[2]).target_system == 0
    assert fi._fast(frames[0]).target_system is None and fi._fast(frames[0]).msg == "HEARTBEAT"
    assert fi._fast(frames[4]).target_system == 7 and fi._fast(frames[4]).sysid == 250
    signed = fi._fast(frames[-1])
    assert signed.signed and signed.sysid == 9 and signed.target_system == 250
    two = fi._fast(frames[0] + frames[1])
    assert two.n_frames == 2 and two.msg == "HEARTBEAT" and not two.bad_bytes
    assert fi.inspect(b"junk").msg == UNPARSED and fi.inspect(frames[1] + b"x").bad_bytes
