"""The mission's packet-error-rate map: 38.901 path loss + obstacle LOS + shadowing + link budget.

``per_map(mission, direction)`` is the entry point every package uses; it is cached in
memory and on disk (``<cache>/per_map/<sha256>.npy``, the key hashing the grid bytes, the
link budget, the BS and the heights). The cache folder is ``$SWARM_DT_SITL_CACHE``, else
``$XDG_CACHE_HOME/swarm-dt-sitl``, else ``~/.cache/swarm-dt-sitl``.
:func:`compute_per_map` is the pure function behind it.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .error_model import per_from_snr_db
from .los import los_mask
from .pathloss import path_loss_db, shadow_sigma_db
from .shadowing import correlated_field

log = logging.getLogger("link_emulator.per_map")

CACHE_ENV = "SWARM_DT_SITL_CACHE"
_ALGO_VERSION = "per-map-v1"
_MEMORY: dict[str, np.ndarray] = {}
DIRECTIONS = ("ul", "dl")
THERMAL_NOISE_DBM_PER_HZ = -174.0


@dataclass(frozen=True)
class RadioLayers:
    """Intermediate maps of one PER computation (all (H, W))."""

    d_3d_m: np.ndarray
    los: np.ndarray
    path_loss_db: np.ndarray
    shadowing_db: np.ndarray
    snr_db: np.ndarray
    per: np.ndarray


def noise_dbm(bandwidth_hz: float, noise_figure_db: float) -> float:
    """Receiver noise power N = -174 dBm/Hz + 10 log10(B) + NF."""
    return THERMAL_NOISE_DBM_PER_HZ + 10.0 * np.log10(bandwidth_hz) + noise_figure_db


def link_terms(link, direction: str = "ul") -> tuple[float, float]:
    """(EIRP + receive gain in dBm, receiver noise in dBm) of the ``direction`` link."""
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be 'ul' or 'dl', got {direction!r}")
    gains = link.bs_antenna_gain_dbi + link.ue_antenna_gain_dbi
    if direction == "ul":  # UE transmits, BS receives
        return link.ue_tx_power_dbm + gains, noise_dbm(link.bandwidth_hz, link.bs_noise_figure_db)
    return link.bs_tx_power_dbm + gains, noise_dbm(link.bandwidth_hz, link.ue_noise_figure_db)


def compute_layers(occupied, resolution_m: float, origin_m, bs_xy_m, h_bs_m: float, h_ut_m: float, link, direction: str = "ul") -> RadioLayers:
    """Pure computation of the radio maps for a grid; obstacle cells get PER 1."""
    occupied = np.asarray(occupied, dtype=bool)
    h, w = occupied.shape
    origin = np.asarray(origin_m, dtype=float)
    bs = np.asarray(bs_xy_m, dtype=float)
    yy, xx = np.mgrid[0:h, 0:w]
    cx = origin[0] + (xx + 0.5) * resolution_m
    cy = origin[1] + (yy + 0.5) * resolution_m
    d_2d = np.hypot(cx - bs[0], cy - bs[1])
    d_3d = np.sqrt(d_2d**2 + (h_bs_m - h_ut_m) ** 2)
    if link.obstacle_aware_los:
        los = los_mask(occupied, (bs - origin) / resolution_m)
    else:  # the paper's obstacle-blind ns-3 map: every cell LOS
        los = np.ones((h, w), dtype=bool)
    pl = path_loss_db(link.scenario, d_3d, link.carrier_hz, h_bs_m, h_ut_m, los)
    if link.shadowing:
        rng = np.random.default_rng(np.random.SeedSequence(link.shadowing_seed))
        field = correlated_field((h, w), resolution_m, link.shadowing_corr_m, rng)
        sf = field * shadow_sigma_db(link.scenario, los, d_2d, link.carrier_hz, h_bs_m, h_ut_m)
    else:
        sf = np.zeros((h, w))
    p_dbm, n_dbm = link_terms(link, direction)
    snr = p_dbm - pl - sf - n_dbm
    per = per_from_snr_db(snr, link.packet_bytes, link.modulation)
    per = np.where(occupied, 1.0, per).astype(np.float64)
    return RadioLayers(d_3d, los, pl, sf, snr, per)


def compute_per_map(occupied, resolution_m, origin_m, bs_xy_m, h_bs_m, h_ut_m, link, direction="ul") -> np.ndarray:
    """PER (H, W) float64 in [0, 1], ``per[row, col]`` like ``grid.occupied``."""
    return compute_layers(occupied, resolution_m, origin_m, bs_xy_m, h_bs_m, h_ut_m, link, direction).per


def mission_layers(mission, direction: str = "ul") -> RadioLayers:
    """All intermediate radio maps of a mission (uncached; for plots and diagnostics)."""
    c = mission.config
    g = mission.grid
    return compute_layers(
        g.occupied, g.resolution_m, g.origin_m, c.base_station.position_m,
        c.base_station.antenna_height_m, c.motion.altitude_m, c.link, direction,
    )


def cache_dir() -> Path:
    """Folder of the on-disk caches (created on demand)."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "swarm-dt-sitl"


def cache_key(mission, direction: str = "ul") -> str:
    """sha256 of everything the PER map depends on."""
    c = mission.config
    g = mission.grid
    occ = np.ascontiguousarray(g.occupied, dtype=bool)
    meta = {
        "v": _ALGO_VERSION,
        "shape": list(occ.shape),
        "res": g.resolution_m,
        "origin": list(g.origin_m),
        "bs": list(c.base_station.position_m),
        "h_bs": c.base_station.antenna_height_m,
        "h_ut": c.motion.altitude_m,
        "link": c.link.model_dump(mode="json"),
        "dir": direction,
    }
    hsh = hashlib.sha256(json.dumps(meta, sort_keys=True).encode())
    hsh.update(np.packbits(occ).tobytes())
    return hsh.hexdigest()


def per_map(mission, direction: str = "ul", use_disk: bool = True) -> np.ndarray:
    """The mission's PER map (H, W) float64, read-only; cached in memory and on disk."""
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be 'ul' or 'dl', got {direction!r}")
    key = cache_key(mission, direction)
    hit = _MEMORY.get(key)
    if hit is not None:
        return hit
    path = cache_dir() / "per_map" / f"{key}.npy"
    per = None
    if use_disk and path.is_file():
        try:
            per = np.load(path, allow_pickle=False)
            if per.shape != mission.grid.shape or per.dtype != np.float64:
                per = None
        except (OSError, ValueError) as exc:
            log.warning("ignoring unreadable PER cache %s (%s)", path, exc)
            per = None
    if per is None:
        per = mission_layers(mission, direction).per
        if use_disk:
            _write_cache(path, per)
    per = np.ascontiguousarray(per, dtype=np.float64)
    per.flags.writeable = False
    _MEMORY[key] = per
    return per


def _write_cache(path: Path, per: np.ndarray) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp.npy")
        np.save(tmp, per, allow_pickle=False)
        os.replace(tmp, path)
    except OSError as exc:
        log.warning("cannot write PER cache %s (%s)", path, exc)


def clear_memory_cache() -> None:
    """Forget the in-memory PER maps (tests)."""
    _MEMORY.clear()
