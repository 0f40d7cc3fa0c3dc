"""Child processes of a SITL run: the link emulator and the vehicle hosts.

Every child is ``sys.executable -m <package> ...`` in one process group of its own (the
first child leads it), with stdout/stderr in ``logs/<run>/proc/<name>.log``. ``stop()``
sends SIGTERM to each child and to the group, waits, then SIGKILLs what is left: no
process survives the run (normal end, exception, Ctrl-C, SIGTERM).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from gcs_mec.mec.runtime import process_usage

log = logging.getLogger(__name__)


class ChildError(Exception):
    """A child process failed (name, exit status, last lines of its log)."""

    def __init__(self, name: str, returncode: int | None, tail: str):
        super().__init__(f"{name} exited with status {returncode}: {tail.strip().splitlines()[-1] if tail.strip() else 'no output'}")
        self.name = name
        self.returncode = returncode
        self.tail = tail


def read_ports_file(path: Path) -> tuple[dict[int, int], list[str]]:
    """The emulator's ``--ports-json``: {sysid: vehicle-facing UDP port} and its Zenoh listen
    locators (both bound by the OS)."""
    data = json.loads(Path(path).read_text())
    ports = {int(k): int(v) for k, v in data.items() if k.isdigit()}
    return ports, [str(x) for x in data.get("zenoh", [])]


def _zenoh_args(endpoints: list[str]) -> list[str]:
    return [a for e in endpoints for a in ("--zenoh-connect", e)]


def _loopback_first(locators: list[str]) -> str | None:
    return next((x for x in locators if "127.0.0.1" in x), locators[0] if locators else None)


def wait_tcp(port: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.02)
    return False


@dataclass(frozen=True)
class StackConfig:
    mission_path: Path
    run_id: str
    n_agents: int
    mode: str
    seed: int
    speedup: float
    mec_port: int
    proc_dir: Path
    mec_network_ports: tuple[int, ...] = ()  # MEC ports of MAVLink networks 1.. (above 250 vehicles; NetworkLayout)
    zenoh_port: int = 0  # the emulator's Zenoh listener; 0: a port from the OS, read back from its ports file
    mec_zenoh_port: int = 0  # the MEC's own Zenoh listener (ground truth comes straight from the hosts); 0: from the OS
    sysid_base: int = 1
    mode_index: int = 0
    tau: int = 0
    run: int = 0  # Monte Carlo run index R (spawn, brain draws and keyed fates, as batch row R)
    per: float | None = None
    no_latency: bool = False
    vehicles_per_host: int = 100
    tick_hz: float = 100.0
    truth_hz: float = 40.0
    extra_env: dict = field(default_factory=dict)
    mec_host: str = "127.0.0.1"  # where the emulator reaches the MEC (its --listen host unless a wildcard)
    profile: str | None = None  # rule profile the vehicle hosts apply to the mission (missions.profiles)
    secret_env: dict = field(default_factory=dict, repr=False)  # e.g. SWARM_SIGNING_KEY: vehicles' env only
    require_signing: bool = False
    emulator_args: tuple[str, ...] = ()  # extra link emulator flags (faults.FaultOptions: rate limits, blackouts)
    lockstep: bool = False  # emulator --lockstep (reliable control, release when decided); agents: no local clock
    orphan_timeout_s: float | None = None  # children stop this long after the MEC's lease (proc/mec.lease) went stale

    @property
    def lease_args(self) -> list[str]:
        """``--mec-lease FILE --orphan-timeout S`` for the children (docs/faults.md, "The MEC crashes")."""
        if self.orphan_timeout_s is None:
            return []
        return ["--mec-lease", str(self.proc_dir / "mec.lease"), "--orphan-timeout", repr(self.orphan_timeout_s)]

    @property
    def ports_file(self) -> Path:
        """The link emulator's {sysid: UDP port} (its vehicle-facing ports are bound by the OS)."""
        return self.proc_dir / "emulator_ports.json"

    @property
    def zenoh_endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.zenoh_port}"

    @property
    def mec_zenoh_endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.mec_zenoh_port}"


def spawn_key(cfg: StackConfig) -> str:
    """``--spawn-key`` of the vehicle hosts (mode_index, n, tau, run): n and run key the spawn
    cells and the brain's draws (docs/study.md, "Determinism")."""
    return f"{cfg.mode_index},{cfg.n_agents},{cfg.tau},{cfg.run}"


def host_slices(n_agents: int, per_host: int, sysid_base: int = 1) -> list[tuple[int, int, int]]:
    """(first agent, count, first wire sysid) of each vehicle host: ``per_host`` vehicles a host,
    never across a MAVLink network's border (link_emulator.emulator.config.NetworkLayout)."""
    from link_emulator.emulator.config import NetworkLayout

    lay = NetworkLayout(n_agents)
    if lay.count == 1:
        return [(f, min(per_host, n_agents - f), sysid_base + f) for f in range(0, n_agents, per_host)]
    out = []
    for net in range(lay.count):  # each network in equal hosts of at most per_host
        ids = lay.vehicles(net)
        k = -(-len(ids) // per_host)
        for i in range(k):
            lo, hi = ids.start + i * len(ids) // k, ids.start + (i + 1) * len(ids) // k
            out.append((lo - 1, hi - lo, lay.wire_sysid(lo)))
    return out


LOCKSTEP_LINK_SPEEDUP = 1000.0  # the emulator's delay divisor in lockstep
# the vehicles' clock speed-up in lockstep: it only paces the take-off (their clock is held at the MEC's
# round ticks from the first one on, so nothing after it depends on it)
LOCKSTEP_TAKEOFF_SPEEDUP = 50.0


class Orchestrator:
    """Starts and stops the run's children."""

    def __init__(self, cfg: StackConfig):
        self.cfg = cfg
        self.children: list[tuple[str, subprocess.Popen, object]] = []
        self.pgid: int | None = None
        self.vehicle_ports: dict[int, int] = {}
        self.exited_hosts: dict[str, int] = {}  # vehicle hosts that died: the MEC marks their vehicles lost
        self._unlinked: list[tuple[Path, int, int]] = []  # links files the hosts wait for (path, first, count)
        # Zenoh endpoints the children connect to: known once the emulator / the MEC's bus listen
        self.zenoh_endpoint: str | None = cfg.zenoh_endpoint if cfg.zenoh_port else None
        self.mec_zenoh_endpoint: str | None = cfg.mec_zenoh_endpoint if cfg.mec_zenoh_port else None
        cfg.proc_dir.mkdir(parents=True, exist_ok=True)

    def _spawn(self, name: str, argv: list[str], env: dict | None = None) -> subprocess.Popen:
        logf = open(self.cfg.proc_dir / f"{name}.log", "wb")
        full_env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
        proc = subprocess.Popen([sys.executable, "-m", *argv], stdout=logf, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=full_env,
                                process_group=0 if self.pgid is None else self.pgid)
        if self.pgid is None:
            self.pgid = proc.pid
        self.children.append((name, proc, logf))
        log.info("started %s (pid %d): %s", name, proc.pid, " ".join(argv))
        return proc

    def start(self, wait: bool = True, ready_timeout_s: float = 30.0) -> None:
        c = self.cfg
        em = ["link_emulator", "--mission", str(c.mission_path), "--run-id", c.run_id, "--vehicles", str(c.n_agents),
              "--sysid-base", str(c.sysid_base), "--vehicle-port-base", "0", "--ports-json", str(c.ports_file),
              "--mec", f"{c.mec_host}:{c.mec_port}", "--zenoh-listen", c.zenoh_endpoint, "--seed", str(c.seed),
              "--run", str(c.run),
              # lockstep: latency only orders datagrams (rounds wait until settled), so it costs no wall time
              "--speedup", repr(max(c.speedup, LOCKSTEP_LINK_SPEEDUP) if c.lockstep else c.speedup), "--stats-json",
              str(c.proc_dir.parent / "link_stats.json"), *c.lease_args]
        if c.mec_network_ports:
            em += ["--mec-networks", ",".join(map(str, c.mec_network_ports))]
        if c.per is not None:
            em += ["--per", repr(c.per)]
        if c.no_latency:
            em.append("--no-latency")
        em += list(c.emulator_args)
        if c.lockstep:
            em += ["--lockstep", "--packet-batch-ms", "2"]  # reliable control; release and records when decided
        self._spawn("link_emulator", em)
        if wait:
            self.wait_emulator(ready_timeout_s)

    def wait_emulator(self, timeout_s: float = 30.0) -> None:
        """Until the emulator's Zenoh listener accepts connections (ChildError if it died or timed out)."""
        c = self.cfg
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.check()
            if c.ports_file.is_file() and self.read_ports() and (not c.zenoh_port or wait_tcp(c.zenoh_port, 0.2)):
                return
            time.sleep(0.02)
        raise ChildError("link_emulator", None, f"Zenoh endpoint or UDP ports not up in {timeout_s:g} s")

    def read_ports(self) -> bool:
        """Vehicle UDP ports and the emulator's Zenoh endpoint from its ports file (True once known)."""
        self.vehicle_ports, locators = read_ports_file(self.cfg.ports_file)
        if self.zenoh_endpoint is None:
            self.zenoh_endpoint = _loopback_first(locators)
        return self.zenoh_endpoint is not None

    def start_vehicles(self, links_later: bool = False) -> None:
        """Start the vehicle hosts. ``links_later``: at once, before the emulator's ports and the
        MEC's Zenoh endpoint are known; each host loads its modules and mission (~1 s), then waits
        for its links file (``--links-file proc/<host>.links.json``), which :meth:`send_links`
        writes. The file stays: a host restarted with its own command line reads it at once."""
        c = self.cfg
        env = {**c.extra_env, **c.secret_env}
        per_host = max(1, c.vehicles_per_host)
        if not links_later and not self.vehicle_ports:
            self.wait_emulator()
        for j, (first, count, sysid) in enumerate(host_slices(c.n_agents, per_host, c.sysid_base)):
            argv = ["uav_firmware_sim", "--mission", str(c.mission_path), "--count", str(count),
                    "--sysid-base", str(sysid), "--vehicle-id-base", str(c.sysid_base + first),
                    "--speedup", repr(max(c.speedup, LOCKSTEP_TAKEOFF_SPEEDUP) if c.lockstep else c.speedup),
                    "--seed", str(c.seed), "--spawn-key", spawn_key(c),
                    "--spawn-index-base", str(first), "--no-leak-broadcast", "--run-id", c.run_id,
                    "--tick-hz", repr(c.tick_hz), "--truth-hz", repr(c.truth_hz),
                    "--brain", "--brain-mode", c.mode, "--swarm-agents", str(c.n_agents),
                    "--swarm-sysid-base", str(c.sysid_base), *(["--require-signing"] if c.require_signing else []), *c.lease_args,
                    *(["--lockstep"] if c.lockstep else []), *(["--profile", c.profile] if c.profile else [])]
            if links_later:
                path = c.proc_dir / f"vehicles_{j}.links.json"
                path.unlink(missing_ok=True)
                self._spawn(f"vehicles_{j}", [*argv, "--links-file", str(path)], env)
                self._unlinked.append((path, first, count))
            else:
                links = self._links(first, count)
                self._spawn(f"vehicles_{j}", [*argv, "--connect", links["connect"], "--connect-ports",
                                              links["connect_ports"], *_zenoh_args(links["zenoh_connect"])], env)

    def _links(self, first: int, count: int) -> dict:
        """A host's link flags: the emulator's UDP ports of its vehicles and the Zenoh endpoints."""
        c = self.cfg
        ports = [self.vehicle_ports[c.sysid_base + first + i] for i in range(count)]
        return {"connect": f"udpout:127.0.0.1:{ports[0]}", "connect_ports": ",".join(map(str, ports)),
                "zenoh_connect": [e for e in (self.zenoh_endpoint, self.mec_zenoh_endpoint) if e]}

    def send_links(self) -> None:
        """Write the links file of each host started with ``links_later`` (atomic rename); call
        once the emulator is up and ``mec_zenoh_endpoint`` is set."""
        if self._unlinked and not self.vehicle_ports:
            self.wait_emulator()
        for path, first, count in self._unlinked:
            staged = path.with_suffix(".tmp")
            staged.write_text(json.dumps(self._links(first, count)) + "\n")
            os.replace(staged, path)
        self._unlinked = []

    def check(self) -> None:
        """Raise :class:`ChildError` if the emulator, or every vehicle host, has exited.

        A vehicle host that dies (crash, ``kill -9``) is logged once and tolerated: the MEC
        marks its vehicles lost after its heartbeat time-out and flies on with the others
        (docs/faults.md)."""
        hosts = [c for c in self.children if c[0].startswith("vehicles_")]
        for name, proc, _ in self.children:
            rc = proc.poll()
            if rc is None:
                continue
            if not name.startswith("vehicles_"):
                raise ChildError(name, rc, self.tail(name))
            if name not in self.exited_hosts:
                self.exited_hosts[name] = rc
                log.warning("vehicle host %s (pid %d) exited with %s; its vehicles will time out", name, proc.pid, rc)
        if hosts and len(self.exited_hosts) == len(hosts):
            name, proc, _ = hosts[-1]
            raise ChildError(name, proc.poll(), "every vehicle host has exited: " + self.tail(name))

    def tail(self, name: str, n_bytes: int = 2000) -> str:
        try:
            data = (self.cfg.proc_dir / f"{name}.log").read_bytes()
        except OSError:
            return ""
        return data[-n_bytes:].decode("utf-8", "replace")

    def pids(self) -> dict[str, int]:
        return {name: proc.pid for name, proc, _ in self.children}

    def resource_usage(self) -> dict[str, dict]:
        """CPU seconds, CPU share of the process lifetime and RSS of the MEC and each live child (psutil)."""
        import psutil

        out = {"mec": process_usage()}
        for name, proc, _ in self.children:
            try:
                out[name] = process_usage(proc.pid)
            except (psutil.Error, OSError):
                out[name] = {"pid": proc.pid, "exited": proc.poll()}
        return out

    def stop(self, grace_s: float = 5.0) -> None:
        """SIGTERM every child (and the group), wait ``grace_s``, then SIGKILL the rest."""
        for _, proc, _ in self.children:
            if proc.poll() is None:
                try:
                    proc.send_signal(signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace_s
        for _, proc, _ in self.children:
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for name, proc, _ in self.children:
            if proc.poll() is None:
                log.warning("%s (pid %d) ignored SIGTERM; killing", name, proc.pid)
                try:
                    proc.kill()
                except ProcessLookupError:
                    pass
                try:
                    proc.wait(timeout=2.0)
                except subprocess.TimeoutExpired:
                    pass
        if self.pgid is not None:
            try:
                os.killpg(self.pgid, signal.SIGKILL)  # stragglers forked by children, if any
            except (ProcessLookupError, PermissionError):
                pass
        for _, _, logf in self.children:
            try:
                logf.close()
            except OSError:
                pass
