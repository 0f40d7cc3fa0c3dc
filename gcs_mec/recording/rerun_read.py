"""Read a run's ``run.rrd`` back with Rerun's own reader (``rerun.chunk.RrdReader``).

Used by the run report (``gcs_mec.report``) and the tests: entity rows on the ``round``
timeline, scalar series, the default blueprint's views, the timelines present.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

_INDEX = ("round", "sim_time")


def _reader(path):
    from rerun.chunk import RrdReader

    return RrdReader(str(path))


def entity_rows(path: str | Path, prefix: str | tuple[str, ...] = "/") -> dict[str, list[dict]]:
    """``{entity: [row, ...]}`` for every entity under ``prefix`` (or under any of several); a row
    maps column -> value (``round``, ``sim_time`` in seconds, ``Archetype:component``), static rows
    have no index. Chunks of other entities are never decoded (``/link/packets`` holds a row per
    datagram: a reader that does not need it saves most of the read)."""
    out: dict[str, list[dict]] = defaultdict(list)
    for chunk in _reader(path).stream():
        if not chunk.entity_path.startswith(prefix):
            continue
        rb = chunk.to_record_batch()
        cols = {}
        for name in rb.schema.names:
            if "RowId" in name:
                continue
            col = rb.column(name)
            if name == "sim_time":
                cols[name] = [None if v is None else v / 1e9 for v in col.cast("int64").to_pylist()]
            else:
                cols[name] = col.to_pylist()
        for i in range(rb.num_rows):
            out[chunk.entity_path].append({k: v[i] for k, v in cols.items()})
    for rows in out.values():
        rows.sort(key=lambda r: (r.get("round") is not None, r.get("round") or 0))
    return dict(out)


def scalar_series(rows: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """(rounds, values) of one ``Scalars`` entity's rows."""
    pts = [(r["round"], r["Scalars:scalars"][0]) for r in rows
           if r.get("round") is not None and r.get("Scalars:scalars")]
    if not pts:
        return np.zeros(0), np.zeros(0)
    a = np.asarray(pts, float)
    return a[:, 0], a[:, 1]


def timelines(path: str | Path) -> dict[str, set[str]]:
    """``{entity: {timeline names}}`` over the data chunks (static chunks give an empty set)."""
    out: dict[str, set[str]] = defaultdict(set)
    for chunk in _reader(path).stream():
        schema = chunk.to_record_batch().schema
        out[chunk.entity_path] |= {f.name for f in schema if (f.metadata or {}).get(b"rerun:kind") == b"index"}
    return dict(out)


def blueprint_views(path: str | Path) -> list[dict]:
    """The default blueprint's views: ``{"class", "name", "origin", "contents"}`` each."""
    reader = _reader(path)
    stores = reader.blueprints()
    if not stores:
        return []
    views: dict[str, dict] = defaultdict(dict)
    for chunk in reader.stream(store=stores[0]):
        ep = chunk.entity_path
        if not ep.startswith("/view/"):
            continue
        vid = ep.split("/")[2]
        rb = chunk.to_record_batch()
        for name, key in (("ViewBlueprint:class_identifier", "class"), ("ViewBlueprint:display_name", "name"),
                          ("ViewBlueprint:space_origin", "origin"), ("ViewContents:query", "contents")):
            if name in rb.schema.names:
                v = rb.column(name).to_pylist()[-1]
                views[vid][key] = v if key == "contents" else (v[0] if isinstance(v, list) else v)
    return [v for v in views.values() if "class" in v]
