"""Load occupancy maps stored the ROS map_server way (YAML + PGM/PNG image)."""

from __future__ import annotations

import difflib
import math
from pathlib import Path

import numpy as np
import yaml
from PIL import Image, UnidentifiedImageError

from .errors import MissionError
from .grid import OccupancyGrid

_REQUIRED = ("image", "resolution", "origin", "occupied_thresh", "free_thresh", "negate")
_OPTIONAL = ("mode",)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def load_map_yaml(path: str | Path) -> OccupancyGrid:
    """Read a map_server YAML and its image into an :class:`OccupancyGrid`.

    Follows map_server's trinary interpretation: p = (255 - v) / 255 (or v / 255 when
    negate), occupied if p > occupied_thresh, free if p < free_thresh, else unknown;
    unknown cells are treated as obstacles (not feasible for agents).
    """
    path = Path(path)
    try:
        meta = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise MissionError(path, "", "map YAML not found") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or type(exc).__name__
        raise MissionError(path, "", f"not valid YAML: {problem}{where}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionError(path, "", f"unreadable map YAML ({exc})") from None
    if not isinstance(meta, dict):
        raise MissionError(path, "", "map YAML is not a mapping of map_server keys")
    for key in meta:
        if key not in _REQUIRED + _OPTIONAL:
            close = difflib.get_close_matches(str(key), _REQUIRED + _OPTIONAL, n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else f"; known keys: {', '.join(_REQUIRED + _OPTIONAL)}"
            raise MissionError(path, str(key), f"unknown key{hint}")
    for key in _REQUIRED:
        if key not in meta:
            raise MissionError(path, key, "missing key")
    res = meta["resolution"]
    if not _is_number(res) or not res > 0:
        raise MissionError(path, "resolution", f"must be a positive number of metres per cell, got {res!r}")
    origin = meta["origin"]
    if not (isinstance(origin, list) and len(origin) == 3 and all(_is_number(v) for v in origin)):
        raise MissionError(path, "origin", f"must be a list [x_m, y_m, yaw_rad] of finite numbers, got {origin!r}")
    occ_t, free_t = meta["occupied_thresh"], meta["free_thresh"]
    for key, val in (("occupied_thresh", occ_t), ("free_thresh", free_t)):
        if not isinstance(val, (int, float)) or not 0.0 <= val <= 1.0:
            raise MissionError(path, key, f"must be a number in [0, 1], got {val!r}")
    if free_t >= occ_t:
        raise MissionError(path, "free_thresh", "must be below occupied_thresh")
    negate = meta["negate"]
    if negate not in (0, 1, True, False):
        raise MissionError(path, "negate", f"must be 0 or 1, got {negate!r}")
    mode = meta.get("mode", "trinary")
    if mode not in ("trinary", "scale", "raw"):
        raise MissionError(path, "mode", f"unknown mode {mode!r}")

    image_path = (path.parent / str(meta["image"])).resolve()
    if not image_path.is_file():
        raise MissionError(path, "image", f"image file {meta['image']!r} not found")
    try:
        with Image.open(image_path) as img:
            img.load()
            pixels = np.asarray(img.convert("L"), dtype=np.float64)
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
        raise MissionError(path, "image", f"unreadable or truncated image {meta['image']!r} ({exc})") from None
    p = pixels / 255.0 if negate else (255.0 - pixels) / 255.0
    free = p < free_t
    occupied = ~free  # occupied and unknown both block
    # image row 0 is the map's north edge; grid row 0 is the south edge
    occupied = np.ascontiguousarray(occupied[::-1, :])
    return OccupancyGrid(occupied=occupied, resolution_m=float(res), origin_m=(float(origin[0]), float(origin[1])))


def save_map_yaml(grid: OccupancyGrid, yaml_path: str | Path, image_name: str | None = None) -> Path:
    """Write ``grid`` as a map_server YAML + PGM pair (occupied 0 = black, free 254)."""
    yaml_path = Path(yaml_path)
    image_name = image_name or yaml_path.with_suffix(".pgm").name
    img = np.where(grid.occupied[::-1, :], 0, 254).astype(np.uint8)
    Image.fromarray(img, mode="L").save(yaml_path.parent / image_name)
    meta = {
        "image": image_name,
        "resolution": float(grid.resolution_m),
        "origin": [float(grid.origin_m[0]), float(grid.origin_m[1]), 0.0],
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
        "negate": 0,
        "mode": "trinary",
    }
    yaml_path.write_text(yaml.safe_dump(meta, sort_keys=False))
    return yaml_path
