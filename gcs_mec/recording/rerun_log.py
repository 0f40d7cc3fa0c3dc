"""The run's Rerun recording (``logs/<run>/run.rrd``, and a live viewer with ``--spawn`` /
``--connect``): map layers, vehicles, gbest, detours, every datagram through the link
emulator, per-round plots and a default blueprint (``rerun_blueprint``).

2-D entities live under ``world/`` in *map-screen metres*: ``u = x_m`` (east),
``v = north_edge_m - y_m`` (north up on screen, since Rerun's 2-D view has v pointing down).
One clock: timelines ``round`` (sequence) and ``sim_time`` (duration, sim seconds). The
emulator stamps its datagram records with its own clock (UNIX wall seconds for a real-time
run); the recorder maps them onto sim time from the (wall, sim) pairs it sees at every round
and event, so ``link/packets`` and ``world/drops`` share the rounds' timeline. Rerun's
automatic ``log_time`` timeline is turned off.

The recorder is self-sufficient: drop positions come from the vehicle positions it was given
for the round, per-round delivery and latency from the counters and the datagram records,
the leak-estimate error from the mission's leak. Entity paths: ``ENTITY_PATHS``.
"""

from __future__ import annotations

import functools
import logging
import time
from pathlib import Path
from typing import Callable

import numpy as np
import rerun as rr

from .rerun_blueprint import COLORS, DRAW_ORDER, ENTITY_PATHS, SERIES, blueprint, legend_markdown, nice_scale_m
from .rerun_sinks import ViewerOptions, compact_rrd, open_sinks

log = logging.getLogger(__name__)

__all__ = ["ENTITY_PATHS", "RunRecorder", "entity_paths", "per_rgba"]

_TRAIL = 200
_UNIX_S = 1e9  # packet stamps above this are UNIX wall seconds, below it already sim seconds


def _ui(points: float) -> float:
    """A radius in screen points (Rerun's negative radii), the same size at every zoom and map size."""
    return -abs(float(points))


def per_rgba(per: np.ndarray) -> np.ndarray:
    """PER in [0, 1] -> RGBA, yellow low -> red high; more opaque where more is lost."""
    p = np.clip(np.nan_to_num(per, nan=1.0), 0.0, 1.0)
    rgba = np.empty(p.shape + (4,), dtype=np.uint8)
    rgba[..., 0] = 255
    rgba[..., 1] = (220 * (1.0 - p)).astype(np.uint8)
    rgba[..., 2] = 30
    rgba[..., 3] = (50 + 150 * p).astype(np.uint8)
    return rgba


class _SimClock:
    """Maps the emulator's packet stamps onto sim time from (wall, sim) anchors."""

    def __init__(self, wall: Callable[[], float]):
        self.wall = wall
        self.walls: list[float] = []
        self.sims: list[float] = []
        self._rate: float | None = None  # rate() until the next anchor (asked once per datagram record)

    def anchor(self, sim_t_s: float, wall_s: float | None = None) -> None:
        self._rate = None
        w = self.wall() if wall_s is None else float(wall_s)
        if self.walls and w <= self.walls[-1]:
            self.sims[-1] = max(self.sims[-1], sim_t_s)
            return
        self.walls.append(w)
        self.sims.append(float(sim_t_s))

    def rate(self) -> float:
        """Sim seconds per wall second (the run's speed-up) over the last 20 anchors since the run
        started (anchors before the sim clock moved are left out); 1 until it has moved."""
        if self._rate is None:
            self._rate = self._rate_now()
        return self._rate

    def _rate_now(self) -> float:
        s = np.asarray(self.sims[-20:])
        w = np.asarray(self.walls[-20:])
        j = int(np.flatnonzero(s == s[0])[-1]) if len(s) else 0
        if len(s) < 2 or w[-1] <= w[j] or s[-1] <= s[j]:
            return 1.0
        return float((s[-1] - s[j]) / (w[-1] - w[j]))

    def sim_of(self, t_s: np.ndarray) -> np.ndarray:
        t = np.asarray(t_s, float)
        if not self.walls or not np.any(t > _UNIX_S):
            return t
        w, s = np.asarray(self.walls), np.asarray(self.sims)
        out = np.interp(t, w, s)
        if len(w) > 1 and w[-1] > w[0]:
            slope = (s[-1] - s[0]) / (w[-1] - w[0])
            late = t > w[-1]
            out[late] = s[-1] + (t[late] - w[-1]) * slope
        return np.where(t > _UNIX_S, out, t)


class _Trails:
    """The last ``_TRAIL`` map positions (u, v) of each vehicle, all in one array, and every trail
    as one Arrow list array for ``LineStrips2D``: the same strips (vehicles in first-seen order,
    oldest point first) as a list of per-vehicle arrays, which Rerun converts one strip at a time
    (at 1,000 vehicles that took ~25 ms a round by round 60, growing with the trails).

    Row ``i`` holds its trail in ``buf[i, start[i]:end[i]]`` within ``2 * _TRAIL`` places: a full
    row moves its last ``_TRAIL`` points to the front once every ``_TRAIL`` rounds."""

    def __init__(self) -> None:
        self.row: dict[int, int] = {}  # sysid -> row, first seen first
        self.buf = np.zeros((0, 2 * _TRAIL, 2))
        self.start = np.zeros(0, np.int64)
        self.end = np.zeros(0, np.int64)

    def add(self, sysids, uv: np.ndarray) -> None:
        """Append one point per vehicle (a sysid twice: its points in order)."""
        rows = np.fromiter((self.row.setdefault(int(s), len(self.row)) for s in sysids), np.int64, len(uv))
        if len(self.row) > len(self.buf):
            grow = max(len(self.row), 2 * len(self.buf)) - len(self.buf)
            self.buf = np.concatenate([self.buf, np.zeros((grow, 2 * _TRAIL, 2))])
            self.start, self.end = (np.concatenate([a, np.zeros(grow, np.int64)]) for a in (self.start, self.end))
        if len(np.unique(rows)) < len(rows):
            for r, p in zip(rows.tolist(), uv):
                self.add_rows(np.array([r]), p[None, :])
            return
        self.add_rows(rows, uv)

    def add_rows(self, rows: np.ndarray, uv: np.ndarray) -> None:
        full = rows[self.end[rows] == 2 * _TRAIL]
        if len(full):
            self.buf[full, :_TRAIL] = self.buf[full, _TRAIL:]
            self.start[full], self.end[full] = 0, _TRAIL
        self.buf[rows, self.end[rows]] = uv
        self.end[rows] += 1
        self.start[rows] = np.maximum(self.start[rows], self.end[rows] - _TRAIL)

    def strips(self):
        """Every trail as Rerun's ``LineStrip2D`` Arrow array (float32 points, as Rerun converts them)."""
        import pyarrow as pa
        from rerun.encodings import Vec2DBatch

        n = len(self.row)
        start, end = self.start[:n], self.end[:n]
        at = np.arange(2 * _TRAIL)
        pts = self.buf[:n][(at >= start[:, None]) & (at < end[:, None])]
        offsets = np.concatenate([[0], np.cumsum(end - start)]).astype(np.int32)
        return pa.ListArray.from_arrays(pa.array(offsets), Vec2DBatch(pts).as_arrow_array(), type=_strip_type())


@functools.lru_cache(maxsize=1)
def _strip_type():
    """The Arrow type Rerun gives a ``LineStrip2D`` batch, read off one it builds (public API only)."""
    from rerun.components import LineStrip2DBatch

    return LineStrip2DBatch([np.zeros((2, 2), np.float32)]).as_arrow_array().type


class RunRecorder:
    """Writes one run's recording to ``path`` (and live sinks); never raises on I/O."""

    def __init__(self, path: str | Path, mission, run_id: str, per: np.ndarray | None = None,
                 viewer: ViewerOptions | None = None, wall: Callable[[], float] = time.time, compact: bool = True):
        self.path = Path(path)
        self.grid = mission.grid
        self.leak_m = np.asarray(mission.config.leak.position_m, float)
        self.radius_m = float(mission.config.convergence.radius_m)
        self.top_m = float(self.grid.origin_m[1]) + float(self.grid.extent_m[1])  # north edge
        self.compact = compact
        self.rec = rr.RecordingStream("swarm_dt_sitl", recording_id=run_id)
        rr.set_log_time_enabled(False, recording=self.rec)
        ox, w = float(self.grid.origin_m[0]), float(self.grid.extent_m[0])
        self.sinks = open_sinks(self.rec, self.path, viewer,
                                blueprint(((ox, ox + w), (0.0, float(self.grid.extent_m[1])))))
        self.clock = _SimClock(wall)
        self._trails = _Trails()
        self._labels: tuple = ((), None)  # (sysids, their labels as an Arrow array): the same most rounds
        self._pos: dict[int, np.ndarray] = {}  # last position per sysid (drop points)
        self._detours: dict[int, tuple[np.ndarray, int]] = {}  # sysid -> (end point uv, clear-by round)
        self._pk: list[tuple] = []  # (t_s, round, text, level, dir, delivered, latency_s, sysid, xy)
        self._last: dict[str, float] = {}
        self.packets = 0
        self._round = 0
        self._static(mission, per)

    def _uv(self, xy_m) -> np.ndarray:
        a = np.asarray(xy_m, dtype=float).reshape(-1, 2)
        return np.stack([a[:, 0], self.top_m - a[:, 1]], axis=-1)

    def _image(self, entity: str, img: np.ndarray, order: str) -> None:
        g = self.grid
        self.rec.log(entity, rr.Image(img, draw_order=DRAW_ORDER[order]),
                     rr.Transform3D(translation=[float(g.origin_m[0]), 0.0, 0.0], scale=g.resolution_m), static=True)

    def _static(self, mission, per) -> None:
        occ = np.flipud(self.grid.occupied)  # image row 0 = north edge
        base = np.empty(occ.shape + (3,), np.uint8)
        base[:] = COLORS["free"]
        base[occ] = COLORS["obstacle"]
        self._image("world/map", base, "map")
        g = self.grid  # the map's frame in mission metres, for readers (the report) that undo the u/v flip
        self.rec.log("world/map", rr.AnyValues(origin_m=[float(v) for v in g.origin_m],
                                               extent_m=[float(v) for v in g.extent_m],
                                               radius_m=self.radius_m), static=True)
        if per is not None:
            self._image("world/per", per_rgba(np.flipud(per)), "per")
        obst = np.zeros(occ.shape + (4,), np.uint8)
        obst[occ] = (*COLORS["obstacle"], 255)
        self._image("world/obstacles", obst, "obstacles")
        self._scale_bar()
        pts = rr.Points2D
        self.rec.log("world/leak", pts(self._uv(self.leak_m), colors=[COLORS["leak"]], radii=_ui(7.0), labels=["leak"],
                                       draw_order=DRAW_ORDER["points"] + 2), static=True)
        self.rec.log("world/base_station", pts(self._uv(mission.config.base_station.position_m),
                                               colors=[COLORS["base_station"]], radii=_ui(6.0), labels=["BS"],
                                               show_labels=False, draw_order=DRAW_ORDER["points"]), static=True)
        self.rec.log("legend", rr.TextDocument(legend_markdown(self._scale_m, mission.config.motion.iteration_s),
                                               media_type="text/markdown"), static=True)
        for entity, (name, rgb) in SERIES.items():
            self.rec.log(entity, rr.SeriesLines(colors=[rgb], names=[name], widths=[2.0]), static=True)

    def _scale_bar(self) -> None:
        g = self.grid
        w, h = float(g.extent_m[0]), float(g.extent_m[1])
        self._scale_m = nice_scale_m(w)
        x0, v0 = float(g.origin_m[0]) + 0.04 * w, 0.96 * h
        tick = 0.012 * h
        strips = [[[x0, v0], [x0 + self._scale_m, v0]], [[x0, v0 - tick], [x0, v0 + tick]],
                  [[x0 + self._scale_m, v0 - tick], [x0 + self._scale_m, v0 + tick]]]
        self.rec.log("world/scale", rr.LineStrips2D(strips, radii=_ui(1.5), colors=[COLORS["scale"]],
                                                    labels=[f"{self._scale_m:g} m", "", ""],
                                                    draw_order=DRAW_ORDER["points"]), static=True)

    def _time(self, round_: int, sim_t_s: float, wall_s: float | None = None) -> None:
        self._round = int(round_)
        self.clock.anchor(sim_t_s, wall_s)
        self.rec.set_time("round", sequence=int(round_))
        self.rec.set_time("sim_time", duration=float(sim_t_s))

    def log_round(self, round_: int, sim_t_s: float, sysids, positions_m, converged, gbest_m=None,
                  estimate_m=None, counters: dict | None = None, wall_s: float | None = None) -> None:
        """Vehicles, trails, gbest, estimate, detour clearing and the per-round plots of one round;
        ``wall_s``: when the round ended, if it is logged later (the packets' sim-time anchor)."""
        try:
            self._time(round_, sim_t_s, wall_s)
            if len(sysids):
                self._vehicles(sysids, positions_m, converged)
            self._point("world/gbest", gbest_m, COLORS["gbest"], 5.5)
            self._point("world/leak_estimate", estimate_m, COLORS["estimate"], 5.5)
            self._plots(counters or {}, gbest_m, estimate_m)
        except Exception as exc:  # recording must never break the run
            log.warning("rerun log_round failed: %s", exc)

    def _vehicles(self, sysids, positions_m, converged) -> None:
        uv = self._uv(positions_m)
        conv = np.asarray(converged, dtype=bool).reshape(-1)
        colors = np.where(conv[:, None], [COLORS["vehicle_converged"]], [COLORS["vehicle"]]).astype(np.uint8)
        self.rec.log("world/vehicles", rr.Points2D(uv, radii=_ui(4.0), colors=colors, labels=self._labels_of(sysids),
                                                   show_labels=False, draw_order=DRAW_ORDER["points"]))
        xy = np.asarray(positions_m, float).reshape(-1, 2)
        self._trails.add(sysids, uv)
        for s, p, q in zip(sysids, uv, xy):
            s = int(s)
            self._pos[s] = q
            if self._detours:
                self._clear_flown_detour(s, p)
        self.rec.log("world/trails", rr.LineStrips2D(self._trails.strips(), radii=_ui(1.0),
                                                     colors=[COLORS["trail"]], draw_order=DRAW_ORDER["trails"]))

    def _labels_of(self, sysids):
        """The vehicles' labels (their sysids) as Rerun's text array, converted again only when they change."""
        key = tuple(int(s) for s in sysids)
        if self._labels[0] != key:
            from rerun.components import TextBatch

            self._labels = (key, TextBatch([str(s) for s in key]).as_arrow_array())
        return self._labels[1]

    def _clear_flown_detour(self, sysid: int, uv) -> None:
        d = self._detours.get(sysid)
        if d is None:
            return
        end, clear_by = d
        if self._round >= clear_by or float(np.hypot(*(np.asarray(uv) - end))) <= 1.5 * self.grid.resolution_m:
            self.rec.log(f"world/detours/{sysid}", rr.Clear(recursive=False))
            del self._detours[sysid]

    def _point(self, entity: str, xy_m, color, radius: float) -> None:
        if xy_m is not None and np.all(np.isfinite(xy_m)):
            self.rec.log(entity, rr.Points2D(self._uv(xy_m), radii=_ui(radius), colors=[color],
                                             draw_order=DRAW_ORDER["points"] + 1))

    def _scalar(self, entity: str, value) -> None:
        if value is not None and np.isfinite(value):
            self.rec.log(entity, rr.Scalars(float(value)))

    def _plots(self, counters: dict, gbest_m, estimate_m) -> None:
        if "conv_share" in counters:
            self._scalar("plots/converged/share_pct", 100.0 * float(counters["conv_share"]))
        for name, xy in (("estimate_m", estimate_m), ("gbest_m", gbest_m)):
            if xy is not None and np.all(np.isfinite(xy)):
                self._scalar(f"plots/leak_error/{name}", float(np.hypot(*(np.asarray(xy, float) - self.leak_m))))
        for leg in ("ul", "dl"):
            tx, ok = counters.get(f"{leg}_tx"), counters.get(f"{leg}_ok")
            if tx is None or ok is None:
                continue
            dtx, dok = float(tx) - self._last.get(f"{leg}_tx", 0.0), float(ok) - self._last.get(f"{leg}_ok", 0.0)
            self._last[f"{leg}_tx"], self._last[f"{leg}_ok"] = float(tx), float(ok)
            if dtx > 0:
                self._scalar(f"plots/delivery/{leg}_pct", 100.0 * min(max(dok / dtx, 0.0), 1.0))
        for leg, direction in (("ul", "up"), ("dl", "down")):
            lat = [r[6] for r in self._pk if r[4] == direction and r[5] and r[6] is not None]
            if lat:
                self._scalar(f"plots/latency/{leg}_ms", 1e3 * float(np.mean(lat)))
        for name, value in counters.items():
            self.rec.log(f"counters/{name}", rr.Scalars(float(value)))

    def log_detour(self, sysid: int, round_: int, sim_t_s: float, path_m) -> None:
        """The detour ``sysid`` starts flying (replaces its previous one); cleared once flown."""
        try:
            self._time(round_, sim_t_s)
            uv = self._uv(path_m)
            self.rec.log(f"world/detours/{sysid}", rr.LineStrips2D([uv], radii=_ui(2.0), colors=[COLORS["detour"]],
                                                                    draw_order=DRAW_ORDER["detours"]))
            self._detours[int(sysid)] = (uv[-1], int(round_) + len(uv) + 3)
        except Exception as exc:
            log.warning("rerun log_detour failed: %s", exc)

    def log_event(self, round_: int, sim_t_s: float, text: str, level: str = "INFO") -> None:
        try:
            self._time(round_, sim_t_s)
            self.rec.log("mec/events", rr.TextLog(text, level=level))
        except Exception as exc:
            log.warning("rerun log_event failed: %s", exc)

    def add_packet(self, rec: dict, round_: int, sender_xy_m=None) -> None:
        """Buffer one ``link/packets`` record (written in columns by :meth:`flush_packets`)."""
        get = rec.get
        self._pk.append(self._packet_row(get("t_s", 0.0), get("dir"), get("sysid"), get("peer"), get("msg", "?"),
                                         get("delivered", True), get("latency_s"), get("bytes", "?"), int(round_),
                                         sender_xy_m))
        self.packets += 1

    def add_packets(self, cols: dict, round_: int) -> None:
        """:meth:`add_packet` for a batch of records in columns (``link_emulator.emulator.packets``),
        no dict per record; the sender's position is the vehicle's last one."""
        row, rnd = self._packet_row, int(round_)
        self._pk.extend(row(t, d, s, p, msg, ok, lat, nb, rnd, None) for t, d, s, p, msg, ok, lat, nb in
                        zip(cols["t_s"], cols["dir"], cols["sysid"], cols["peer"], cols["msg"], cols["delivered"],
                            cols["latency_s"], cols["bytes"]))
        self.packets += cols["n"]

    def _packet_row(self, t_s, direction, sysid, peer, msg, delivered, lat, n_bytes, round_: int, sender_xy_m) -> tuple:
        """One buffered packet: (t_s, round, text, level, dir, delivered, latency_s, sysid, xy)."""
        delivered = bool(delivered)
        t_s = float(t_s or 0.0)
        if lat is not None and t_s > _UNIX_S:  # the emulator's wall-clock delay: shown in sim time, like every stamp
            lat = float(lat) * self.clock.rate()
        text = (f"{'?' if direction is None else direction:>4} sysid={sysid} peer={peer} {msg} "
                f"{'ok' if delivered else 'DROPPED'} latency={'-' if lat is None else f'{1e3 * float(lat):.1f} ms'} "
                f"{n_bytes} B")
        return (t_s, round_, text, "INFO" if delivered else "WARN", direction, delivered, lat, sysid, sender_xy_m)

    def flush_packets(self) -> None:
        """Write the buffered packet lines (``link/packets``) and drop points (``world/drops``) in columns."""
        rows, self._pk = self._pk, []
        if not rows:
            return
        try:
            t = self.clock.sim_of(np.array([r[0] for r in rows]))
            if self.clock.sims:
                t = np.maximum(t, self.clock.sims[0])  # traffic before the first round: at its start
            rnd = [r[1] for r in rows]
            self.rec.send_columns("link/packets", indexes=[rr.TimeColumn("sim_time", duration=t),
                                                           rr.TimeColumn("round", sequence=rnd)],
                                  columns=rr.TextLog.columns(text=[r[2] for r in rows], level=[r[3] for r in rows]))
            self._flush_drops(rows, t)
        except Exception as exc:
            log.warning("rerun packet flush failed: %s", exc)

    def _flush_drops(self, rows: list[tuple], t: np.ndarray) -> None:
        pos = self._pos
        keep, xy = [], []
        for i in [i for i, r in enumerate(rows) if not r[5]]:
            r = rows[i]
            p = r[8] if r[8] is not None else pos.get(int(r[7]) if r[7] is not None else -1)
            if p is not None:
                keep.append(i)
                xy.append(p)
        if not keep:
            return
        uv = self._uv(np.asarray(xy, float).reshape(len(xy), 2))
        self.rec.send_columns(
            "world/drops",
            indexes=[rr.TimeColumn("sim_time", duration=t[keep]), rr.TimeColumn("round", sequence=[rows[i][1] for i in keep])],
            columns=rr.Points2D.columns(positions=uv, radii=np.full(len(uv), -2.5, dtype=np.float32),
                                        colors=np.tile(np.array([*COLORS["drop"], 200], np.uint8), (len(uv), 1)),
                                        draw_order=np.full(len(uv), DRAW_ORDER["drops"], dtype=np.float32)),
        )

    def close(self) -> None:
        """Flush, close every sink, then compact the file's chunks."""
        self.flush_packets()
        try:
            self.rec.flush()
            self.rec.disconnect()
        except Exception as exc:
            log.warning("rerun close failed: %s", exc)
        if self.compact:
            compact_rrd(self.path)


def entity_paths(rrd_path: str | Path) -> set[str]:
    """Entity paths stored in an .rrd, read back with Rerun's own reader."""
    from rerun.chunk import RrdReader

    return {c.entity_path for c in RrdReader(str(rrd_path)).stream()}
