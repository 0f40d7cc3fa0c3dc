"""Frozen emulator configuration, Zenoh key expressions and the wire header."""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import Enum

from missions.schema import Latency

MEC_SYSID = 250
EMULATOR_SYSID = 251
DEFAULT_ZENOH_ENDPOINT = "tcp/127.0.0.1:7447"
DIRECTIONS = ("up", "down", "peer")


class Role(str, Enum):
    BOTH = "both"
    VEHICLE_EDGE = "vehicle-edge"
    BS_EDGE = "bs-edge"


class UnknownTruth(str, Enum):
    """PER used for a vehicle with no ground-truth report yet."""

    BS_CELL = "bs-cell"  # PER of the base station's own cell
    LOSE = "lose"  # PER 1
    DELIVER = "deliver"  # PER 0


@dataclass(frozen=True)
class EmulatorConfig:
    """Everything the emulator needs besides the mission. Times in seconds."""

    run_id: str = "default"
    n_vehicles: int = 1
    sysid_base: int = 1
    vehicle_host: str = "127.0.0.1"
    vehicle_port_base: int = 14600  # 0: ephemeral ports (library/tests only)
    mec_host: str = "127.0.0.1"
    mec_port: int = 14550
    mec_bind_host: str | None = None  # None: 127.0.0.1 for a loopback MEC, else 0.0.0.0
    role: Role = Role.BOTH
    zenoh_listen: tuple[str, ...] | None = None  # None: role default
    zenoh_connect: tuple[str, ...] | None = None
    zenoh_mode: str = "auto"  # auto: client if a session only connects, else peer
    seed: int = 0
    run_index: int = 0  # Monte Carlo run R: keys the swarm exchanges' fates (fate.py)
    speedup: float = 1.0
    per_override: float | None = None
    latency_enabled: bool = True
    latency: Latency | None = None  # None: the mission's [latency]
    unknown_truth: UnknownTruth = UnknownTruth.BS_CELL
    stats_period_s: float = 1.0
    publish_packets: bool = True
    packet_batch_s: float = 0.05  # link/packets: one columnar batch per this period (see packets.py)
    shared_session: bool = True  # role both without --zenoh-connect: both edges on one Zenoh session
    reliable_control: bool = False  # lockstep: control frames retried in the link until delivered (edges.py)
    spin_s: float = 0.0002  # scheduler yields in a loop for the last spin_s before a release

    def __post_init__(self) -> None:
        problems = []
        if not 1 <= self.n_vehicles <= 200:
            problems.append(f"vehicles must be in 1..200, got {self.n_vehicles}")
        last = self.sysid_base + self.n_vehicles - 1
        if self.sysid_base < 1 or last > 249:
            problems.append(f"vehicle sysids {self.sysid_base}..{last} must lie in 1..249 (250 MEC, 251 emulator)")
        if self.vehicle_port_base != 0 and not (1 <= self.vehicle_port_base and self.vehicle_port_base + self.n_vehicles - 1 <= 65535):
            problems.append(f"vehicle ports {self.vehicle_port_base}..+{self.n_vehicles - 1} out of range")
        if not 1 <= self.mec_port <= 65535:
            problems.append(f"MEC port {self.mec_port} out of range")
        if not (0 <= self.seed < 2**64 and 0 <= self.run_index < 2**32):
            problems.append(f"seed and run must be non-negative (seed {self.seed}, run {self.run_index})")
        if not (self.speedup > 0 and math.isfinite(self.speedup)):
            problems.append(f"speedup must be a positive number, got {self.speedup}")
        if self.per_override is not None and not 0.0 <= self.per_override <= 1.0:
            problems.append(f"per must be in [0, 1], got {self.per_override}")
        if not self.run_id or any(c in self.run_id for c in "/*$?#"):
            problems.append(f"run id {self.run_id!r} must be a non-empty key chunk without / * $ ? #")
        if self.zenoh_mode not in ("auto", "peer", "client"):
            problems.append(f"zenoh mode must be auto, peer or client, got {self.zenoh_mode!r}")
        if not 0.0 <= self.spin_s <= 0.01:
            problems.append(f"release spin must be in 0..10 ms, got {self.spin_s * 1e3:g} ms")
        if not 0.001 <= self.packet_batch_s <= 10.0:
            problems.append(f"packet batch period must be in 1 ms..10 s, got {self.packet_batch_s * 1e3:g} ms")
        if not self.stats_period_s > 0:
            problems.append(f"stats period must be positive, got {self.stats_period_s}")
        if problems:
            raise ValueError("; ".join(problems))

    @property
    def sysids(self) -> tuple[int, ...]:
        return tuple(range(self.sysid_base, self.sysid_base + self.n_vehicles))

    def vehicle_port(self, sysid: int) -> int:
        return 0 if self.vehicle_port_base == 0 else self.vehicle_port_base + sysid - self.sysid_base

    def endpoints(self, edge: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """(listen, connect) Zenoh endpoints of ``edge`` ('bs' or 'vehicle') under this role."""
        listen, connect = self.zenoh_listen, self.zenoh_connect
        if self.role is Role.BS_EDGE or (self.role is Role.BOTH and edge == "bs"):
            if listen is None:
                listen = () if (connect and self.role is Role.BOTH) else (DEFAULT_ZENOH_ENDPOINT,)
            return tuple(listen), tuple(connect or ())
        if self.role is Role.VEHICLE_EDGE:
            return tuple(listen or ()), tuple(connect or (DEFAULT_ZENOH_ENDPOINT,))
        # vehicle edge inside --role both: connect to the router if given, else to the bs listener
        bs_listen, _ = self.endpoints("bs")
        return (), tuple(connect) if connect else tuple(_connectable(ep) for ep in bs_listen)


def _connectable(endpoint: str) -> str:
    """A listen endpoint as something to connect to (0.0.0.0 -> 127.0.0.1)."""
    return endpoint.replace("/0.0.0.0:", "/127.0.0.1:").replace("/[::]:", "/[::1]:")


class Keys:
    """Zenoh key expressions of one run (see docs/ARCHITECTURE.md)."""

    def __init__(self, run_id: str) -> None:
        base = f"swarm/{run_id}"
        self.up_prefix = f"{base}/link/up/"
        self.down_prefix = f"{base}/link/down/"
        self.truth_prefix = f"{base}/truth/"
        self.stats = f"{base}/link/stats"
        self.packets = f"{base}/link/packets"

    def up(self, sysid: int) -> str:
        return f"{self.up_prefix}{sysid}"

    def down(self, sysid: int) -> str:
        return f"{self.down_prefix}{sysid}"


# Zenoh attachment of link/up and link/down samples:
# version u8, kind u8 (0 up, 1 down, 2 peer), source sysid u16, ingress_t_s f64, release_t_s f64 (NaN on up)
HEADER = struct.Struct("<BBHdd")
HEADER_VERSION = 1
KIND_CODE = {"up": 0, "down": 1, "peer": 2}
KIND_NAME = {v: k for k, v in KIND_CODE.items()}


def pack_header(kind: str, src_sysid: int, ingress_t_s: float, release_t_s: float = math.nan) -> bytes:
    return HEADER.pack(HEADER_VERSION, KIND_CODE[kind], src_sysid, ingress_t_s, release_t_s)


def unpack_header(raw: bytes | None) -> tuple[str, int, float, float]:
    """(kind, src_sysid, ingress_t_s, release_t_s); ValueError on a bad header."""
    if raw is None or len(raw) != HEADER.size:
        raise ValueError("missing or short link header")
    version, kind, src, t_in, t_rel = HEADER.unpack(raw)
    if version != HEADER_VERSION or kind not in KIND_NAME:
        raise ValueError(f"unknown link header version {version} kind {kind}")
    return KIND_NAME[kind], src, t_in, t_rel
