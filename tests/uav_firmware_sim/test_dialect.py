"""The generated swarm_dt dialect: round trips, CRC extra, unknown ids, cache safety."""

from __future__ import annotations

import multiprocessing as mp
import os

import pytest

from uav_firmware_sim import dialect

pytestmark = pytest.mark.timeout(30)
mav = dialect.mavlink_module()


def _pair():
    tx = mav.MAVLink(None, 3, 1)
    rx = mav.MAVLink(None, 250, 191)
    rx.robust_parsing = True
    return tx, rx


def test_swarm_state_round_trip():
    tx, rx = _pair()
    msg = mav.MAVLink_swarm_state_message(250, 191, 42, 12.5, -3.25, 17.75, 10.5, 11.5, 16.0,
                                          mav.SWARM_STATE_FLAG_TRAPPED | mav.SWARM_STATE_FLAG_RETRY)
    buf = msg.pack(tx)
    assert buf[0] == 0xFD  # MAVLink 2
    out = rx.parse_buffer(buf)
    assert len(out) == 1
    got = out[0]
    assert got.get_type() == "SWARM_STATE" and got.get_msgId() == 52000
    assert (got.round, got.x, got.y, got.distance, got.flags) == (42, 12.5, -3.25, 17.75, 18)
    assert (got.get_srcSystem(), got.get_srcComponent()) == (3, 1)
    for name in ("SWARM_GBEST", "SWARM_ASSIST_REQUEST"):
        assert hasattr(mav, f"MAVLINK_MSG_ID_{name}")
    assert mav.MAVLINK_MSG_ID_HEARTBEAT == 0 and hasattr(mav, "MAVLink_mission_item_int_message")  # common.xml


def test_crc_extra_matches_definition():
    from pymavlink.generator import mavparse

    xml = mavparse.MAVXML(str(dialect.XML_PATH), mavparse.PROTOCOL_2_0)
    by_name = {m.name: m for m in xml.message}
    for name in ("SWARM_STATE", "SWARM_GBEST", "SWARM_ASSIST_REQUEST"):
        cls = mav.mavlink_map[getattr(mav, f"MAVLINK_MSG_ID_{name}")]
        assert cls.crc_extra == by_name[name].crc_extra
    # a frame whose CRC does not match is rejected, not raised
    tx, rx = _pair()
    buf = bytearray(mav.MAVLink_swarm_gbest_message(3, 1, 1, 1.0, 2.0, 3.0, 0, 0, 0.0, 0.0).pack(tx))
    buf[-2] ^= 0x55
    (bad,) = rx.parse_buffer(bytes(buf))
    assert bad.get_type() == "BAD_DATA" and "CRC" in bad.reason


def test_unknown_message_id_is_reported_not_raised():
    tx, rx = _pair()
    buf = bytearray(mav.MAVLink_swarm_assist_request_message(250, 191, 7, 1.0, 2.0, 3.0, 4.0, 0).pack(tx))
    buf[7:10] = (61000).to_bytes(3, "little")
    (m,) = rx.parse_buffer(bytes(buf))
    assert m.get_type() == "UNKNOWN_61000"


def test_mavutil_uses_the_dialect():
    from pymavlink import mavutil

    assert os.environ["MAVLINK20"] == "1"
    before = mavutil.current_dialect
    mavutil.set_dialect(dialect.dialect_name())
    try:
        assert mavutil.mavlink is mav
        conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", dialect=dialect.dialect_name())
        assert isinstance(conn.mav, mav.MAVLink)
        conn.close()
    finally:
        mavutil.set_dialect(before)


def _build_into(path: str, q) -> None:
    dialect.GENERATED_DIR = dialect.Path(path)
    try:
        q.put(str(dialect.ensure_generated()))
    except Exception as exc:  # pragma: no cover - reported to the parent
        q.put(repr(exc))


def test_concurrent_first_generation_and_rebuild(tmp_path):
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    procs = [ctx.Process(target=_build_into, args=(str(tmp_path), q)) for _ in range(3)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(20)
    results = {q.get(timeout=5) for _ in procs}
    out = tmp_path / "swarm_dt.py"
    assert results == {str(out)}
    text = out.read_text()
    assert text.startswith("# GENERATED") and "MAVLink_swarm_state_message" in text
    assert not [f for f in os.listdir(tmp_path) if ".tmp" in f]  # atomic rename left nothing behind
    os.utime(out, (0, 0))  # older than the XML -> rebuilt
    p = ctx.Process(target=_build_into, args=(str(tmp_path), q))
    p.start()
    p.join(20)
    assert q.get(timeout=5) == str(out)
    assert out.stat().st_mtime >= dialect.XML_PATH.stat().st_mtime
