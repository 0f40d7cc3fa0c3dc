"""Frozen emulator configuration, Zenoh key expressions and the wire header."""

from __future__ import annotations

import functools
import math
import struct
from dataclasses import dataclass
from enum import Enum
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from missions.schema import Latency
from uav_firmware_sim.dialect import MEC_SYSID, VEHICLE_SYSID_MAX

EMULATOR_SYSID = 251  # reserved: the emulator sends no MAVLink of its own
DEFAULT_ZENOH_ENDPOINT = "tcp/127.0.0.1:7447"
DIRECTIONS = ("up", "down", "peer")
MAX_VEHICLES = 4000  # the run's vehicles over all networks (16 networks of 250; the link header's id is u16)
NETWORK_SIZE = VEHICLE_SYSID_MAX  # vehicles per MAVLink network: system ids 1..250, the MEC 254 on each
FOREIGN_ID_BASE = 1 << 16  # vehicle ids of systems outside a network's 1..size (never a swarm vehicle)


@dataclass(frozen=True)
class NetworkLayout:
    """How a run's vehicles split into MAVLink networks (docs/distributed.md, "Several MAVLink networks").

    Vehicle ``vid`` (1..N, agent index ``vid - 1`` of the batch engine) is on network
    ``(vid - 1) // size`` with system id ``(vid - 1) % size + 1`` there: every network is a plain
    MAVLink network of at most ``size`` systems with the MEC as 254, and (network, sysid) is unique.
    One network (N <= size): the vehicle id is the system id, unchanged. The link emulator's keys
    and records, the vehicles' ground truth and the MEC's core use the vehicle id; the wire sysid
    exists only on the MAVLink side of each network."""

    n_vehicles: int
    size: int = NETWORK_SIZE

    def __post_init__(self) -> None:
        if not 1 <= self.size <= VEHICLE_SYSID_MAX:
            raise ValueError(f"network size {self.size} must be 1..{VEHICLE_SYSID_MAX}")

    @property
    def count(self) -> int:
        """Number of networks (at least one)."""
        return max(1, -(-self.n_vehicles // self.size))

    def network_of(self, vid: int) -> int:
        if vid >= FOREIGN_ID_BASE:
            return (vid - FOREIGN_ID_BASE) >> 8
        return 0 if self.count == 1 else (vid - 1) // self.size

    def wire_sysid(self, vid: int) -> int:
        """The MAVLink system id of vehicle ``vid`` on its network."""
        if vid >= FOREIGN_ID_BASE:
            return (vid - FOREIGN_ID_BASE) & 0xFF
        return vid if self.count == 1 else (vid - 1) % self.size + 1

    def vehicle_id(self, network: int, sysid: int) -> int:
        """The run-wide id of system ``sysid`` heard on ``network``. One network: ``sysid`` itself
        (external vehicles included); several: a system outside 1..size gets an id above every
        vehicle's (``FOREIGN_ID_BASE``), so it can never stand for another network's vehicle."""
        if self.count == 1:
            return sysid
        if 1 <= sysid <= self.size:
            return network * self.size + sysid
        return FOREIGN_ID_BASE + (network << 8) + sysid

    def vehicles(self, network: int) -> range:
        """Vehicle ids of ``network``."""
        return range(network * self.size + 1, min(self.n_vehicles, (network + 1) * self.size) + 1)


def shard_sysids(sysids: tuple[int, ...], index: int, count: int) -> tuple[int, ...]:
    """Contiguous slice ``index`` of ``count`` (sizes differ by at most one, first slices larger)."""
    n = len(sysids)
    lo = index * (n // count) + min(index, n % count)
    return sysids[lo : lo + n // count + (1 if index < n % count else 0)]


_LABELS = {"n_vehicles": "vehicles", "per_override": "per", "spin_s": "release spin s", "mec_port": "MEC port",
           "packet_batch_s": "packet batch period s", "stats_period_s": "stats period s"}


def _one_line(exc: ValidationError) -> str:
    """A pydantic error as ``field: problem; field: problem`` (one line, every problem)."""
    parts = []
    for err in exc.errors():
        loc = ".".join(_LABELS.get(str(p), str(p)) for p in err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}" if loc else msg)
    return "; ".join(parts)


class Role(str, Enum):
    BOTH = "both"
    VEHICLE_EDGE = "vehicle-edge"
    BS_EDGE = "bs-edge"


class UnknownTruth(str, Enum):
    """PER used for a vehicle with no ground-truth report yet."""

    BS_CELL = "bs-cell"  # PER of the base station's own cell
    LOSE = "lose"  # PER 1
    DELIVER = "deliver"  # PER 0


class EmulatorConfig(BaseModel):
    """Everything the emulator needs besides the mission. Times in seconds.

    Validated by pydantic; every problem is reported at once in one ``ValueError`` line
    (``field: problem; field: problem``), which the CLI turns into a usage error.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    run_id: str = "default"
    n_vehicles: int = Field(1, ge=1, le=MAX_VEHICLES)
    sysid_base: int = Field(1, ge=1)
    vehicle_host: str = "127.0.0.1"
    vehicle_port_base: int = Field(14600, ge=0, le=65535)  # 0: ephemeral ports (library/tests only)
    mec_host: str = "127.0.0.1"
    mec_port: int = Field(14550, ge=1, le=65535)
    mec_network_ports: tuple[int, ...] = ()  # MEC UDP ports of networks 1.. (NetworkLayout); () one network
    network_size: int = Field(NETWORK_SIZE, ge=1, le=VEHICLE_SYSID_MAX)
    mec_bind_host: str | None = None  # None: 127.0.0.1 for a loopback MEC, else 0.0.0.0
    role: Role = Role.BOTH
    zenoh_listen: tuple[str, ...] | None = None  # None: role default
    zenoh_connect: tuple[str, ...] | None = None
    zenoh_mode: Literal["auto", "peer", "client"] = "auto"  # auto: client if a session only connects, else peer
    seed: int = Field(0, ge=0, lt=2**64)
    run_index: int = Field(0, ge=0, lt=2**32)  # Monte Carlo run R: keys the swarm exchanges' fates (fate.py)
    speedup: float = Field(1.0, gt=0.0, allow_inf_nan=False)
    per_override: float | None = Field(None, ge=0.0, le=1.0)
    latency_enabled: bool = True
    latency: Latency | None = None  # None: the mission's [latency]
    unknown_truth: UnknownTruth = UnknownTruth.BS_CELL
    stats_period_s: float = Field(1.0, gt=0.0, allow_inf_nan=False)
    publish_packets: bool = True
    packet_batch_s: float = Field(0.05, ge=0.001, le=10.0)  # link/packets: one columnar batch per period (packets.py)
    shared_session: bool = True  # role both (listening or connected): both edges on one Zenoh session
    one_loop: bool = True  # with shared_session, not lockstep: both edges' reading, deciding and releasing on one thread (loop.py)
    reliable_control: bool = False  # lockstep: control frames retried in the link until delivered (edges.py)
    # lockstep (the CLI's --lockstep also sets reliable_control): a datagram leaves as soon as its fate is decided (its modelled
    # latency is still drawn and recorded: the rounds wait until settled, so waiting for it only costs wall
    # time), and the records of the swarm exchanges are published at once, not at the next batch period
    lockstep: bool = False
    spin_s: float = Field(0.0002, ge=0.0, le=0.01)  # scheduler yields in a loop for the last spin_s before a release
    batch_window_s: float = Field(0.001, ge=0.0, le=0.1)  # bs edge under load: gather arrivals this long per batch (edges.py)
    shard: tuple[int, int] = (0, 1)  # (index, count): this process serves slice index of count (see shard_sysids)
    rate_limit_hz: float | None = Field(None, ge=0.0)  # per source address and per sysid; None or 0: off (CLI default: cli_default_rate_hz)
    rate_burst: float | None = Field(None, ge=1.0, allow_inf_nan=False)
    blackouts: tuple[tuple[float, float], ...] = ()  # (start, duration) in sim s from start (faults.py)

    def __init__(self, **data) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise ValueError(_one_line(exc)) from None

    @field_validator("run_id")
    @classmethod
    def _key_chunk(cls, v: str) -> str:
        if not v or any(c in v for c in "/*$?#"):
            raise ValueError(f"run id {v!r} must be a non-empty key chunk without / * $ ? #")
        return v

    @model_validator(mode="after")
    def _ranges(self) -> "EmulatorConfig":
        problems = []
        last = self.sysid_base + self.n_vehicles - 1
        networks = 1 + len(self.mec_network_ports)
        if networks > 1 and (self.sysid_base != 1 or self.n_vehicles > networks * self.network_size
                             or any(not 1 <= p <= 65535 for p in self.mec_network_ports)):
            problems.append(f"{networks} networks of {self.network_size} need vehicle ids from 1, at most "
                            f"{networks * self.network_size} vehicles and ports in 1..65535")
        elif networks == 1 and last > VEHICLE_SYSID_MAX:
            problems.append(f"vehicle sysids {self.sysid_base}..{last} must lie in 1..{VEHICLE_SYSID_MAX} "
                            f"({MEC_SYSID} MEC, {EMULATOR_SYSID} emulator)")
        if self.vehicle_port_base and self.vehicle_port_base + self.n_vehicles - 1 > 65535:
            problems.append(f"vehicle ports {self.vehicle_port_base}..+{self.n_vehicles - 1} out of range")
        index, count = self.shard
        if not (1 <= count <= self.n_vehicles and 0 <= index < count):
            problems.append(f"shard {index + 1}/{count} must have 1 <= index <= count <= vehicles ({self.n_vehicles})")
        if problems:
            raise ValueError("; ".join(problems))
        return self

    @property
    def all_sysids(self) -> tuple[int, ...]:
        """Every vehicle of the run (all shards): broadcast targets, truth, the random streams."""
        return tuple(range(self.sysid_base, self.sysid_base + self.n_vehicles))

    @property
    def sysids(self) -> tuple[int, ...]:
        """The vehicles this process serves (its shard's contiguous slice of ``all_sysids``)."""
        return shard_sysids(self.all_sysids, *self.shard)

    @property
    def rate_limit(self):
        """The flood limit of every ingress point (``link_emulator.ratelimit``; None or 0 Hz: off)."""
        from link_emulator.ratelimit import default_limit

        return default_limit(self.speedup, self.rate_limit_hz or 0.0, self.rate_burst)

    def mec_port_of(self, sysid: int) -> int:
        """The MEC UDP port of vehicle ``sysid``'s network (NetworkLayout)."""
        if not self.mec_network_ports:
            return self.mec_port
        net = NetworkLayout(self.n_vehicles, self.network_size).network_of(sysid)
        return self.mec_port if net == 0 else self.mec_network_ports[net - 1]

    def network_peers(self, sysid: int, target: int, broadcast: bool) -> list[int]:
        """Several networks: the vehicles a frame of ``sysid`` addressed to wire system ``target``
        goes to as a peer copy: that system of the sender's network, or (``target`` 0 and
        ``broadcast``) every other vehicle of that network; never the MEC (254) or another network."""
        lay = NetworkLayout(self.n_vehicles, self.network_size)
        ids = lay.vehicles(lay.network_of(sysid))
        if target == 0:
            return [s for s in ids if s != sysid] if broadcast else []
        vid = ids.start + target - 1
        return [vid] if 1 <= target <= lay.size and vid in ids and vid != sysid else []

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


def gather_window_s(config: EmulatorConfig, latency: Latency) -> float:
    """How long the decider lets a batch fill under load: ``config.batch_window_s``, at most
    half the smallest modelled one-way delay (``fixed_s / speedup``), 0 without latency, so a
    datagram is still decided well before its release time."""
    if not config.latency_enabled:
        return 0.0
    smallest_s = min(latency.uplink.fixed_s, latency.downlink.fixed_s) / config.speedup
    return min(config.batch_window_s, 0.5 * smallest_s)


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
        self.fault = f"{base}/link/fault"  # JSON fault requests (faults.parse_fault_request)

        self._up: dict[int, str] = {}  # per-datagram lookups: each key string built once
        self._down: dict[int, str] = {}

    def up(self, sysid: int) -> str:
        key = self._up.get(sysid)
        if key is None:
            key = self._up[sysid] = f"{self.up_prefix}{sysid}"
        return key

    def down(self, sysid: int) -> str:
        key = self._down.get(sysid)
        if key is None:
            key = self._down[sysid] = f"{self.down_prefix}{sysid}"
        return key


def subscription_keys(prefix: str, config: EmulatorConfig) -> list[str]:
    """One wildcard when this process serves the whole run, else one key per own vehicle
    (a shard then receives nothing of the others' traffic)."""
    if config.shard[1] == 1:
        return [prefix + "*"]
    return [f"{prefix}{s}" for s in config.sysids]


def shard_label(config: EmulatorConfig) -> str | None:
    index, count = config.shard
    return None if count == 1 else f"{index + 1}/{count}"


@functools.lru_cache(maxsize=4096)  # one call per sample; a run has few keys
def sysid_of_key(key: str, prefix: str) -> int | None:
    tail = key[len(prefix):] if key.startswith(prefix) else ""
    return int(tail) if tail.isdigit() else None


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
