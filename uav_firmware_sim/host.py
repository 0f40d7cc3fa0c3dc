"""VehicleHost: many SimVehicles in one process on one selector loop (no threads per vehicle).

Also publishes each vehicle's ground truth on Zenoh ``swarm/<run>/truth/<id>`` as JSON (``id``: its sysid, or its run-wide id over several MAVLink networks, ``--vehicle-id-base``)
``{"sysid", "x_m", "y_m", "z_m", "t_s"}`` (sim seconds) when Zenoh endpoints are given.
Seeding: the spawn cells are ``missions.draws.spawn_agents`` (the batch engine's spawn: n
distinct free cells of run ``run`` of the spawn key (mode_index, n, tau, run), or of run 0
with n = count without one), vehicle i being agent ``index_base + i``; ``vehicle.draw_key``
= (seed, run, agent) keys the swarm brain's counter-based draws (docs/study.md,
"Determinism"). ``vehicle.rng`` (other apps) is ``Generator(PCG64(run_ss.spawn(count)[i]))``
with ``run_ss = SeedSequence(seed)`` (or injected), or with a spawn key
``SeedSequence(seed, spawn_key=key).spawn(n)[index_base + i]``; LEAK_D noise comes from a
child of that sequence, so ``vehicle.rng`` stays untouched for the brain.
"""

from __future__ import annotations

import json
import logging
import selectors
import threading
import time
from typing import Any, Callable, Sequence

import numpy as np

from missions.draws import spawn_agents

from .agent_batch import AgentBatch, warm_up
from .dialect import mavlink_module
from .vehicle import LinkUrl, SimClock, SimVehicle, UdpLink
from .vehicle.link import MAX_DATAGRAMS_PER_POLL
from .vehicle.vehicle import tick_many
from link_emulator.emulator.zenoh_io import zenoh_config  # one Zenoh config for every process

log = logging.getLogger(__name__)

AppFactory = Callable[[SimVehicle], Any]
TRUTH_KEEPALIVE_S = 1.0  # an unchanged truth record is still repeated this often (wall s; late subscribers)
# hosts of at least this many vehicles run their brain calls on the compiled kernels (numba loaded
# at start-up, 0.5-0.9 s, ~130 MB and the Trap memo): their batches are small (the emulator's latency spreads a
# round's frames), where the numpy path's per-call overhead is most of the brain's CPU
COMPILED_BRAIN_MIN_VEHICLES = 32


def compiled_brain_wanted(count: int, setting: bool | None = None) -> bool:
    """Whether a host of ``count`` vehicles runs the compiled brain: ``setting`` if given (the
    CLI's ``--compiled-brain on|off``), else ``count >= COMPILED_BRAIN_MIN_VEHICLES``; never
    without numba."""
    from .brain import _jit

    return _jit.AVAILABLE and (count >= COMPILED_BRAIN_MIN_VEHICLES if setting is None else bool(setting))


def spawn_points_m(mission, n_agents: int, seed: int, run: int = 0) -> np.ndarray:
    """Cell centres (n, 2) of the run's n distinct spawn cells (local metres): the batch
    engine's draw (``missions.draws.spawn_agents``)."""
    return mission.grid.center_m(spawn_agents(mission.spawn_cells, n_agents, seed, [run])[0])


def vehicle_seed_sequences(count: int, seed: int = 0, seed_sequence: np.random.SeedSequence | None = None,
                           spawn_key: Sequence[int] | None = None, index_base: int = 0) -> list:
    """Per-vehicle SeedSequences. With ``spawn_key`` = (mode_index, n, tau, run) (the ARCHITECTURE.md
    contract): vehicle i gets ``SeedSequence(seed, spawn_key=spawn_key).spawn(n)[index_base + i]``;
    else ``(seed_sequence or SeedSequence(seed)).spawn(count)[i]``."""
    if spawn_key is not None:
        key = tuple(int(k) for k in spawn_key)
        if len(key) != 4 or min(key) < 0:
            raise ValueError(f"spawn key must be 4 non-negative integers (mode_index, n, tau, run), got {spawn_key!r}")
        n = key[1]
        if not 0 <= index_base or index_base + count > n:
            raise ValueError(f"agents {index_base}..{index_base + count - 1} do not fit in n = {n} of the spawn key")
        return np.random.SeedSequence(seed, spawn_key=key).spawn(n)[index_base:index_base + count]
    run_ss = seed_sequence if seed_sequence is not None else np.random.SeedSequence(seed)
    return run_ss.spawn(count)


class VehicleHost:
    """Runs ``count`` vehicles with sysids ``sysid_base..`` until :meth:`stop`."""

    def __init__(self, mission, count: int, sysid_base: int = 1, connect: str | None = None,
                 connect_port_step: int = 1, gcs_port_base: int | None = None, speedup: float = 1.0,
                 seed: int = 0, run_id: str = "run", zenoh_connect: Sequence[str] = (),
                 zenoh_listen: Sequence[str] = (), autostart: bool = False, tick_hz: float = 20.0,
                 truth_hz: float = 5.0, app_factory: AppFactory | None = None, signing=None,
                 clock: SimClock | None = None, seed_sequence: np.random.SeedSequence | None = None,
                 start_positions_m: np.ndarray | None = None, gcs_host: str = "127.0.0.1",
                 leak_broadcast: bool = True, spawn_key: Sequence[int] | None = None,
                 spawn_index_base: int = 0, connect_ports: Sequence[int] | None = None,
                 vehicle_id_base: int | None = None, compiled_brain: bool | None = None) -> None:
        """``compiled_brain``: the brain's batched calls on the compiled kernels (same results),
        loaded here before any vehicle exists; None: for hosts of many vehicles with an app
        (:func:`compiled_brain_wanted`)."""
        if count < 1 or not 1 <= sysid_base <= 255 or sysid_base + count - 1 > 255:
            raise ValueError("sysids must fit in 1..255")
        if connect is None and gcs_port_base is None:
            raise ValueError("need a --connect URL or a --gcs-port-base")
        self.mission = mission
        self.run_id = run_id
        self.clock = clock or SimClock(speedup)
        self.tick_s = 1.0 / tick_hz
        self.truth_s = 1.0 / truth_hz if truth_hz > 0 else 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sel = selectors.DefaultSelector()
        self._signing = signing
        self.gates: list[Any] = []
        # (auto: only hosts with an app, which the brain is; warm_up runs once per mission and process)
        jit = compiled_brain_wanted(count, compiled_brain if app_factory is not None else False) and warm_up(mission)
        self.agent_batch = AgentBatch(jit=jit)
        mod = mavlink_module()
        children = vehicle_seed_sequences(count, seed, seed_sequence, spawn_key, spawn_index_base)
        run = int(spawn_key[3]) if spawn_key is not None else 0
        first = int(spawn_index_base) if spawn_key is not None else 0
        if start_positions_m is None:
            n_key = int(spawn_key[1]) if spawn_key is not None else count
            start_positions_m = spawn_points_m(mission, n_key, seed, run)[first:first + count]
        base_url = LinkUrl.parse(connect) if connect else None
        self.vehicles: list[SimVehicle] = []
        try:
            for i in range(count):
                sysid = sysid_base + i
                _, sensor_ss = children[i].spawn(2)
                start = np.asarray(start_positions_m, float)[i]
                gate = self._gate(sysid)
                links: dict[str, UdpLink] = {}
                if base_url is not None:
                    port = connect_ports[i] if connect_ports is not None else base_url.port + i * connect_port_step
                    url = base_url.with_port(int(port))
                    links["mec"] = UdpLink(f"sys{sysid}.mec", url, mod, sysid, 1, gate=gate)
                if gcs_port_base is not None:
                    url = LinkUrl("udpout", gcs_host, gcs_port_base + i)
                    links["gcs"] = UdpLink(f"sys{sysid}.gcs", url, mod, sysid, 1, gate=gate)
                v = SimVehicle(sysid, mission, self.clock, np.random.Generator(np.random.PCG64(children[i])), links,
                               start_m=start, sensor_rng=np.random.Generator(np.random.PCG64(sensor_ss)), gate=gate)
                v.leak_broadcast = bool(leak_broadcast)
                # the run-wide id in the truth keys: the sysid on one MAVLink network, else network * 250 + sysid
                v.vehicle_id = (sysid_base if vehicle_id_base is None else int(vehicle_id_base)) + i
                v.draw_key = (int(seed), run, first + i)  # the brain's keyed draws (agent = index in the run)
                v.publish_truth = lambda v=v: self._publish_truth((v,))  # lockstep: truth at once
                v.agent_batch = self.agent_batch  # the apps' brain calls, run together (agent_batch.py)
                if app_factory is not None:
                    v.app = app_factory(v)
                for link in links.values():
                    self._sel.register(link.sock, selectors.EVENT_READ, (v, link))
                if autostart:
                    v.arm()
                    v.takeoff()
                self.vehicles.append(v)
        except Exception:
            self.close()
            raise
        self._zenoh = None
        self._pubs: dict[int, Any] = {}
        self._truth_said: dict[int, tuple] = {}  # sysid -> ((position, round), wall s) of its last periodic record
        if zenoh_connect or zenoh_listen:
            try:
                self._open_zenoh(zenoh_connect, zenoh_listen)
            except Exception:
                self.close()
                raise

    def _gate(self, sysid: int):
        from . import signing as sg

        gate = sg.FrameGate(self._signing or sg.SigningConfig(), name=f"vehicle{sysid}")
        self.gates.append(gate)
        return gate

    def _open_zenoh(self, connect, listen) -> None:
        import zenoh

        self._zenoh = zenoh.open(zenoh_config(listen=listen, connect=connect, mode="peer"))
        for v in self.vehicles:
            self._pubs[v.sysid] = self._zenoh.declare_publisher(f"swarm/{self.run_id}/truth/{v.vehicle_id}")
        log.info("publishing ground truth on swarm/%s/truth/* (connect %s, listen %s)", self.run_id,
                 list(connect), list(listen))

    def truth(self, v: SimVehicle) -> dict:
        p = v.position3_m
        rec = {"sysid": v.vehicle_id, "x_m": float(p[0]), "y_m": float(p[1]), "z_m": float(p[2]),
               "t_s": round(self.clock.now_s(), 6)}
        if getattr(v, "truth_round", None) is not None:  # lockstep: the round this position belongs to
            rec["round"] = int(v.truth_round)
        return rec

    def _publish_truth(self, vehicles=None, wall_s: float | None = None) -> None:
        """Put each vehicle's truth record. ``vehicles`` given (lockstep): those, always. The
        periodic call (``wall_s`` given) skips a vehicle whose position and round are what its
        last record said, unless that record is ``TRUTH_KEEPALIVE_S`` old: its subscribers (the
        emulator's PER lookup, the MEC's evaluator) keep only the latest record and read no
        time from it, so they hold the same truth from far fewer records (most vehicles hover
        most of the time)."""
        periodic = wall_s is not None
        wall_s = self.clock.wall_s() if wall_s is None else wall_s
        for v in self.vehicles if vehicles is None else vehicles:
            pub = self._pubs.get(v.sysid)
            if pub is None:
                continue
            said = (v.position3_m.tolist(), getattr(v, "truth_round", None))
            last = self._truth_said.get(v.sysid)
            if periodic and last is not None and last[0] == said and wall_s - last[1] < TRUTH_KEEPALIVE_S:
                continue
            self._truth_said[v.sysid] = (said, wall_s)
            pub.put(json.dumps(self.truth(v)).encode())

    # -- loop --------------------------------------------------------------------------
    def run(self) -> None:
        """Serve until :meth:`stop` is called (from a signal handler or another thread)."""
        next_tick = next_truth = time.monotonic()
        while not self._stop.is_set():
            self.poll(min(max(0.0, next_tick - time.monotonic()), 0.2))
            now = time.monotonic()
            if now >= next_tick:
                self.tick()
                next_tick += self.tick_s
                if next_tick < now:
                    next_tick = now + self.tick_s
            if self._pubs and self.truth_s and now >= next_truth:
                self._publish_truth(wall_s=self.clock.wall_s())
                next_truth = now + self.truth_s

    def poll(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for datagrams and dispatch them one per vehicle link and
        pass, each pass followed by the brain calls it asked for at once (one pass of
        :meth:`run`; benchmarks drive it with a manual clock). A host that fell behind thus
        still batches: each agent's queued messages come in order, one per batch, instead of
        each settling its agent's call alone."""
        ready = [key.data for key, _ in self._sel.select(timeout_s)]
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            if not ready:
                break
            seen = {id(link) for _, link in ready}
            again = [(v, link) for v, link in ready if v.on_readable(link, 1)]
            # a burst (one datagram per vehicle, e.g. the MEC's round ticks) still arriving: links that
            # became readable meanwhile join this pass, so their brain calls share its batch
            for v, link in (key.data for key, _ in self._sel.select(0)):
                if id(link) not in seen and v.on_readable(link, 1):
                    again.append((v, link))
            self.agent_batch.flush()
            ready = again

    def tick(self) -> None:
        """One host tick of every vehicle, then the brain calls it asked for."""
        self._tick_all()
        self.agent_batch.flush()

    def _tick_all(self) -> None:
        """One host tick: every vehicle at the same clock reading (``vehicle.tick_many``)."""
        tick_many(self.vehicles, self.clock.wall_s(), self.clock.now_s(), self._tick_failed)

    @staticmethod
    def _tick_failed(v: SimVehicle) -> None:
        v.counters["tick_errors"] += 1
        log.exception("sys %d: tick failed", v.sysid)

    def stop(self) -> None:
        self._stop.set()

    def start_thread(self) -> threading.Thread:
        """Run the loop in a daemon thread (tests, embedding); :meth:`close` stops it."""
        self._thread = threading.Thread(target=self.run, name="vehicle-host", daemon=True)
        self._thread.start()
        return self._thread

    def close(self) -> None:
        """Stop, join the loop thread, close sockets and the Zenoh session."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        for v in getattr(self, "vehicles", []):
            for link in v.links.values():
                try:
                    self._sel.unregister(link.sock)
                except (KeyError, ValueError):
                    pass
                link.close()
        self._sel.close()
        if getattr(self, "_zenoh", None) is not None:
            for pub in self._pubs.values():
                pub.undeclare()
            self._zenoh.close()
            self._zenoh = None

    def counters(self) -> dict[str, int]:
        """Sum of all vehicles' counters."""
        total: dict[str, int] = {}
        for v in self.vehicles:
            for k, n in v.counters_summary().items():
                key = k.split(".", 1)[-1]
                total[key] = total.get(key, 0) + n
        for g in self.gates:
            for k, n in g.summary().items():
                total[f"gate.{k}"] = total.get(f"gate.{k}", 0) + n
        return total

    def __enter__(self) -> "VehicleHost":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
