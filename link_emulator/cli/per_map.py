"""``python -m link_emulator per-map --mission FILE --out DIR``: write per.npy and per.png."""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import numpy as np

from missions.cli import UsageError, load_mission_or_usage, setup_logging

log = logging.getLogger("link_emulator.cli.per_map")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mission", required=True, help="mission TOML")
    parser.add_argument("--out", required=True, help="output directory (created)")
    parser.add_argument("--direction", choices=("ul", "dl"), default="ul", help="link direction (default ul)")
    parser.add_argument("--linear", action="store_true", help="linear PER colour scale instead of log")
    parser.add_argument("--no-cache", action="store_true", help="recompute, ignoring the disk cache")
    parser.add_argument("-v", "--verbose", action="store_true")


def _title(mission, direction: str) -> str:
    lk = mission.config.link
    tx = lk.ue_tx_power_dbm if direction == "ul" else lk.bs_tx_power_dbm
    los = "obstacle LOS" if lk.obstacle_aware_los else "all LOS"
    sf = f"SF corr {lk.shadowing_corr_m:g} m" if lk.shadowing else "no SF"
    return (
        f"PER map ({direction.upper()}), {mission.name}: 3GPP 38.901 {lk.scenario}, {los}, {sf}\n"
        f"{lk.carrier_hz / 1e9:g} GHz, {lk.bandwidth_hz / 1e6:g} MHz, Tx {tx:g} dBm, "
        f"{lk.packet_bytes} B {lk.modulation.upper()} packets, BS {mission.config.base_station.antenna_height_m:g} m, "
        f"UAV {mission.config.motion.altitude_m:g} m"
    )


def render_png(mission, per: np.ndarray, path: Path, direction: str = "ul", linear: bool = False) -> None:
    """Heat map of ``per`` with obstacles, BS and leak, axes in metres."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap, LogNorm, Normalize

    g = mission.grid
    x0, y0 = g.origin_m
    w_m, h_m = g.extent_m
    extent = (x0, x0 + w_m, y0, y0 + h_m)
    fig, ax = plt.subplots(figsize=(7.6, 6.6), dpi=150)
    floor = 1e-6
    data = np.ma.masked_where(g.occupied, per if linear else np.clip(per, floor, 1.0))
    norm = Normalize(0.0, 1.0) if linear else LogNorm(floor, 1.0)
    im = ax.imshow(data, origin="lower", extent=extent, cmap="YlOrRd", norm=norm, interpolation="nearest")
    obst = np.ma.masked_where(~g.occupied, np.ones(g.shape))
    ax.imshow(obst, origin="lower", extent=extent, cmap=ListedColormap(["#3a3a3a"]), interpolation="nearest")
    bs = mission.config.base_station.position_m
    leak = mission.config.leak.position_m
    ax.plot(*bs, marker="^", ms=11, mfc="#1f77b4", mec="white", mew=1.5, ls="none", label="base station")
    ax.plot(*leak, marker="X", ms=11, mfc="#7b2cbf", mec="white", mew=1.2, ls="none", label="leak source")
    ax.plot([], [], marker="s", ms=9, color="#3a3a3a", ls="none", label="obstacle")
    ax.legend(loc="upper right", fontsize=8, framealpha=0.85)
    cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03)
    cb.set_label("packet error rate" + ("" if linear else f" (log scale, clipped at {floor:g})"))
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_title(_title(mission, direction), fontsize=8.5)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    setup_logging(args.verbose)
    from link_emulator.per_map import per_map

    mission = load_mission_or_usage(args.mission)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot create directory ({exc.strerror})") from None
    t0 = time.perf_counter()
    per = per_map(mission, args.direction, use_disk=not args.no_cache)
    dt = time.perf_counter() - t0
    np.save(out / "per.npy", np.asarray(per))
    render_png(mission, per, out / "per.png", args.direction, args.linear)
    free = per[~mission.grid.occupied]
    print(
        f"per map {per.shape[1]}x{per.shape[0]} ({args.direction}) in {dt * 1e3:.0f} ms: "
        f"free-cell PER min {free.min():.3g} median {np.median(free):.3g} max {free.max():.3g}, "
        f">10% {np.mean(free > 0.1) * 100:.1f}%, >50% {np.mean(free > 0.5) * 100:.1f}% -> {out}/per.npy, {out}/per.png"
    )
    return 0
