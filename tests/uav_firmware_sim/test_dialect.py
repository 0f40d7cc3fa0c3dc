"""The generated swarm_dt dialect: round trips, CRC extra, unknown ids, ids no registered dialect uses, cache safety."""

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
    assert got.get_type() == "SWARM_STATE" and got.get_msgId() == 64200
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


def _registered_xml():
    """Every XML of pymavlink's all.xml (its includes, recursively), parsed by mavparse."""
    from pymavlink.generator import mavparse

    todo, seen, out = [dialect._pymavlink_xml_dir() / "all.xml"], set(), []
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        xml = mavparse.MAVXML(str(path), mavparse.PROTOCOL_2_0)
        out.append(xml)
        todo.extend(path.parent / inc for inc in xml.include)
    return out


def test_ids_clash_with_no_registered_dialect():
    import contextlib
    import io

    from pymavlink.dialects.v20 import all as all_xml
    from pymavlink.dialects.v20 import ardupilotmega
    from pymavlink.generator import mavparse

    ours = mavparse.MAVXML(str(dialect.XML_PATH), mavparse.PROTOCOL_2_0)
    assert {m.name: m.id for m in ours.message} == {"SWARM_STATE": 64200, "SWARM_GBEST": 64201,
                                                     "SWARM_ASSIST_REQUEST": 64202}
    for ref in (all_xml, ardupilotmega):
        taken = {cls.msgname: msg_id for msg_id, cls in ref.mavlink_map.items()}
        for m in ours.message:
            assert m.id not in ref.mavlink_map, (m.name, m.id, ref.mavlink_map.get(m.id))
            assert m.name not in taken, m.name
        for enum in ours.enum:
            if enum.name in ref.enums:  # extending a registered enum (e.g. MAV_CMD): its values must be free
                assert not {e.value for e in enum.entry} & set(ref.enums[enum.name]), enum.name
            names = {e.name for es in ref.enums.values() for e in es.values()}
            assert not {e.name for e in enum.entry} & names, enum.name
    assert "MAV_CMD" not in {e.name for e in ours.enum}  # no command ids of our own
    # mavgen's own duplicate check over all.xml plus ours (what a GCS decoding everything would build)
    with contextlib.redirect_stdout(io.StringIO()) as chatter:
        clash = mavparse.check_duplicates(_registered_xml() + [ours])
    assert not clash, chatter.getvalue()[-500:]


def test_reserved_system_ids_come_from_the_xml():
    assert dialect.MEC_SYSID == mav.SWARM_SYSTEM_ID_MEC == 254
    assert dialect.VEHICLE_SYSID_MAX == mav.SWARM_SYSTEM_ID_VEHICLE_MAX == 250
    assert dialect.MEC_SYSID > dialect.VEHICLE_SYSID_MAX and dialect.MEC_SYSID != 255  # 255: QGC/MAVProxy default
    assert dialect.MEC_COMPID == mav.MAV_COMP_ID_ONBOARD_COMPUTER
    with pytest.raises(AttributeError):
        dialect.NOT_AN_ID  # noqa: B018


def test_tlog_of_our_frames_reads_clean_with_the_ardupilot_dialect(tmp_path):
    """mavlogdump / MAVProxy read .tlog files with ardupilotmega: SWARM_* must be UNKNOWN, never BAD_DATA."""
    from pymavlink import mavutil

    from gcs_mec.recording.tlog import TlogWriter

    tx, _ = _pair()
    frames = [mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(tx),
              mav.MAVLink_swarm_state_message(250, 191, 1, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 0).pack(tx),
              mav.MAVLink_swarm_gbest_message(3, 1, 1, 1.0, 2.0, 3.0, 0, 0, 0.0, 0.0).pack(tx),
              mav.MAVLink_swarm_assist_request_message(250, 191, 1, 1.0, 2.0, 3.0, 4.0, 0).pack(tx)]
    writer = TlogWriter(tmp_path)
    for i, raw in enumerate(frames):
        writer.tap("tx", 3, raw, 1.8e9 + i)
    writer.close()
    before = mavutil.current_dialect
    try:
        conn = mavutil.mavlink_connection(str(writer.path(3)), dialect="ardupilotmega")
        names = []
        while (msg := conn.recv_match()) is not None:
            names.append(msg.get_type())
        conn.close()
    finally:
        mavutil.set_dialect(before)
    assert names == ["HEARTBEAT", "UNKNOWN_64200", "UNKNOWN_64201", "UNKNOWN_64202"]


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


def test_bytecode_is_written_beside_the_module_and_renewed(tmp_path):
    """The generated module's bytecode is cached even with bytecode writing off, and is renewed
    when the module is newer; the import system then loads the module from it."""
    import importlib.util
    import subprocess
    import sys

    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_build_into, args=(str(tmp_path), q))
    p.start()
    p.join(20)
    out = dialect.Path(q.get(timeout=5))
    pyc = dialect.Path(importlib.util.cache_from_source(str(out)))
    assert pyc.exists() and pyc.stat().st_mtime >= out.stat().st_mtime
    os.utime(pyc, (0, 0))  # older than the module -> written again
    p = ctx.Process(target=_build_into, args=(str(tmp_path), q))
    p.start()
    p.join(20)
    q.get(timeout=5)
    assert pyc.stat().st_mtime >= out.stat().st_mtime
    # the import system takes the module from the cache: the source's text is never compiled (a
    # same-size, same-mtime stand-in that is not Python still imports)
    st = out.stat()
    out.write_bytes(b"(" * st.st_size)
    os.utime(out, ns=(st.st_atime_ns, st.st_mtime_ns))
    code = ("import importlib.util, sys; s = importlib.util.spec_from_file_location('m', sys.argv[1]); "
            "m = importlib.util.module_from_spec(s); s.loader.exec_module(m); print(m.MAVLINK_MSG_ID_SWARM_STATE)")
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    done = subprocess.run([sys.executable, "-c", code, str(out)], env=env, capture_output=True, text=True, timeout=30)
    assert done.stdout.split() == ["64200"], done.stderr[-500:]
