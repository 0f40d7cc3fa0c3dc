"""The run's Rerun recording (``logs/<run>/run.rrd``): map layers, vehicles, gbest, detours,
every datagram through the link emulator, counters, and a default blueprint.

2-D entities live under ``world/`` in *map-screen metres*: ``u = x_m`` (east),
``v = north_edge_m - y_m`` (north up on screen, since Rerun's 2-D view has v pointing down).
Timelines: ``round`` (sequence, the coordination round) and ``sim_time`` (duration,
seconds of sim time). Entity paths are listed in ``ENTITY_PATHS`` and docs/sitl.md.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

log = logging.getLogger(__name__)

ENTITY_PATHS = {
    "world/map": "occupancy map (static image; white free, dark obstacle)",
    "world/per": "PER map (static RGBA image over the map; red high, yellow low PER)",
    "world/leak": "true leak source X (static)",
    "world/base_station": "base station (static)",
    "world/vehicles": "vehicle positions (ground truth from Zenoh), labelled by sysid, per round",
    "world/trails": "each vehicle's trail (line strips, last 200 rounds)",
    "world/gbest": "MEC gbest per round",
    "world/leak_estimate": "MEC multilateration estimate per round",
    "world/detours/<sysid>_<round>": "each planned detour path",
    "link/packets": "one text line per datagram through the emulator (dir, sysid, msg, delivered/dropped, latency)",
    "world/drops": "position of the sender of each dropped datagram (points)",
    "counters/<name>": "time series: ul_tx, ul_ok, dl_tx, dl_ok, conv_share, drops, detours, datagrams",
    "mec/events": "MEC events: joins, timeouts, assistance requests, upload outcomes",
}

_TRAIL = 200


def _per_rgba(per: np.ndarray) -> np.ndarray:
    """PER in [0, 1] -> RGBA (yellow low -> red high), semi-transparent."""
    p = np.clip(np.nan_to_num(per, nan=1.0), 0.0, 1.0)
    rgba = np.empty(p.shape + (4,), dtype=np.uint8)
    rgba[..., 0] = 255
    rgba[..., 1] = (230 * (1.0 - p)).astype(np.uint8)
    rgba[..., 2] = 40
    rgba[..., 3] = 110
    return rgba


def blueprint() -> rrb.Blueprint:
    """Default layout: the map on the left, counters and the packet log on the right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="/world", name="map (metres)"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/counters", name="counters"),
                rrb.TextLogView(origin="/link/packets", name="datagrams"),
                rrb.TextLogView(origin="/mec/events", name="MEC events"),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(state="expanded"),
        collapse_panels=False,
    )


class RunRecorder:
    """Writes one run's recording to ``path``; every method is cheap and never raises on I/O."""

    def __init__(self, path: str | Path, mission, run_id: str, per: np.ndarray | None = None):
        self.path = Path(path)
        self.grid = mission.grid
        self.top_m = float(self.grid.origin_m[1]) + float(self.grid.extent_m[1])  # north edge
        self.rec = rr.RecordingStream("swarm_dt_sitl", recording_id=run_id)
        self.rec.save(str(self.path), default_blueprint=blueprint())
        self._trails: dict[int, list] = {}
        self._pk_t, self._pk_r, self._pk_text, self._pk_level = [], [], [], []
        self._drop_xy: list = []
        self.packets = 0
        self._round = 0
        self._static(mission, per)

    def _uv(self, xy_m) -> np.ndarray:
        a = np.asarray(xy_m, dtype=float).reshape(-1, 2)
        return np.stack([a[:, 0], self.top_m - a[:, 1]], axis=-1)

    def _static(self, mission, per) -> None:
        g = self.grid
        res = g.resolution_m
        occ = np.flipud(g.occupied)  # image row 0 = north edge
        img = np.where(occ, 60, 235).astype(np.uint8)
        ox = float(g.origin_m[0])
        self.rec.log("world/map", rr.Image(img), rr.Transform3D(translation=[ox, 0.0, 0.0], scale=res), static=True)
        if per is not None:
            self.rec.log("world/per", rr.Image(_per_rgba(np.flipud(per))),
                         rr.Transform3D(translation=[ox, 0.0, 0.0], scale=res), static=True)
        self.rec.log("world/leak", rr.Points2D(self._uv(mission.config.leak.position_m), colors=[255, 0, 0],
                                               radii=4.0, labels=["leak X"]), static=True)
        self.rec.log("world/base_station", rr.Points2D(self._uv(mission.config.base_station.position_m),
                                                       colors=[0, 90, 255], radii=4.0, labels=["BS"]), static=True)

    def _time(self, round_: int, sim_t_s: float) -> None:
        self._round = int(round_)
        self.rec.set_time("round", sequence=int(round_))
        self.rec.set_time("sim_time", duration=float(sim_t_s))

    def log_round(self, round_: int, sim_t_s: float, sysids, positions_m, converged, gbest_m=None,
                  estimate_m=None, counters: dict | None = None) -> None:
        """Vehicles, trails, gbest, estimate and counters of one round."""
        try:
            self._time(round_, sim_t_s)
            if len(sysids):
                uv = self._uv(positions_m)
                conv = np.asarray(converged, dtype=bool)
                colors = np.where(conv[:, None], [[30, 200, 60]], [[20, 20, 220]]).astype(np.uint8)
                self.rec.log("world/vehicles", rr.Points2D(uv, radii=2.5, colors=colors,
                                                           labels=[str(s) for s in sysids]))
                for s, p in zip(sysids, uv):
                    tr = self._trails.setdefault(int(s), [])
                    tr.append(p)
                    del tr[:-_TRAIL]
                self.rec.log("world/trails", rr.LineStrips2D([np.asarray(t) for t in self._trails.values()],
                                                             radii=0.4, colors=[80, 80, 200]))
            if gbest_m is not None and np.all(np.isfinite(gbest_m)):
                self.rec.log("world/gbest", rr.Points2D(self._uv(gbest_m), radii=3.5, colors=[255, 140, 0],
                                                        labels=["gbest"]))
            if estimate_m is not None and np.all(np.isfinite(estimate_m)):
                self.rec.log("world/leak_estimate", rr.Points2D(self._uv(estimate_m), radii=3.0,
                                                                colors=[200, 0, 200], labels=["estimate"]))
            for name, value in (counters or {}).items():
                self.rec.log(f"counters/{name}", rr.Scalars(float(value)))
        except Exception as exc:  # recording must never break the run
            log.warning("rerun log_round failed: %s", exc)

    def log_detour(self, sysid: int, round_: int, sim_t_s: float, path_m) -> None:
        try:
            self._time(round_, sim_t_s)
            self.rec.log(f"world/detours/{sysid}_{round_}", rr.LineStrips2D([self._uv(path_m)], radii=0.8,
                                                                             colors=[255, 0, 200]))
        except Exception as exc:
            log.warning("rerun log_detour failed: %s", exc)

    def log_event(self, round_: int, sim_t_s: float, text: str, level: str = "INFO") -> None:
        try:
            self._time(round_, sim_t_s)
            self.rec.log("mec/events", rr.TextLog(text, level=level))
        except Exception as exc:
            log.warning("rerun log_event failed: %s", exc)

    def add_packet(self, rec: dict, round_: int, sender_xy_m=None) -> None:
        """Buffer one ``link/packets`` record (flushed in columns by :meth:`flush_packets`)."""
        delivered = bool(rec.get("delivered", True))
        lat = rec.get("latency_s")
        text = (f"{rec.get('dir', '?'):>4} sysid={rec.get('sysid')} peer={rec.get('peer')} {rec.get('msg', '?')} "
                f"{'ok' if delivered else 'DROPPED'} latency={'-' if lat is None else f'{1e3 * float(lat):.1f} ms'} "
                f"{rec.get('bytes', '?')} B")
        self._pk_t.append(float(rec.get("t_s", 0.0) or 0.0))
        self._pk_r.append(int(round_))
        self._pk_text.append(text)
        self._pk_level.append("INFO" if delivered else "WARN")
        if not delivered and sender_xy_m is not None:
            self._drop_xy.append((float(rec.get("t_s", 0.0) or 0.0), int(round_), sender_xy_m))
        self.packets += 1

    def flush_packets(self) -> None:
        """Write the buffered packet lines (``link/packets``) and drop points (``world/drops``) in columns."""
        try:
            if self._pk_text:
                self.rec.send_columns(
                    "link/packets",
                    indexes=[rr.TimeColumn("sim_time", duration=self._pk_t), rr.TimeColumn("round", sequence=self._pk_r)],
                    columns=rr.TextLog.columns(text=self._pk_text, level=self._pk_level),
                )
            if self._drop_xy:  # one row (one point) per dropped datagram, at its own time
                t, r, xy = zip(*self._drop_xy)
                uv = self._uv(np.asarray(xy, dtype=float).reshape(len(xy), 2))
                self.rec.send_columns(
                    "world/drops",
                    indexes=[rr.TimeColumn("sim_time", duration=list(t)), rr.TimeColumn("round", sequence=list(r))],
                    columns=rr.Points2D.columns(positions=uv, radii=np.full(len(uv), 1.5, dtype=np.float32),
                                                colors=np.tile(np.array([255, 0, 0, 255], np.uint8), (len(uv), 1))),
                )
        except Exception as exc:
            log.warning("rerun packet flush failed: %s", exc)
        self._pk_t, self._pk_r, self._pk_text, self._pk_level, self._drop_xy = [], [], [], [], []

    def close(self) -> None:
        self.flush_packets()
        try:
            self.rec.flush()
            self.rec.disconnect()
        except Exception as exc:
            log.warning("rerun close failed: %s", exc)


def entity_paths(rrd_path: str | Path) -> set[str]:
    """Entity paths stored in an .rrd, read back with Rerun's own reader."""
    from rerun.chunk import RrdReader

    return {c.entity_path for c in RrdReader(str(rrd_path)).stream()}
