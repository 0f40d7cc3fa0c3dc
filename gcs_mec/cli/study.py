"""``python -m gcs_mec study``: the paper's whole study in one resumable command.

For each profile: the five modes x n = 10..100 (tau = 0), dt1 at tau = 1..5, and a
sensitivity run of rw1/rw2 at n = 40 with a longer cap (``--sensitivity-cap``) in
``sensitivity/``; then the figures and summary.md (claims with the paper's statistics).
One profile writes into ``--out``; several (``--profile paper,ours``) into ``--out/<profile>``
plus a combined ``--out/summary.md``. A re-run skips the rows already there.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
from pathlib import Path

from missions.cli import UsageError, load_mission_or_usage, number, setup_logging

log = logging.getLogger("gcs_mec.cli.study")

MODES = ["dt1", "dt2", "p2p", "rw1", "rw2"]
SIZES = [10, 20, 30, 40, 50, 60, 70, 80, 90, 100]
DELAYS = [1, 2, 3, 4, 5]
RUNS, QUICK_RUNS = 300, 30
SENS_MODES, SENS_SIZE, SENS_CAP = ["rw1", "rw2"], 40, 2000


def add_arguments(parser) -> None:
    from missions.profiles import PROFILES

    parser.add_argument("--mission", required=True, help="mission TOML (e.g. missions/paper_plant.toml)")
    parser.add_argument("--profile", required=True,
                        help=f"rule profile(s), comma-separated: {', '.join(PROFILES)} (docs/study.md, 'Profiles')")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--quick", action="store_true", help=f"{QUICK_RUNS} runs per setting instead of {RUNS}")
    parser.add_argument("--runs", type=number(int, min_value=1), default=None, help="runs per setting (overrides --quick)")
    parser.add_argument("--seed", type=number(int, min_value=0), default=1, help="master seed (default 1)")
    parser.add_argument("--sensitivity-cap", type=number(int, min_value=1), default=SENS_CAP,
                        help=f"max_iterations of the rw sensitivity run at n={SENS_SIZE} (default {SENS_CAP}; 0 = none)")
    parser.add_argument("--workers", type=number(int, min_value=1), default=os.cpu_count() or 1, help="worker processes (default: all CPUs)")
    parser.add_argument("--chunk", type=number(int, min_value=1), default=RUNS, help=f"runs per task (default {RUNS})")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    from gcs_mec.cli.sweep import add_cluster_argument

    add_cluster_argument(parser)
    parser.add_argument("-v", "--verbose", action="store_true")


def _profiles(text: str) -> list[str]:
    from missions.profiles import PROFILES

    names = [p.strip() for p in text.split(",") if p.strip()]
    bad = [p for p in names if p not in PROFILES]
    if not names or bad:
        raise UsageError(f"--profile: unknown profile {', '.join(bad) or repr(text)} (choose from {', '.join(PROFILES)})")
    return list(dict.fromkeys(names))


def grids(runs: int, seed: int, chunk: int) -> list[tuple[str, dict]]:
    """The study's sweeps into one folder: the mode comparison and the delay study."""
    base = {"sizes": SIZES, "runs": runs, "seed": seed, "chunk": chunk}
    return [("modes", {**base, "modes": MODES, "taus": [0]}), ("delay", {**base, "modes": ["dt1"], "taus": DELAYS})]


def _agent_iterations(csv_path: Path) -> int:
    from gcs_mec.figures import load_runs

    c = load_runs(csv_path)
    return int((c["iterations"] * c["n_agents"]).sum())


def run_profile(mission, profile: str, out: Path, args, runs: int) -> dict:
    """All sweeps of one profile into ``out`` (resumable), then figures and summary.md."""
    from gcs_mec.cli.sweep import package_versions, run_grid

    parts, t0 = {}, time.perf_counter()
    empty = not (out / "runs.csv").is_file() and not (out / "sensitivity" / "runs.csv").is_file()
    progress = not args.no_progress
    for name, grid in grids(runs, args.seed, args.chunk):
        res = run_grid(mission, grid, out, profile, workers=args.workers, progress=progress, cluster=args.cluster)
        parts[name] = {"runs_done": res["finished"], "already": res["already"], "wall_s": round(res["wall_s"], 1)}
    if args.sensitivity_cap:
        grid = {"modes": SENS_MODES, "sizes": [SENS_SIZE], "runs": runs, "taus": [0], "seed": args.seed,
                "chunk": args.chunk}
        res = run_grid(mission, grid, out / "sensitivity", profile, {"convergence.max_iterations": args.sensitivity_cap},
                       workers=args.workers, progress=progress, cluster=args.cluster)
        parts["sensitivity"] = {"runs_done": res["finished"], "already": res["already"], "wall_s": round(res["wall_s"], 1),
                                "max_iterations": args.sensitivity_cap}
    wall = time.perf_counter() - t0
    ai = _agent_iterations(out / "runs.csv")
    meta = {"mission": str(mission.path), "profile": profile, "overrides": {}, "seed": args.seed, "runs": runs,
            "grids": dict(grids(runs, args.seed, args.chunk)), "workers": args.workers, "argv": sys.argv[1:],
            "packages": package_versions(),
            "study": {"parts": parts, "wall_s": round(wall, 1), "agent_iterations": ai,
                      "agent_iterations_per_s": round(ai / max(wall, 1e-9)),
                      "from_empty": empty}}
    (out / "sweep.json").write_text(json.dumps(meta, indent=2) + "\n")
    from gcs_mec.figures.build import make_all

    rep = make_all(out)
    return {"profile": profile, "out": out, "wall_s": wall, "agent_iterations": ai, "summary": rep.summary}


def run(args) -> int:
    setup_logging(args.verbose)
    profiles = _profiles(args.profile)
    runs = args.runs if args.runs is not None else (QUICK_RUNS if args.quick else RUNS)
    for flag, v, lo in (("--runs", runs, 1), ("--workers", args.workers, 1), ("--chunk", args.chunk, 1),
                        ("--seed", args.seed, 0), ("--sensitivity-cap", args.sensitivity_cap, 0)):
        if v < lo:
            raise UsageError(f"{flag}: must be at least {lo}, got {v}")
    mission = load_mission_or_usage(args.mission)
    from gcs_mec.cli.sweep import _check_sizes

    _check_sizes(mission, SIZES, args.mission)
    from gcs_mec.batch.parallel import shared_workers

    root = Path(args.out)
    done = []
    with shared_workers(args.workers if args.cluster is None else 1):  # one worker pool for all the sweeps
        for p in profiles:
            out = root if len(profiles) == 1 else root / p
            r = run_profile(mission, p, out, args, runs)
            done.append(r)
            sys.stderr.write(f"study {p}: {r['wall_s']:.1f} s, {r['agent_iterations'] / max(r['wall_s'], 1e-9) / 1e6:.2f} M "
                             f"agent-iterations/s; {r['summary']}\n")
    if len(profiles) > 1:
        from gcs_mec.figures.build import combined_summary

        path = combined_summary({r["profile"]: r["out"] for r in done}, root / "summary.md")
        sys.stderr.write(f"study: claims of {', '.join(profiles)} in {path}\n")
    return 0
