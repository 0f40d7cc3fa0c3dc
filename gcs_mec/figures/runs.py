"""Reading a sweep's ``runs.csv`` into columns of numpy arrays (no pandas).

A runs table is a ``dict[str, ndarray]`` of equal-length columns. Every function in
this package also accepts a list of row dicts or a numpy structured array.
"""

from __future__ import annotations

import csv
import json
import logging
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

log = logging.getLogger(__name__)

INT_COLUMNS = ("n_agents", "tau", "run", "seed", "iterations", "moves", "ul_tx", "dl_tx", "ul_ok", "dl_ok", "detours")
FLOAT_COLUMNS = ("conv_fraction", "estimate_error_m", "wall_s")
BOOL_COLUMNS = ("converged",)
STR_COLUMNS = ("mode",)
REQUIRED_COLUMNS = STR_COLUMNS + ("n_agents", "tau", "run", "seed") + BOOL_COLUMNS + (
    "iterations", "moves", "ul_tx", "dl_tx", "ul_ok", "dl_ok", "conv_fraction", "estimate_error_m", "detours", "wall_s",
)
_TRUE = {"1", "true", "t", "yes", "y"}
_FALSE = {"0", "false", "f", "no", "n"}

Columns = dict[str, np.ndarray]


class RunsTableError(ValueError):
    """A missing or malformed runs table; ``str()`` is one line."""


def _to_bool(v: Any) -> bool:
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, float, np.integer, np.floating)):
        return bool(v)
    s = str(v).strip().lower()
    if s in _TRUE:
        return True
    if s in _FALSE:
        return False
    raise ValueError(f"not a boolean: {v!r}")


def _to_float(v: Any) -> float:
    if v is None or (isinstance(v, str) and v.strip().lower() in ("", "nan", "none", "null")):
        return float("nan")
    return float(v)


def _to_int(v: Any) -> int:
    if isinstance(v, str):
        v = v.strip()
        f = float(v)
    else:
        f = float(v)
    if f != int(f):
        raise ValueError(f"not an integer: {v!r}")
    return int(f)


def _convert(name: str, values: Sequence[Any], where: str) -> np.ndarray:
    conv = {**{c: _to_int for c in INT_COLUMNS}, **{c: _to_float for c in FLOAT_COLUMNS},
            **{c: _to_bool for c in BOOL_COLUMNS}}.get(name)
    if conv is None:
        return np.asarray([str(v).strip() for v in values])
    out = []
    for i, v in enumerate(values):
        try:
            out.append(conv(v))
        except (TypeError, ValueError):
            raise RunsTableError(f"{where}: column {name!r}, row {i + 1}: bad value {v!r}") from None
    dtype = {_to_int: np.int64, _to_float: float, _to_bool: bool}[conv]
    return np.asarray(out, dtype=dtype)


def as_columns(rows: Any, where: str = "runs table") -> Columns:
    """Normalise a runs table (column dict, list of row dicts, structured array) to columns."""
    if isinstance(rows, np.ndarray) and rows.dtype.names:
        raw = {n: rows[n].tolist() for n in rows.dtype.names}
    elif isinstance(rows, Mapping):
        raw = {k: list(np.asarray(v).tolist()) for k, v in rows.items()}
    else:
        rows = list(rows)
        names = list(rows[0].keys()) if rows else list(REQUIRED_COLUMNS)
        raw = {n: [r.get(n) for r in rows] for n in names}
    missing = [c for c in REQUIRED_COLUMNS if c not in raw]
    if missing:
        raise RunsTableError(f"{where}: missing column(s) {', '.join(missing)}")
    lengths = {len(v) for v in raw.values()}
    if len(lengths) > 1:
        raise RunsTableError(f"{where}: columns of unequal length")
    return {k: _convert(k, v, where) for k, v in raw.items()}


def load_runs(path: str | Path) -> Columns:
    """Read ``runs.csv`` (a header line, then one row per run) into columns."""
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            if not reader.fieldnames:
                raise RunsTableError(f"{path}: empty file, expected a CSV header")
            rows = list(reader)
    except FileNotFoundError:
        raise RunsTableError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise RunsTableError(f"{path}: unreadable ({exc})") from None
    header = [h.strip() for h in reader.fieldnames]
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise RunsTableError(f"{path}: missing column(s) {', '.join(missing)}")
    bad = [i for i, r in enumerate(rows) if None in r or any(v is None for v in r.values())]
    if bad == [len(rows) - 1]:  # a torn last line of an interrupted sweep
        log.warning("%s: ignoring the incomplete last line %d", path, len(rows) + 1)
        rows = rows[:-1]
    elif bad:
        raise RunsTableError(f"{path}: row {bad[0] + 2} has the wrong number of fields")
    raw = {h: [r[k] for r in rows] for k, h in zip(reader.fieldnames, header)}
    cols = {k: _convert(k, v, str(path)) for k, v in raw.items()}
    log.info("read %d runs from %s", len(rows), path)
    return cols


def load_sweep_meta(path: str | Path) -> dict:
    """``sweep.json`` as a dict ({} when absent); a broken file is a :class:`RunsTableError`."""
    path = Path(path)
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise RunsTableError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise RunsTableError(f"{path}: expected a JSON object")
    return data


def select(cols: Columns, **eq: Any) -> Columns:
    """Rows where every given column equals the given value."""
    n = len(cols["mode"])
    mask = np.ones(n, dtype=bool)
    for k, v in eq.items():
        mask &= cols[k] == v
    return {k: v[mask] for k, v in cols.items()}


def n_rows(cols: Columns) -> int:
    return int(len(cols["mode"]))
