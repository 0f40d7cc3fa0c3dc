"""The one mission loader every package uses: TOML -> validated :class:`Mission`."""

from __future__ import annotations

import difflib
import tomllib
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ValidationError

from .errors import MissionError
from .grid import OccupancyGrid
from .mapfile import load_map_yaml
from .schema import MissionConfig

MISSIONS_DIR = Path(__file__).resolve().parent


@dataclass(frozen=True, eq=False)
class Mission:
    """A validated mission: its config, its occupancy grid and where it came from."""

    path: Path
    config: MissionConfig
    grid: OccupancyGrid

    @property
    def name(self) -> str:
        return self.config.mission.name

    @cached_property
    def leak_cell(self) -> np.ndarray:
        return self.grid.cell_of(np.asarray(self.config.leak.position_m))

    @cached_property
    def base_station_cell(self) -> np.ndarray:
        return self.grid.cell_of(np.asarray(self.config.base_station.position_m))

    @cached_property
    def spawn_cells(self) -> np.ndarray:
        """Free cells ``(K, 2)`` (x, y) inside the spawn box; agents start on draws from these."""
        return spawn_cells(self.grid, self.config.spawn.min_m, self.config.spawn.max_m)

    @property
    def v_max_cells(self) -> float:
        return self.config.motion.v_max_m_per_iter / self.grid.resolution_m


def _model_at(loc: tuple) -> type[BaseModel] | None:
    """The schema class that holds the key at ``loc`` (``None`` when not a table)."""
    model: type[BaseModel] | None = MissionConfig
    for part in loc[:-1]:
        if model is None or not isinstance(part, str) or part not in model.model_fields:
            return None
        ann = model.model_fields[part].annotation
        model = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
    return model


def _field_name(loc: tuple) -> str:
    """``leak.position_m[0]``: keep the table/key path and tuple indices, drop union tags."""
    out = ""
    model: type[BaseModel] | None = MissionConfig
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
            model = None
            continue
        if model is None and out:
            break  # below a plain field: a union branch tag such as "int" or "literal['n-2']"
        out += ("." if out else "") + str(part)
        if model is not None and part in model.model_fields:
            ann = model.model_fields[part].annotation
            model = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
        else:
            model = None
    return out


def _got(err: dict) -> str:
    inp = err.get("input")
    return "" if isinstance(inp, (dict, list, tuple)) or "input" not in err else f", got {inp!r}"


def _describe(err: dict, data: dict) -> str:
    """One readable clause for a pydantic error."""
    kind = err.get("type", "")
    ctx = err.get("ctx") or {}
    loc = err.get("loc", ())
    if kind == "missing":
        return "missing key"
    if kind == "extra_forbidden":
        model = _model_at(loc)
        known = sorted(model.model_fields) if model is not None else []
        close = difflib.get_close_matches(str(loc[-1]), known, n=1, cutoff=0.6)
        hint = f"; did you mean {close[0]!r}?" if close else (f"; known keys: {', '.join(known)}" if known else "")
        return f"unknown key{hint}"
    simple = {
        "greater_than": lambda: f"must be > {ctx.get('gt')}",
        "greater_than_equal": lambda: f"must be >= {ctx.get('ge')}",
        "less_than": lambda: f"must be < {ctx.get('lt')}",
        "less_than_equal": lambda: f"must be <= {ctx.get('le')}",
        "float_parsing": lambda: "must be a number",
        "float_type": lambda: "must be a number",
        "int_parsing": lambda: "must be an integer",
        "int_type": lambda: "must be an integer",
        "int_from_float": lambda: "must be a whole number",
        "bool_type": lambda: "must be true or false",
        "bool_parsing": lambda: "must be true or false",
        "string_type": lambda: "must be a string",
        "string_too_short": lambda: "must not be empty",
        "string_pattern_mismatch": lambda: f"must match {ctx.get('pattern')}",
        "finite_number": lambda: "must be a finite number",
        "tuple_type": lambda: "must be an array such as [x, y]",
        "too_long": lambda: f"must have {ctx.get('max_length')} items, not {ctx.get('actual_length')}",
        "too_short": lambda: f"must have {ctx.get('min_length')} items, not {ctx.get('actual_length')}",
        "model_type": lambda: f"must be a table [{_field_name(loc)}]",
        "model_attributes_type": lambda: f"must be a table [{_field_name(loc)}]",
        "literal_error": lambda: f"must be one of {ctx.get('expected')}",
    }
    if kind in simple:
        return simple[kind]() + _got(err)
    msg = str(err.get("msg", "invalid value"))
    return msg.removeprefix("Value error, ") + _got(err)


def _pick(errors: list[dict]) -> dict:
    """The most telling error: a misspelt key explains the 'missing' one beside it."""
    for kind in ("extra_forbidden",):
        for err in errors:
            if err.get("type") == kind:
                return err
    return errors[0]


def _reject_bools(data: dict, model: type[BaseModel], path: str | Path, prefix: str = "") -> None:
    """pydantic's lax mode reads ``true`` as 1.0; a boolean is only valid for a bool key."""
    for key, val in data.items():
        field = model.model_fields.get(key)
        if field is None:
            continue
        ann = field.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            if isinstance(val, dict):
                _reject_bools(val, ann, path, f"{prefix}{key}.")
        elif isinstance(val, bool) and ann is not bool:
            raise MissionError(path, f"{prefix}{key}", f"must not be a boolean, got {str(val).lower()}")


def parse_config(data: dict, path: str | Path) -> MissionConfig:
    """Validate a decoded mission mapping; raise :class:`MissionError` on the first problem."""
    _reject_bools(data, MissionConfig, path)
    try:
        return MissionConfig.model_validate(data)
    except ValidationError as exc:
        err = _pick(exc.errors())
        raise MissionError(path, _field_name(tuple(err.get("loc", ()))), _describe(err, data)) from None


def _check_point(path: Path, field: str, grid: OccupancyGrid, pos_m) -> None:
    cell = grid.cell_of(np.asarray(pos_m))
    if not bool(grid.inside(cell)):
        w, h = grid.extent_m
        raise MissionError(path, field, f"{tuple(pos_m)} m is off the map (0..{w:g} x 0..{h:g} m)")
    if not bool(grid.is_free(cell)):
        raise MissionError(path, field, f"{tuple(pos_m)} m is inside an obstacle (cell {tuple(int(v) for v in cell)})")


def spawn_cells(grid: OccupancyGrid, min_m, max_m) -> np.ndarray:
    """Free cells ``(K, 2)`` whose centres lie in the spawn box (inclusive)."""
    lo = np.maximum(np.ceil((np.asarray(min_m) - grid.origin_m) / grid.resolution_m - 0.5), 0).astype(np.int64)
    hi = np.minimum(
        np.floor((np.asarray(max_m) - grid.origin_m) / grid.resolution_m - 0.5),
        [grid.width_cells - 1, grid.height_cells - 1],
    ).astype(np.int64)
    if np.any(hi < lo):
        return np.empty((0, 2), dtype=np.int64)
    sub = ~grid.occupied[lo[1] : hi[1] + 1, lo[0] : hi[0] + 1]
    rows, cols = np.nonzero(sub)
    return np.stack([cols + lo[0], rows + lo[1]], axis=1).astype(np.int64)


def _check_spawn(path: Path, grid: OccupancyGrid, min_m, max_m) -> None:
    w, h = grid.extent_m
    x0, y0 = grid.origin_m
    for key, pos in (("spawn.min_m", min_m), ("spawn.max_m", max_m)):
        if not (x0 <= pos[0] <= x0 + w and y0 <= pos[1] <= y0 + h):
            raise MissionError(path, key, f"{tuple(pos)} m is off the map (0..{w:g} x 0..{h:g} m)")
    if spawn_cells(grid, min_m, max_m).shape[0] == 0:
        raise MissionError(path, "spawn", f"box {tuple(min_m)}..{tuple(max_m)} m holds no free cell")


def load_mission(path: str | Path) -> Mission:
    """Load and validate a mission TOML and its map. Errors are :class:`MissionError`."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise MissionError(path, "", "mission file not found") from None
    except OSError as exc:
        raise MissionError(path, "", f"unreadable mission file ({exc.strerror})") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise MissionError(path, "", f"not valid TOML ({exc})") from None
    config = parse_config(data, path)
    map_yaml = path.parent / config.map.yaml
    if not map_yaml.is_file():
        raise MissionError(path, "map.yaml", f"map YAML {config.map.yaml!r} not found")
    grid = load_map_yaml(map_yaml)
    w_m, h_m = grid.extent_m
    ew, eh = config.map.extent_m
    if abs(w_m - ew) > 1e-6 * max(ew, 1.0) or abs(h_m - eh) > 1e-6 * max(eh, 1.0):
        raise MissionError(
            path, "map.extent_m", f"declared {ew:g} x {eh:g} m but the map is {w_m:g} x {h_m:g} m"
        )
    _check_point(path, "leak.position_m", grid, config.leak.position_m)
    _check_point(path, "base_station.position_m", grid, config.base_station.position_m)
    _check_spawn(path, grid, config.spawn.min_m, config.spawn.max_m)
    return Mission(path=path.resolve(), config=config, grid=grid)


def builtin_mission(name: str) -> Path:
    """Path of a mission shipped in ``missions/`` (e.g. ``paper_plant``)."""
    return MISSIONS_DIR / f"{name}.toml"
