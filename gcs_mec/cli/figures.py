"""``python -m gcs_mec figures DIR``: the paper's figures and summary.md from a sweep folder."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from missions.cli import UsageError, number, setup_logging
from missions import MissionError

FIGURE_NAMES = ("fig3_snapshots", "fig4_moves", "fig5_traffic", "fig6_random_walk", "fig7_delay")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", metavar="DIR", help="sweep folder holding runs.csv (and sweep.json)")
    parser.add_argument("--mission", metavar="FILE", help="mission TOML for Fig. 3 (default: sweep.json's mission)")
    parser.add_argument("--out", metavar="OUTDIR", help="where to write figures and summary.md (default: DIR)")
    parser.add_argument("--only", metavar="NAMES", help=f"comma-separated subset of {','.join(FIGURE_NAMES)}")
    parser.add_argument("--snapshot-agents", type=number(int, min_value=1, max_value=10_000), default=40, metavar="N", help="swarm size of Fig. 3's run (40)")
    parser.add_argument("--seed", type=number(int, min_value=0), default=None, help="seed of Fig. 3's run (default: the sweep's seed)")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")


def run(args: argparse.Namespace) -> int:
    setup_logging(args.verbose)
    from gcs_mec.figures import RunsTableError, load_runs

    d = Path(args.dir)
    if not d.is_dir():
        raise UsageError(f"{d}: not a directory")
    if not (d / "runs.csv").is_file():
        raise UsageError(f"{d}: no runs.csv (make one with 'python -m gcs_mec sweep --out {d}')")
    if args.snapshot_agents < 1:
        raise UsageError("--snapshot-agents: must be at least 1")
    only = None
    if args.only:
        only = [s.strip() for s in args.only.split(",") if s.strip()]
        bad = [s for s in only if s not in FIGURE_NAMES]
        if bad:
            raise UsageError(f"--only: unknown figure(s) {', '.join(bad)} (choose from {', '.join(FIGURE_NAMES)})")
    try:
        load_runs(d / "runs.csv")  # a bad table fails here, before matplotlib is loaded
        from gcs_mec.figures.build import make_all

        rep = make_all(d, args.out, args.mission, snapshot_agents=args.snapshot_agents, seed=args.seed, figures=only)
    except (RunsTableError, MissionError) as exc:
        raise UsageError(str(exc)) from None
    for name, paths in rep.made.items():
        sys.stdout.write(f"{name}: {', '.join(str(p) for p in paths)}\n")
    for name, why in rep.skipped.items():
        sys.stdout.write(f"{name}: skipped ({why})\n")
    sys.stdout.write(f"summary: {rep.summary}\n")
    return 0
