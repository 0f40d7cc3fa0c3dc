"""The MEC on several MAVLink networks: one UDP endpoint per network, one swarm behind them.

Above 250 vehicles a run is split into networks of at most 250 (``NetworkLayout`` in
link_emulator.emulator.config, the way Skybrush runs 250 per network). Each network is a plain
MAVLink network: its vehicles have system ids 1..250, the MEC is 254 on it, and it has its own
MEC endpoint (a :class:`~gcs_mec.mec.endpoint.MavEndpoint`, own socket, parsers, address table,
signing gate and flood guard). :class:`NetworkEndpoints` is the boundary: it has the
endpoint's interface (``poll``, ``send``, ``stats``, ``addr_of``, ...) in run-wide vehicle ids
(vehicle ``vid`` = agent ``vid - 1`` of the batch engine), so the MEC's core (registry, rounds,
twins, lockstep ledger) keeps one swarm over every network. A frame coming in has its source
system rewritten to the vehicle id after the network's endpoint accepted it (gate, tap and flood
guard saw the wire frame); a frame going out gets the wire sysid as its ``target_system``.
One network is served by a bare MavEndpoint: nothing is translated.
"""

from __future__ import annotations

from typing import Callable

from link_emulator.emulator.config import NetworkLayout

from .endpoint import Addr, EndpointStats, MavEndpoint

__all__ = ["NetworkEndpoints"]


class _AddrOf:
    """``addr_of`` by vehicle id: where the vehicle was last heard, on its network."""

    def __init__(self, owner: "NetworkEndpoints"):
        self._o = owner

    def get(self, vid: int, default=None):
        o = self._o
        return o.endpoints[o.layout.network_of(vid)].addr_of.get(o.layout.wire_sysid(vid), default) \
            if o.layout.network_of(vid) < len(o.endpoints) else default

    def __contains__(self, vid) -> bool:
        return self.get(vid) is not None

    def __getitem__(self, vid: int) -> Addr:
        addr = self.get(vid)
        if addr is None:
            raise KeyError(vid)
        return addr


class NetworkEndpoints:
    """K MAVLink endpoints, one per network of ``layout``, seen as one endpoint in vehicle ids.

    ``make(network, tap)`` builds network ``network``'s MavEndpoint with the given traffic tap
    (the caller's tap, called with vehicle ids)."""

    def __init__(self, layout: NetworkLayout, make: Callable[[int, Callable | None], MavEndpoint],
                 tap: Callable | None = None):
        self.layout = layout
        self.endpoints: list[MavEndpoint] = []
        # memos of the (frozen, pure) layout's id maps, asked once or twice per frame
        self._vids: list[dict[int, int]] = [{} for _ in range(layout.count)]  # per network: wire sysid -> vehicle id
        self._wires: dict[int, tuple[int, int]] = {}  # vehicle id -> (network, wire sysid)
        try:
            for j in range(layout.count):
                self.endpoints.append(make(j, self._tap_of(j, tap)))
        except Exception:
            self.close()
            raise
        self.stats = EndpointStats()  # one set of counters, shared by every network's endpoint
        for ep in self.endpoints:
            ep.stats = self.stats
        self.addr_of = _AddrOf(self)
        self.rx_frames = [0] * len(self.endpoints)  # per network (summary.json's "networks")
        self.tx_frames = [0] * len(self.endpoints)

    def _vehicle_id(self, network: int, sysid: int) -> int:
        """``layout.vehicle_id``, memoised."""
        vids = self._vids[network]
        vid = vids.get(sysid)
        if vid is None:
            vid = vids[sysid] = self.layout.vehicle_id(network, sysid)
        return vid

    def _wire(self, vid: int) -> tuple[int, int]:
        """(``layout.network_of``, ``layout.wire_sysid``) of vehicle ``vid``, memoised."""
        hit = self._wires.get(vid)
        if hit is None:
            hit = self._wires[vid] = (self.layout.network_of(vid), self.layout.wire_sysid(vid))
        return hit

    def _tap_of(self, network: int, tap: Callable | None):
        if tap is None:
            return None
        vids, vehicle_id = self._vids[network], self._vehicle_id

        def tap_network(direction: str, sysid: int, raw: bytes, t: float) -> None:
            vid = vids.get(sysid)
            tap(direction, vehicle_id(network, sysid) if vid is None else vid, raw, t)

        return tap_network

    @property
    def address(self) -> Addr:
        """Network 0's address (the one ``--listen`` names)."""
        return self.endpoints[0].address

    @property
    def addresses(self) -> list[Addr]:
        return [ep.address for ep in self.endpoints]

    @property
    def flood(self):
        return self.endpoints[0].flood

    @property
    def gate(self):
        return self.endpoints[0].gate

    def poll(self, timeout_s: float) -> list[tuple[object, Addr]]:
        """Frames of every network, their source system rewritten to the vehicle id."""
        import select

        try:
            ready, _, _ = select.select([ep.sock for ep in self.endpoints], [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            return []
        out: list[tuple[object, Addr]] = []
        vehicle_id = self._vehicle_id
        for j, ep in enumerate(self.endpoints):
            if ep.sock not in ready:
                continue
            frames = ep.poll(0.0)
            vids = self._vids[j]
            for msg, _ in frames:
                header = msg._header  # pymavlink's MAVLink_header: the decoded wire header
                vid = vids.get(header.srcSystem)
                header.srcSystem = vehicle_id(j, header.srcSystem) if vid is None else vid
            self.rx_frames[j] += len(frames)
            out.extend(frames)
        return out

    def send(self, vid: int, msg) -> bool:
        """Send ``msg`` to vehicle ``vid`` on its network, addressed to its wire sysid."""
        j, wire = self._wire(vid)
        if j >= len(self.endpoints):
            return False
        if getattr(msg, "target_system", None) == vid:
            msg.target_system = wire
        ok = self.endpoints[j].send(wire, msg)
        self.tx_frames[j] += ok
        return ok

    def networks_summary(self) -> list[dict]:
        """Per network: its MEC port, the systems heard on it, the frames it took and sent."""
        return [{"network": j, "port": ep.address[1], "vehicles": len(self.layout.vehicles(j)),
                 "systems_heard": len(ep.addr_of), "rx_frames": self.rx_frames[j], "tx_frames": self.tx_frames[j]}
                for j, ep in enumerate(self.endpoints)]

    def close(self) -> None:
        for ep in self.endpoints:
            ep.close()

