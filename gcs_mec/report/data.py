"""What a run report shows, read from the run folder's own files.

``run.rrd`` (read back with Rerun's reader) gives the map layers, the tracks, the detours
and the per-round plots; ``summary.json`` the headline; ``rounds.jsonl`` (a ``--swarm`` run)
the per-round share and UL/DL counts when there is no recording (``--no-rerun``).
Positions are converted back from the recording's map-screen metres (v = north edge - y)
to mission metres.
"""

from __future__ import annotations

import json
import logging
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


class ReportError(ValueError):
    """The folder holds nothing a report can be drawn from."""


@dataclass
class RunData:
    run_dir: Path
    summary: dict
    source: str = ""  # what the figures were read from
    base_rgb: np.ndarray | None = None  # map image, row 0 = north edge
    per_rgba: np.ndarray | None = None
    extent_m: tuple[float, float, float, float] | None = None  # x0, x1, y0, y1
    leak_m: np.ndarray | None = None
    radius_m: float | None = None  # convergence radius
    base_station_m: np.ndarray | None = None
    tracks: dict[int, np.ndarray] = field(default_factory=dict)  # sysid -> (rounds, 2) positions
    detours: list[tuple[int, int, np.ndarray]] = field(default_factory=list)  # (sysid, round, path)
    gbest_m: np.ndarray | None = None  # last gbest
    estimate_m: np.ndarray | None = None  # last leak estimate
    series: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # name -> (rounds, values)


SERIES_ENTITIES = {
    "converged_pct": "/plots/converged/share_pct", "estimate_err_m": "/plots/leak_error/estimate_m",
    "gbest_err_m": "/plots/leak_error/gbest_m", "ul_pct": "/plots/delivery/ul_pct",
    "dl_pct": "/plots/delivery/dl_pct", "ul_ms": "/plots/latency/ul_ms", "dl_ms": "/plots/latency/dl_ms",
}


# what the report draws (the per-datagram /link/packets and /world/drops are never decoded)
READ_ENTITIES = ("/world/map", "/world/per", "/world/leak", "/world/base_station", "/world/gbest", "/world/vehicles",
                 "/world/detours/", "/plots/")


def load_run(run_dir: str | Path) -> RunData:
    """Everything the report needs from ``run_dir``; :class:`ReportError` when nothing is usable."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ReportError(f"{run_dir}: not a run folder")
    summary = {}
    if (run_dir / "summary.json").exists():
        try:
            summary = json.loads((run_dir / "summary.json").read_text())
        except ValueError as exc:
            raise ReportError(f"{run_dir / 'summary.json'}: not JSON ({exc})") from None
    data = RunData(run_dir, summary)
    rrd = run_dir / "run.rrd"
    if rrd.exists():
        _from_rrd(data, rrd)
        data.source = "run.rrd"
    elif (run_dir / "rounds.jsonl").exists():
        _from_rounds(data, run_dir / "rounds.jsonl")
        data.source = "rounds.jsonl"
    else:
        raise ReportError(f"{run_dir}: no run.rrd and no rounds.jsonl")
    return data


def _image(row: dict) -> np.ndarray:
    fmt = row["Image:format"][0]
    buf = np.frombuffer(bytes(row["Image:buffer"][0]), np.uint8)
    return buf.reshape(fmt["height"], fmt["width"], -1)


def _from_rrd(data: RunData, rrd: Path) -> None:
    from gcs_mec.recording.rerun_read import entity_rows, scalar_series

    try:
        rows = entity_rows(rrd, READ_ENTITIES)
    except Exception as exc:  # noqa: BLE001 - a truncated or foreign file
        raise ReportError(f"{rrd}: cannot read the recording ({exc})") from None
    geo = next((r for r in rows.get("/world/map", []) if "origin_m" in str(r.keys())), None)
    if geo is None:
        raise ReportError(f"{rrd}: no /world/map frame (recorded by an older version?)")
    origin = np.asarray(_any(geo, "origin_m"), float)
    extent = np.asarray(_any(geo, "extent_m"), float)
    top = origin[1] + extent[1]
    try:
        data.radius_m = float(np.ravel(_any(geo, "radius_m"))[0])
    except (KeyError, IndexError, TypeError, ValueError):
        data.radius_m = None
    data.extent_m = (origin[0], origin[0] + extent[0], origin[1], top)
    img_rows = {e: next((r for r in rows.get(e, []) if "Image:buffer" in r), None) for e in ("/world/map", "/world/per")}
    data.base_rgb = _image(img_rows["/world/map"]) if img_rows["/world/map"] else None
    data.per_rgba = _image(img_rows["/world/per"]) if img_rows["/world/per"] else None

    def xy(uv) -> np.ndarray:
        a = np.asarray(uv, float).reshape(-1, 2)
        return np.stack([a[:, 0], top - a[:, 1]], axis=-1)

    data.leak_m = _last_point(rows.get("/world/leak"), xy)
    data.base_station_m = _last_point(rows.get("/world/base_station"), xy)
    data.gbest_m = _last_point(rows.get("/world/gbest"), xy)
    data.estimate_m = _last_point(rows.get("/world/leak_estimate"), xy)
    tracks: dict[int, list] = defaultdict(list)
    for r in rows.get("/world/vehicles", []):
        for label, p in zip(r.get("Points2D:labels") or [], xy(r.get("Points2D:positions") or [])):
            tracks[int(label)].append(p)
    data.tracks = {s: np.asarray(v) for s, v in sorted(tracks.items())}
    for ent, rs in rows.items():
        if ent.startswith("/world/detours/"):
            sysid = int(ent.rsplit("/", 1)[1].split("_")[0])
            for r in rs:
                for strip in r.get("LineStrips2D:strips") or []:
                    data.detours.append((sysid, int(r.get("round") or 0), xy(strip)))
    for name, ent in SERIES_ENTITIES.items():
        k, v = scalar_series(rows.get(ent, []))
        if len(k):
            data.series[name] = (k, v)


def _any(row: dict, name: str):
    for k, v in row.items():
        if k.endswith(name):
            return v
    raise KeyError(name)


def _last_point(rows, xy):
    pts = [r["Points2D:positions"] for r in rows or [] if r.get("Points2D:positions")]
    return xy(pts[-1])[0] if pts else None


def _from_rounds(data: RunData, path: Path) -> None:
    """Per-round share and UL/DL delivery from the coordinator's per-round status lines."""
    recs = []
    for line in path.read_text().splitlines():
        try:
            recs.append(json.loads(line))
        except ValueError:
            log.warning("%s: skipped a line that is not JSON", path)
    if not recs:
        raise ReportError(f"{path}: empty")
    k = np.array([r["round"] for r in recs], float)
    data.series["converged_pct"] = (k, 100.0 * np.array([r.get("share", np.nan) for r in recs], float))
    for leg in ("ul", "dl"):
        tx = np.diff(np.array([0] + [r.get(f"{leg}_tx", 0) for r in recs], float))
        ok = np.diff(np.array([0] + [r.get(f"{leg}_ok", 0) for r in recs], float))
        sel = tx > 0
        data.series[f"{leg}_pct"] = (k[sel], 100.0 * np.clip(ok[sel] / tx[sel], 0, 1))
