"""Make every figure and summary.md for a sweep folder; missing data skips a figure."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from . import paper_figs
from .runs import RunsTableError, load_runs, load_sweep_meta
from .summary import render_combined, render_summary

log = logging.getLogger(__name__)

TABLE_FIGURES: dict[str, Callable] = {
    "fig4_moves": paper_figs.fig_moves,
    "fig5_traffic": paper_figs.fig_traffic,
    "fig6_random_walk": paper_figs.fig_random_walk,
    "fig7_delay": paper_figs.fig_delay,
}
FIG3 = "fig3_snapshots"


@dataclass
class FigureReport:
    """What :func:`make_all` wrote and what it skipped (name -> reason)."""

    made: dict[str, list[Path]] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)
    summary: Path | None = None


def _mission_path(sweep_dir: Path, meta: dict, mission: str | Path | None) -> Path | None:
    if mission is not None:
        return Path(mission)
    m = meta.get("mission")
    if not m:
        return None
    p = Path(m)
    return p if p.is_absolute() or p.exists() else (sweep_dir / p)


def make_snapshots(mission: Any, out_dir: Path, seed: int = 1, n_agents: int = 40, mode: str = "dt1") -> list[Path]:
    """Fig. 3 from one engine trace over the radio engineer's PER map."""
    from gcs_mec.batch.engine import run_trace  # the engine's public API

    from .snapshots import fig_snapshots

    try:
        from link_emulator.per_map import per_map
        per = per_map(mission)
    except ImportError:
        log.warning("link_emulator.per_map unavailable; Fig. 3 drawn without the PER background")
        per = None
    trace = run_trace(mission, mode, n_agents, seed)
    thr = mission.config.convergence.threshold
    return fig_snapshots(trace, mission.grid, per, mission.leak_cell, out_dir / FIG3, threshold=thr,
                         title=f"{mode}, {n_agents} agents, seed {seed}")


def make_all(sweep_dir: str | Path, out_dir: str | Path | None = None, mission: str | Path | None = None,
             snapshot_agents: int = 40, seed: int | None = None, figures: list[str] | None = None) -> FigureReport:
    """Read ``sweep_dir``/runs.csv (+ sweep.json); write the figures and summary.md into ``out_dir``."""
    from missions import load_mission

    sweep_dir = Path(sweep_dir)
    out = Path(out_dir) if out_dir is not None else sweep_dir
    out.mkdir(parents=True, exist_ok=True)
    runs = load_runs(sweep_dir / "runs.csv")
    if len(runs["mode"]) == 0:
        raise RunsTableError(f"{sweep_dir / 'runs.csv'}: no runs in the file")
    meta = load_sweep_meta(sweep_dir / "sweep.json")
    rep = FigureReport()
    wanted = figures or [FIG3, *TABLE_FIGURES]
    if FIG3 in wanted:
        mpath = _mission_path(sweep_dir, meta, mission)
        if mpath is None:
            rep.skipped[FIG3] = "no mission (pass --mission or a sweep.json with 'mission')"
        else:
            m = load_mission(mpath)  # MissionError propagates: a usage error for the CLI
            try:
                rep.made[FIG3] = make_snapshots(m, out, seed=int(meta.get("seed", 1) if seed is None else seed),
                                                n_agents=snapshot_agents)
            except ImportError as exc:
                rep.skipped[FIG3] = f"batch engine unavailable ({exc})"
    for name, fn in TABLE_FIGURES.items():
        if name not in wanted:
            continue
        try:
            rep.made[name] = fn(runs, out / name)
        except paper_figs.NoData as exc:
            rep.skipped[name] = str(exc)
    for name, why in rep.skipped.items():
        log.warning("%s skipped: %s", name, why)
    text = render_summary(runs, rep.made, rep.skipped, meta, sensitivity=load_sensitivity(sweep_dir))
    rep.summary = out / "summary.md"
    rep.summary.write_text(text, encoding="utf-8")
    return rep


def load_sensitivity(sweep_dir: Path):
    """The longer-cap sensitivity runs of a study folder (``sensitivity/runs.csv``), or None."""
    p = Path(sweep_dir) / "sensitivity" / "runs.csv"
    return load_runs(p) if p.is_file() else None


def combined_summary(dirs: dict[str, Path], path: Path) -> Path:
    """One claims table for several profile folders (name -> study folder) into ``path``."""
    tables = {name: (load_runs(Path(d) / "runs.csv"), load_sensitivity(Path(d)),
                     load_sweep_meta(Path(d) / "sweep.json")) for name, d in dirs.items()}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(render_combined(tables), encoding="utf-8")
    return path
