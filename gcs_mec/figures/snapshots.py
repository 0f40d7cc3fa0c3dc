"""Fig. 3: three phases of one run's convergence over the PER map."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Mapping

import numpy as np

from . import style as _style  # noqa: F401  (selects the Agg backend before pyplot)
import matplotlib.pyplot as plt
import matplotlib.patheffects as pe
from matplotlib.colors import ListedColormap
from matplotlib.lines import Line2D

from .style import DOUBLE_IN, paper_style, save

log = logging.getLogger(__name__)
PER_CMAP = "autumn_r"  # yellow = low PER, red = high PER (the paper's colours)
_POS_KEYS = ("positions", "pos", "positions_cells")
_SHARE_KEYS = ("conv_fraction", "converged_share", "converged_fraction", "converged")


def _pick(trace: Mapping, keys, what: str) -> np.ndarray:
    for k in keys:
        if k in trace:
            return np.asarray(trace[k])
    raise KeyError(f"trace has no {what} (looked for {', '.join(keys)})")


def phase_indices(share: np.ndarray, threshold: float = 0.9) -> tuple[int, int, int]:
    """Initial, middle and near-converged iteration: 0, half-way, first share >= threshold (else last)."""
    share = np.asarray(share, dtype=float)
    T = int(share.shape[0])
    hit = np.flatnonzero(share >= threshold)
    end = int(hit[0]) if hit.size else T - 1
    return 0, end // 2, end


def fig_snapshots(trace: Mapping, grid, per: np.ndarray | None, leak_cell, out_base: Path,
                  threshold: float = 0.9, title: str = "") -> list[Path]:
    """Three panels (initial, middle, near-converged) of a trace over the PER map.

    ``trace``: ``positions`` (T, N, 2) cells, ``gbest`` (T, 2) cells, converged share (T,).
    ``per``: (H, W) in [0, 1] or None (then only the obstacles are drawn).
    """
    pos = _pick(trace, _POS_KEYS, "positions").astype(float)
    gbest = np.asarray(trace["gbest"], dtype=float) if "gbest" in trace else None
    try:
        share = _pick(trace, _SHARE_KEYS, "converged share").astype(float)
    except KeyError:
        share = np.zeros(pos.shape[0])
    phases = phase_indices(share, threshold)
    res = grid.resolution_m
    ox, oy = grid.origin_m
    extent = (ox, ox + grid.width_cells * res, oy, oy + grid.height_cells * res)
    centre = lambda c: np.asarray(grid.origin_m) + (np.asarray(c, float) + 0.5) * res  # noqa: E731
    leak_m = centre(leak_cell)
    obst = np.ma.masked_where(~grid.occupied, np.ones(grid.shape))
    with paper_style():
        fig, axes = plt.subplots(1, 3, figsize=(DOUBLE_IN, 2.75), layout="constrained", sharey=True)
        im = None
        for k, (ax, t) in enumerate(zip(axes, phases)):
            g_t = None if gbest is None or t == 0 else centre(gbest[t])  # no gbest before the first round
            im = _draw_panel(ax, grid, per, extent, obst, centre(pos[t]), g_t, leak_m) or im
            ax.set_xlim(extent[0], extent[1])
            ax.set_ylim(extent[2], extent[3])
            ax.set_xlabel("x (east) [m]")
            phase = ("Initial", "Middle", "Near-converged")[k]
            ax.set_title(f"({'abc'[k]}) {phase}, t = {t} ({100 * share[t]:.0f} %)", loc="left")
        _zoom_inset(axes[2], grid, per, extent, obst, centre(pos[phases[2]]),
                    None if gbest is None else centre(gbest[phases[2]]), leak_m)
        axes[0].set_ylabel("y (north) [m]")
        if im is not None:
            cb = fig.colorbar(im, ax=axes, shrink=0.85, pad=0.01, aspect=25)
            cb.set_label("Packet error rate")
        handles = [
            Line2D([], [], ls="", marker="o", ms=3.5, mfc="#0050c8", mec="white", mew=0.3, label="agent"),
            Line2D([], [], ls="", marker="*", ms=7, mfc="#00e0ff", mec="k", mew=0.5, label="gbest (MEC twin)"),
            Line2D([], [], ls="", marker="x", ms=6, mec="red", mew=1.6, label="leak source"),
            Line2D([], [], ls="", marker="s", ms=5, mfc="#3a3a3a", mec="#3a3a3a", label="obstacle"),
            Line2D([], [], ls="", label=(f"{title}; " if title else "") + "(%) = agents converged"),
        ]
        fig.legend(handles=handles, loc="outside lower center", ncol=5)
        return save(fig, out_base)


def _draw_panel(ax, grid, per, extent, obst, agents_m, gbest_m, leak_m, small: bool = False):
    """PER background, obstacles, agents, gbest and leak on one axes; returns the PER image."""
    im = None
    if per is not None:
        im = ax.imshow(np.asarray(per), origin="lower", extent=extent, cmap=PER_CMAP, vmin=0.0, vmax=1.0,
                       interpolation="nearest")
    else:
        ax.set_facecolor("#fff7d6")
    ax.imshow(obst, origin="lower", extent=extent, cmap=ListedColormap(["#3a3a3a"]), interpolation="nearest")
    f = 1.6 if small else 1.0
    ax.scatter([leak_m[0]], [leak_m[1]], marker="x", s=40 * f, c="red", linewidths=1.6, zorder=4,
               path_effects=[pe.withStroke(linewidth=2.8, foreground="white")])
    if gbest_m is not None and np.all(np.isfinite(gbest_m)):
        ax.scatter([gbest_m[0]], [gbest_m[1]], marker="*", s=45 * f, c="#00e0ff", edgecolors="k", linewidths=0.5,
                   zorder=5)
    ax.scatter(agents_m[:, 0], agents_m[:, 1], s=6 * f, c="#0050c8", edgecolors="white", linewidths=0.3, zorder=6)
    ax.set_aspect("equal")
    ax.grid(False)
    return im


def _zoom_inset(ax, grid, per, extent, obst, agents_m, gbest_m, leak_m, half_m: float | None = None) -> None:
    """A magnified view around the leak when the swarm has gathered there (dots overlap at map scale)."""
    span = min(extent[1] - extent[0], extent[3] - extent[2])
    near = np.hypot(*(agents_m - leak_m).T)
    if half_m is None:
        half_m = float(np.clip(np.percentile(near, 90) * 1.3, 8 * grid.resolution_m, 0.1 * span))
    if np.percentile(near, 50) > 0.1 * span:
        return
    ins = ax.inset_axes([0.56, 0.56, 0.42, 0.42])
    _draw_panel(ins, grid, per, extent, obst, agents_m, gbest_m, leak_m, small=True)
    ins.set_xlim(leak_m[0] - half_m, leak_m[0] + half_m)
    ins.set_ylim(leak_m[1] - half_m, leak_m[1] + half_m)
    ins.set_xticks([])
    ins.set_yticks([])
    for sp in ins.spines.values():
        sp.set_edgecolor("#0050c8")
        sp.set_linewidth(0.8)
    ins.text(0.03, 0.03, f"{2 * half_m:.0f} m x {2 * half_m:.0f} m", transform=ins.transAxes, fontsize=5.5,
             ha="left", va="bottom", color="0.1", bbox={"fc": "white", "ec": "none", "alpha": 0.8, "pad": 0.8})
    ax.indicate_inset_zoom(ins, edgecolor="#0050c8", alpha=0.9, linewidth=0.6)
