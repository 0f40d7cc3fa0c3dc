"""The one mission loader every package uses: TOML -> validated :class:`Mission`."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
from pydantic import ValidationError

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

    @property
    def v_max_cells(self) -> float:
        return self.config.motion.v_max_m_per_iter / self.grid.resolution_m


def _field_name(loc: tuple) -> str:
    return ".".join(str(p) for p in loc)


def _describe(err: dict) -> str:
    kind = err.get("type", "")
    if kind == "missing":
        return "missing key"
    if kind == "extra_forbidden":
        return "unknown key"
    msg = str(err.get("msg", "invalid value"))
    if "input" in err and kind not in ("missing",):
        inp = err["input"]
        if not isinstance(inp, (dict, list)):
            msg = f"{msg} (got {inp!r})"
    return msg


def parse_config(data: dict, path: str | Path) -> MissionConfig:
    """Validate a decoded mission mapping; raise :class:`MissionError` on the first problem."""
    try:
        return MissionConfig.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise MissionError(path, _field_name(err.get("loc", ())), _describe(err)) from None


def _check_point(path: Path, field: str, grid: OccupancyGrid, pos_m) -> None:
    cell = grid.cell_of(np.asarray(pos_m))
    if not bool(grid.inside(cell)):
        raise MissionError(path, field, f"{tuple(pos_m)} m is off the map")
    if not bool(grid.is_free(cell)):
        raise MissionError(path, field, f"{tuple(pos_m)} m is inside an obstacle")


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
    grid = load_map_yaml(path.parent / config.map.yaml)
    w_m, h_m = grid.extent_m
    ew, eh = config.map.extent_m
    if abs(w_m - ew) > 1e-6 * max(ew, 1.0) or abs(h_m - eh) > 1e-6 * max(eh, 1.0):
        raise MissionError(
            path, "map.extent_m", f"declared {ew:g} x {eh:g} m but the map is {w_m:g} x {h_m:g} m"
        )
    _check_point(path, "leak.position_m", grid, config.leak.position_m)
    _check_point(path, "base_station.position_m", grid, config.base_station.position_m)
    return Mission(path=path.resolve(), config=config, grid=grid)


def builtin_mission(name: str) -> Path:
    """Path of a mission shipped in ``missions/`` (e.g. ``paper_plant``)."""
    return MISSIONS_DIR / f"{name}.toml"
