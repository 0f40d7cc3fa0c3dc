"""Ground-station outputs of ``serve`` (``--gcs-out URL``): forwarding as mavlink-router does.

Every frame a vehicle sends to the MEC goes, unchanged, to every ground station output
(QGroundControl, MAVProxy, MAVSDK...). A ground station's frames go back to the vehicle
named by their ``target_system`` (to every vehicle when the message has no target or
targets 0), through the MEC's own socket, so vehicles that only talk to the MEC hear them.

:class:`GcsForwarder` makes every decision and holds no socket (sans-IO: ``to_gcs``,
``to_vehicle``, ``vehicles`` and ``guided`` are injected). :class:`GcsOut` is the thin
socket shell the serve loop polls.

Policy for a ground station's frames (``--gcs-commands``):

- ``guard`` (default): while the MEC guides a vehicle (phases takeoff, engage, guiding,
  detour), what would steer it inside the MEC's own modes is refused: position/attitude
  setpoints, mission uploads (MISSION_COUNT / ITEM / CLEAR_ALL / SET_CURRENT /
  WRITE_PARTIAL_LIST of the mission plan) and the commands in :data:`STEERING_COMMANDS`.
  Refused commands are answered with COMMAND_ACK MAV_RESULT_DENIED, refused uploads with
  MISSION_ACK MAV_MISSION_DENIED, in the vehicle's name so the ground station matches
  them; setpoints and items are dropped. Everything else passes, above all mode changes,
  RTL, LAND, arm/disarm: the operator takes over by switching mode, the MEC pauses, and
  from then on nothing is refused.
- ``pass``: everything is forwarded (a plain router).
- ``drop``: watch only; nothing reaches the vehicles.

Always dropped: frames that do not parse (``malformed``), ids outside our dialect
(``unknown_id``), frames whose source is a vehicle's or the MEC's system id
(``spoofed_sysid``), and targets that are no vehicle (``unroutable``, ``to_mec``).
Refusals are counted per message (``COMMAND_LONG:MAV_CMD_DO_REPOSITION``) and drops per
reason, in ``summary()``; they are logged at the 1st, 2nd, 4th, 8th ... of a kind.
"""

from __future__ import annotations

import argparse
import logging
import socket
import time
from collections import Counter
from dataclasses import dataclass
from typing import Callable, Iterable

from uav_firmware_sim.dialect import MEC_SYSID, mavlink_module

log = logging.getLogger(__name__)
mav = mavlink_module()

POLICIES = ("guard", "pass", "drop")
STEERING_MESSAGES = frozenset({"SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
                               "SET_ATTITUDE_TARGET"})
MISSION_UPLOAD = frozenset({"MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_CLEAR_ALL",
                            "MISSION_WRITE_PARTIAL_LIST", "MISSION_SET_CURRENT"})
_MISSION_ANSWERED = frozenset({"MISSION_COUNT", "MISSION_CLEAR_ALL", "MISSION_WRITE_PARTIAL_LIST"})
STEERING_COMMANDS = frozenset({mav.MAV_CMD_DO_REPOSITION, mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_MISSION_START,
                               mav.MAV_CMD_DO_SET_MISSION_CURRENT, mav.MAV_CMD_DO_CHANGE_SPEED,
                               mav.MAV_CMD_NAV_WAYPOINT})


@dataclass(frozen=True)
class GcsOutput:
    """One ``--gcs-out``: ``udp:``/``udpout:HOST:PORT`` sends there; ``udpin:HOST:PORT`` binds, answers the last sender."""

    url: str
    host: str
    port: int
    listen: bool


def parse_gcs_url(url: str) -> GcsOutput:
    """``udp:127.0.0.1:14551`` -> :class:`GcsOutput`; ValueError (one line) on anything else."""
    scheme, _, rest = url.partition(":")
    host, _, port = rest.rpartition(":")
    if scheme not in ("udp", "udpout", "udpin") or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--gcs-out: expected udp:HOST:PORT or udpin:HOST:PORT, got {url!r}")
    return GcsOutput(url, host, int(port), scheme == "udpin")


def add_gcs_arguments(parser) -> None:
    """``--gcs-out URL`` (repeatable, checked: a bad URL is a one-line usage error) and ``--gcs-commands``."""

    def url(text: str) -> str:
        try:
            return parse_gcs_url(text).url
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc).removeprefix("--gcs-out: ")) from None

    parser.add_argument("--gcs-out", action="append", default=[], type=url, metavar="URL",
                        help="forward every vehicle's traffic to a ground station: udp:HOST:PORT (send there) or "
                             "udpin:HOST:PORT (listen there); repeatable")
    parser.add_argument("--gcs-commands", default="guard", choices=POLICIES,
                        help="ground station frames to vehicles: guard refuses steering while the MEC guides "
                             "(default), pass forwards all, drop forwards none")


def _command_name(command: int) -> str:
    entry = mav.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else str(command)


class GcsForwarder:
    """Routing and refusal decisions between vehicles and ground station outputs (no I/O)."""

    def __init__(self, n_outputs: int, to_gcs: Callable[[int, bytes], None], to_vehicle: Callable[[int, bytes], bool],
                 vehicles: Callable[[], Iterable[int]], guided: Callable[[int], bool], policy: str = "guard") -> None:
        if policy not in POLICIES:
            raise ValueError(f"--gcs-commands: expected one of {', '.join(POLICIES)}, got {policy!r}")
        self.n_outputs = n_outputs
        self.to_gcs, self.to_vehicle = to_gcs, to_vehicle
        self.vehicles, self.guided = vehicles, guided
        self.policy = policy
        self.counts: Counter = Counter()
        self.refused: Counter = Counter()
        self.dropped: Counter = Counter()
        self._parsers = [self._parser() for _ in range(n_outputs)]
        self._packers: dict[tuple[int, int], object] = {}
        self._log_counts: Counter = Counter()

    # ------------------------------------------------------------------ vehicles -> ground stations
    def from_vehicle(self, msg) -> None:
        """Forward one accepted vehicle frame, unchanged, to every output."""
        raw = bytes(msg.get_msgbuf())
        for i in range(self.n_outputs):
            self.to_gcs(i, raw)
        self.counts["to_gcs"] += 1

    # ------------------------------------------------------------------ ground station -> vehicles
    def from_gcs(self, index: int, data: bytes) -> None:
        """One datagram from output ``index``: route, refuse or drop each frame in it."""
        try:
            msgs = self._parsers[index].parse_buffer(data) or []
        except Exception:  # pymavlink raises on junk
            msgs = None
        if msgs is None or self._parsers[index].buf_len() > 0:
            self._parsers[index] = self._parser()
            self._drop("malformed", f"junk datagram of {len(data)} bytes from output {index}")
            return
        for msg in msgs:
            self.counts["from_gcs"] += 1
            self._route(index, msg)

    def _route(self, index: int, msg) -> None:
        name = msg.get_type()
        if name == "BAD_DATA":
            return self._drop("malformed", getattr(msg, "reason", "bad data"))
        if name.startswith("UNKNOWN_"):
            return self._drop("unknown_id", name)
        vehicles = set(self.vehicles()) - {MEC_SYSID}
        src = msg.get_srcSystem()
        if src in vehicles or src == MEC_SYSID:
            return self._drop("spoofed_sysid", f"{name} from output {index} claims system {src}")
        if self.policy == "drop":
            return self._drop("watch_only", name)
        target = int(getattr(msg, "target_system", 0))
        if target == MEC_SYSID:
            return self._drop("to_mec", name)
        if target != 0 and target not in vehicles:
            return self._drop("unroutable", f"{name} for system {target}")
        raw = bytes(msg.get_msgbuf())
        for sysid in sorted(vehicles) if target == 0 else (target,):
            kind = self._refusal(msg, sysid)
            if kind is not None:
                self._refuse(index, msg, sysid, kind)
            elif self.to_vehicle(sysid, raw):
                self.counts["to_vehicles"] += 1

    def _refusal(self, msg, sysid: int) -> str | None:
        """Why ``msg`` may not reach ``sysid`` now (None: it may)."""
        if self.policy != "guard" or not self.guided(sysid):
            return None
        name = msg.get_type()
        if name in STEERING_MESSAGES:
            return name
        plan = getattr(msg, "mission_type", mav.MAV_MISSION_TYPE_MISSION)  # fence and rally uploads pass
        if name in MISSION_UPLOAD and plan == mav.MAV_MISSION_TYPE_MISSION:
            return name
        if name in ("COMMAND_LONG", "COMMAND_INT") and msg.command in STEERING_COMMANDS:
            return f"{name}:{_command_name(msg.command)}"
        return None

    def _refuse(self, index: int, msg, sysid: int, kind: str) -> None:
        self.refused[kind] += 1
        self._rate_log(kind, "ground station %s refused for vehicle %d: the MEC guides it", kind, sysid)
        name, gcs = msg.get_type(), (msg.get_srcSystem(), msg.get_srcComponent())
        compid = int(getattr(msg, "target_component", 0)) or mav.MAV_COMP_ID_AUTOPILOT1
        if name in ("COMMAND_LONG", "COMMAND_INT"):
            reply = mav.MAVLink_command_ack_message(msg.command, mav.MAV_RESULT_DENIED, 0, 0, *gcs)
        elif name in _MISSION_ANSWERED:
            reply = mav.MAVLink_mission_ack_message(*gcs, mav.MAV_MISSION_DENIED, msg.mission_type)
        else:
            return
        self.to_gcs(index, reply.pack(self._packer(sysid, compid)))  # in the vehicle's name: the GCS matches it

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _parser():
        parser = mav.MAVLink(None)
        parser.robust_parsing = True
        return parser

    def _packer(self, sysid: int, compid: int):
        key = (sysid, compid)
        if key not in self._packers:
            self._packers[key] = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        return self._packers[key]

    def _drop(self, reason: str, what: str) -> None:
        self.dropped[reason] += 1
        self._rate_log(reason, "ground station frame dropped (%s): %s", reason, what)

    def _rate_log(self, key: str, fmt: str, *args) -> None:
        n = self._log_counts[key] = self._log_counts[key] + 1
        log.log(logging.DEBUG if n & (n - 1) else logging.WARNING, fmt + " (%d so far)", *args, n)

    def summary(self) -> dict:
        return {"policy": self.policy, **{k: self.counts[k] for k in ("to_gcs", "from_gcs", "to_vehicles")},
                "refused": dict(sorted(self.refused.items())), "dropped": dict(sorted(self.dropped.items()))}


class GcsOut:
    """Sockets of the ``--gcs-out`` outputs around a :class:`GcsForwarder` (polled by the serve loop).

    Frames to vehicles leave through the MEC endpoint's socket (``endpoint.sock`` to
    ``endpoint.addr_of[sysid]``) and are recorded in the vehicle's tlog (``endpoint.tap``).
    """

    def __init__(self, urls: Iterable[str], endpoint, guided: Callable[[int], bool], policy: str = "guard",
                 clock: Callable[[], float] = time.time) -> None:
        self.outputs = [parse_gcs_url(u) for u in urls]
        self.endpoint = endpoint
        self.clock = clock
        self.socks: list[socket.socket] = []
        self.peers: list[tuple[str, int] | None] = []
        try:
            for out in self.outputs:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self.socks.append(s)
                local = "127.0.0.1" if out.host.startswith("127.") else "0.0.0.0"  # loopback GCS: loopback only
                s.bind((out.host, out.port) if out.listen else (local, 0))
                s.setblocking(False)
                self.peers.append(None if out.listen else (out.host, out.port))
        except OSError as exc:
            self.close()
            raise OSError(f"--gcs-out {self.outputs[len(self.socks) - 1].url}: {exc.strerror or exc}") from None
        self.forwarder = GcsForwarder(len(self.outputs), self._to_gcs, self._to_vehicle,
                                      lambda: endpoint.addr_of.keys(), guided, policy)
        self.send_errors = 0
        log.info("ground station outputs: %s (commands: %s)", ", ".join(o.url for o in self.outputs), policy)

    def on_vehicle_frame(self, msg) -> None:
        self.forwarder.from_vehicle(msg)

    def poll(self) -> None:
        """Read what the ground stations sent (non-blocking) and route it."""
        for i, s in enumerate(self.socks):
            for _ in range(256):
                try:
                    data, addr = s.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # ICMP port unreachable of a ground station not yet running
                    continue
                if self.outputs[i].listen:
                    self.peers[i] = addr
                self.forwarder.from_gcs(i, data)

    def _to_gcs(self, index: int, raw: bytes) -> None:
        peer = self.peers[index]
        if peer is None:
            return
        try:
            self.socks[index].sendto(raw, peer)
        except OSError:
            self.send_errors += 1

    def _to_vehicle(self, sysid: int, raw: bytes) -> bool:
        addr = self.endpoint.addr_of.get(sysid)
        if addr is None:
            return False
        try:
            self.endpoint.sock.sendto(raw, addr)
        except OSError:
            self.send_errors += 1
            return False
        if self.endpoint.tap is not None:
            self.endpoint.tap("tx", sysid, raw, self.clock())
        return True

    def summary(self) -> dict:
        return {"outputs": [o.url for o in self.outputs], **self.forwarder.summary(), "send_errors": self.send_errors}

    def close(self) -> None:
        for s in self.socks:
            s.close()


__all__ = ["GcsForwarder", "GcsOut", "GcsOutput", "MISSION_UPLOAD", "POLICIES", "STEERING_COMMANDS", "STEERING_MESSAGES",
           "add_gcs_arguments", "parse_gcs_url"]
