"""Ground-side helpers for the vehicle tests: a pymavlink station on a real UDP port."""

from __future__ import annotations

import time

from pymavlink import mavutil

from uav_firmware_sim.dialect import MEC_COMPID, MEC_SYSID, dialect_name, mavlink_module

mav = mavlink_module()


class Ground:
    """pymavlink ``udpin`` station on 127.0.0.1:<free port> (the MEC's ids, MEC_SYSID / MEC_COMPID)."""

    def __init__(self) -> None:
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", dialect=dialect_name(),
                                               source_system=MEC_SYSID, source_component=MEC_COMPID)
        self.port = self.conn.port.getsockname()[1]
        self.url = f"udpout:127.0.0.1:{self.port}"
        self.mav = self.conn.mav

    def recv(self, type_, timeout: float = 3.0, sysid: int | None = None, cond=None):
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            m = self.conn.recv_match(type=type_, blocking=True, timeout=left)
            if m is None:
                return None
            if sysid is not None and m.get_srcSystem() != sysid:
                continue
            if cond is None or cond(m):
                return m

    def command(self, sysid: int, cmd: int, *params: float, timeout: float = 3.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(sysid, 1, cmd, 0, *p)
        return self.recv("COMMAND_ACK", timeout, sysid, lambda m: m.command == cmd)

    def count(self, type_, seconds: float, sysid: int) -> int:
        n, end = 0, time.monotonic() + seconds
        while time.monotonic() < end:
            m = self.conn.recv_match(type=type_, blocking=True, timeout=max(0.0, end - time.monotonic()))
            if m is not None and m.get_srcSystem() == sysid:
                n += 1
        return n

    def drain(self) -> None:
        while self.conn.recv_match(blocking=False) is not None:
            pass

    def close(self) -> None:
        self.conn.close()


def upload(g: Ground, sysid: int, items: list, timeout: float = 5.0, skip_first: bool = False):
    """Upload MISSION_ITEM_INTs via the protocol; returns the final MISSION_ACK."""
    g.mav.mission_count_send(sysid, 1, len(items), 0)
    skipped = not skip_first
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = g.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], deadline - time.monotonic(), sysid)
        if m is None:
            return None
        if m.get_type() == "MISSION_ACK":
            return m
        if not skipped:
            skipped = True  # ignore the first request: the vehicle must re-request
            continue
        g.mav.send(items[m.seq])
    return None


def waypoint(sysid: int, seq: int, lat: float, lon: float, alt_m: float, cmd: int = None):
    cmd = mav.MAV_CMD_NAV_WAYPOINT if cmd is None else cmd
    return mav.MAVLink_mission_item_int_message(sysid, 1, seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd,
                                                0, 1, 0, 0, 0, float("nan"), int(round(lat * 1e7)),
                                                int(round(lon * 1e7)), alt_m, 0)
