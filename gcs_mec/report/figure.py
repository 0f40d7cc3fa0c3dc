"""The run report figure: the map with trails and detours, and the per-round plots.

Layout: the map (left) with the PER tint, obstacles, every vehicle's trail (start ring,
end dot), every detour planned, the leak and its convergence radius, the base station,
the final gbest and leak estimate; right, against rounds: converged share, leak-estimate
error, UL/DL delivered per round, UL/DL mean latency. Matplotlib, Agg backend.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .data import RunData

_UL, _DL = "#1f5bd8", "#d83c14"


def _title(s: dict) -> str:
    if s.get("kind") == "serve":
        return (f"serve {s.get('run_id', '?')}: mode {s.get('mode')}, {len(s.get('external_vehicles') or {})} vehicle(s), "
                f"{s.get('reports', 0)} iterations, {s.get('detours', 0)} detours")
    conv = "converged" if s.get("converged") else "not converged"
    err = s.get("leak_error_m")
    err_txt = f", leak error {err:.1f} m" if isinstance(err, (int, float)) and np.isfinite(err) else ""
    return (f"{s.get('run_id', '?')}: {s.get('mode', '?')}, {s.get('n_agents', '?')} vehicles, seed {s.get('seed', '?')}"
            f" - {conv} after {s.get('iterations', '?')} rounds ({100 * float(s.get('conv_fraction') or 0):.0f} %)"
            f"{err_txt}; UL {s.get('ul_ok', '?')}/{s.get('ul_tx', '?')}, DL {s.get('dl_ok', '?')}/{s.get('dl_tx', '?')},"
            f" {s.get('detours', 0)} detours, {s.get('dropped', 0)} of {s.get('datagrams', 0)} datagrams dropped")


def _map(ax, d: RunData, radius_m: float | None) -> None:
    if d.extent_m is None:
        ax.text(0.5, 0.5, "no map (run without run.rrd)", ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()
        return
    ext = d.extent_m
    if d.base_rgb is not None:
        ax.imshow(d.base_rgb[..., :3], extent=ext, origin="upper", interpolation="nearest", zorder=0)
    if d.per_rgba is not None:
        per = d.per_rgba.astype(float) / 255.0
        occ = d.base_rgb[..., 0] < 128 if d.base_rgb is not None else np.zeros(per.shape[:2], bool)
        per[occ, 3] = 0.0  # obstacles stay grey
        ax.imshow(per, extent=ext, origin="upper", interpolation="nearest", zorder=1)
    cmap = __import__("matplotlib").colormaps["tab20"]
    for i, (sysid, tr) in enumerate(d.tracks.items()):
        c = cmap(i % 20)
        ax.plot(tr[:, 0], tr[:, 1], "-", color=c, lw=0.9, alpha=0.85, zorder=3)
        ax.plot(*tr[0], "o", mfc="none", mec=c, ms=5, zorder=4)
        ax.plot(*tr[-1], "o", color=c, ms=4, zorder=5)
    for k, (_, _, path) in enumerate(d.detours):
        ax.plot(path[:, 0], path[:, 1], "--", color="#e600c8", lw=1.0, alpha=0.7, zorder=2,
                label="detours planned" if k == 0 else None)
    if d.tracks:
        ax.plot([], [], "o", mfc="none", mec="k", ms=5, label="start")
        ax.plot([], [], "o", color="k", ms=4, label="end")
        ax.plot([], [], "-", color="0.4", lw=0.9, label="trails")
    if d.leak_m is not None:
        ax.plot(*d.leak_m, "*", color="red", ms=14, mec="k", mew=0.6, zorder=7, label="leak")
        if radius_m:
            ax.add_patch(__import__("matplotlib").patches.Circle(d.leak_m, radius_m, fill=False, ec="red", lw=1.0,
                                                                 ls=":", zorder=6, label=f"radius {radius_m:g} m"))
    if d.base_station_m is not None:
        ax.plot(*d.base_station_m, "^", color="#005aff", ms=9, mec="k", mew=0.6, zorder=7, label="base station")
    if d.gbest_m is not None:
        ax.plot(*d.gbest_m, "P", color="#ff8c00", ms=9, mec="k", mew=0.5, zorder=8, label="final gbest")
    if d.estimate_m is not None:
        ax.plot(*d.estimate_m, "X", color="#c800c8", ms=9, mec="k", mew=0.5, zorder=8, label="final leak estimate")
    ax.set_xlim(ext[0], ext[1])
    ax.set_ylim(ext[2], ext[3])
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title("map: trails, detours, PER tint (red = lossy)")
    ax.legend(loc="upper left", fontsize=7, framealpha=0.85, ncol=2)


def _series(ax, d: RunData, names: list[tuple[str, str, str]], ylabel: str, title: str, ylim=None) -> None:
    drawn = False
    for key, label, color in names:
        if key in d.series:
            k, v = d.series[key]
            ax.plot(k, v, "-", color=color, lw=1.2, label=label)
            drawn = True
    if not drawn:
        ax.text(0.5, 0.5, "not recorded in this run", ha="center", va="center", transform=ax.transAxes, color="0.5")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    if ylim:
        ax.set_ylim(*ylim)
    if drawn and len(names) > 1:
        ax.legend(fontsize=7, loc="best")


def draw(d: RunData):
    """The report as a matplotlib ``Figure``."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(15, 8.6), layout="constrained")
    gs = fig.add_gridspec(4, 2, width_ratios=[1.0, 0.95])
    _map(fig.add_subplot(gs[:, 0]), d, d.radius_m)
    axes = [fig.add_subplot(gs[i, 1]) for i in range(4)]
    for ax in axes[1:]:
        ax.sharex(axes[0])
    _series(axes[0], d, [("converged_pct", "converged", "#1ea03c")], "%", "vehicles within the convergence radius",
            (-2, 102))
    _series(axes[1], d, [("estimate_err_m", "leak estimate", "#c800c8"), ("gbest_err_m", "gbest cell", "#ff8c00")],
            "m", "distance from the true leak")
    _series(axes[2], d, [("ul_pct", "UL (SWARM_STATE)", _UL), ("dl_pct", "DL (SWARM_GBEST)", _DL)], "%",
            "delivered per round", (-2, 105))
    _series(axes[3], d, [("ul_ms", "UL", _UL), ("dl_ms", "DL", _DL)], "ms", "mean one-way latency per round")
    axes[3].set_xlabel("round")
    fig.suptitle(_title(d.summary), fontsize=10)
    return fig


PNG_DPI = 120


def save(fig, run_dir: Path, stem: str = "report") -> list[Path]:
    """``report.png`` (120 dpi) and ``report.pdf`` in ``run_dir``.

    The constrained layout is computed once (~0.16 CPU-s), at the PNG's dpi, and both files are
    drawn with it, the figure left without a layout engine: ``savefig`` with one (even the
    "none" placeholder) first draws the whole figure without output (images resampled, every
    tick and text measured), 0.25 CPU-s per file. When a core is spare (:func:`can_fork`), a forked child draws
    the PDF (~0.22 CPU-s) while this process draws the PNG (~0.35); if the child fails, the PDF
    is drawn here. The files are the same either way, to the byte (the PDF's creation date aside)."""
    import matplotlib

    out = [Path(run_dir) / f"{stem}.png", Path(run_dir) / f"{stem}.pdf"]
    engine = fig.get_layout_engine()
    if engine is not None:
        dpi = fig.dpi
        fig.dpi = PNG_DPI  # the layout savefig(dpi=120) would compute (text extents in pixels)
        try:
            engine.execute(fig)
        finally:
            fig.dpi = dpi
        with matplotlib.rc_context({"figure.autolayout": False, "figure.constrained_layout.use": False}):
            fig.set_layout_engine(None)  # no engine at all: "none" leaves a placeholder, and savefig then draws twice
    child = _fork_savefig(fig, out[1]) if can_fork() else None
    try:
        fig.savefig(out[0], dpi=PNG_DPI)
    finally:
        drawn = child is not None and _reaped_ok(child)
    if not drawn:
        fig.savefig(out[1])
    return out


def can_fork() -> bool:
    """Whether to draw the PDF in a forked child: no other Python thread alive (one that holds
    a lock at the fork, an import's above all, would hold it in the child forever) and a second
    core likely idle: two or more usable cores and a 1-minute load average below their count (on
    a loaded machine the fork only adds its own cost)."""
    import os
    import threading

    try:
        cores = len(os.sched_getaffinity(0))
        return (hasattr(os, "fork") and threading.active_count() == 1 and cores >= 2
                and os.getloadavg()[0] < cores)
    except (AttributeError, OSError):
        return False


def _fork_savefig(fig, path: Path) -> int | None:
    """A forked child that saves ``fig`` to ``path`` and ends with ``os._exit`` (0 when saved):
    it never returns into the parent's code, runs no exit handler and flushes no inherited
    buffer. None when the fork fails."""
    import os

    try:
        pid = os.fork()
    except OSError:
        return None
    if pid == 0:
        code = 1
        try:
            fig.savefig(path)
            code = 0
        finally:
            os._exit(code)
    return pid


def _reaped_ok(pid: int) -> bool:
    """Wait for the child ``pid``; True when it exited with status 0."""
    import os

    try:
        _, status = os.waitpid(pid, 0)
    except ChildProcessError:
        return False
    return os.waitstatus_to_exitcode(status) == 0
