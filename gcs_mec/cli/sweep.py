"""``python -m gcs_mec sweep``: the paper's Monte Carlo study -> DIR/runs.csv (+ sweep.json).

Rows are appended and flushed as run chunks finish; an interrupted sweep resumes by
skipping the (mode, n_agents, tau, run, seed) rows already in runs.csv. Results depend
only on the seed, not on --workers or --chunk. ``--taus`` applies to every mode given
(the paper's delay study: ``--modes dt1 --taus 0,1,2,3,4,5``).
"""

from __future__ import annotations

import csv
import json
import logging
import os
import sys
import time
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from gcs_mec.cli.small_fleet_args import add_small_fleet_arguments, small_fleet_from
from missions.cli import UsageError, add_profile_argument, csv_list, load_mission_or_usage, number, setup_logging

log = logging.getLogger("gcs_mec.cli.sweep")

DEFAULT_MODES = "dt1,dt2,p2p,rw1,rw2"
DEFAULT_SIZES = "10,20,30,40,50,60,70,80,90,100"


def add_arguments(parser) -> None:
    parser.add_argument("--mission", required=True, help="mission TOML")
    parser.add_argument("--modes", type=csv_list(str, "--modes"), default=DEFAULT_MODES.split(","),
                        help=f"comma-separated modes (default {DEFAULT_MODES})")
    parser.add_argument("--sizes", type=csv_list(number(int, min_value=2, max_value=10_000), "--sizes"), default=[int(v) for v in DEFAULT_SIZES.split(",")],
                        help=f"swarm sizes (default {DEFAULT_SIZES})")
    parser.add_argument("--runs", type=number(int, min_value=1), default=300, help="Monte Carlo runs per configuration (default 300)")
    parser.add_argument("--taus", type=csv_list(number(int, min_value=0), "--taus"), default=[0],
                        help="DT sync delays in iterations, applied to every mode given (default 0)")
    parser.add_argument("--seed", type=number(int, min_value=0), default=0, help="master seed (default 0)")
    parser.add_argument("--per", type=number(float, min_value=0, max_value=1), default=None, metavar="X",
                        help="constant packet error rate instead of the mission's PER map (as the SITL's --per)")
    parser.add_argument("--out", required=True, help="output folder (runs.csv, sweep.json)")
    parser.add_argument("--workers", type=number(int, min_value=1), default=os.cpu_count() or 1, help="worker processes (default: all CPUs)")
    parser.add_argument("--chunk", type=number(int, min_value=1), default=100, help="runs per task (default 100; results do not depend on it; larger is faster, smaller resumes finer)")
    add_profile_argument(parser)
    add_cluster_argument(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_small_fleet_arguments(parser, default="off")  # the paper's study: off unless asked
    parser.add_argument("-v", "--verbose", action="store_true")


def add_cluster_argument(parser) -> None:
    parser.add_argument("--cluster", metavar="ADDRESS", help="run on this Dask scheduler (tcp://host:8786) instead of "
                        "local --workers; see docs/distributed.md")


class SweepGrid(BaseModel):
    """A sweep's configuration grid, validated once (pydantic): every field is one flag."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    modes: list[str] = Field(min_length=1)
    sizes: list[Annotated[int, Field(ge=2)]] = Field(min_length=1)
    runs: int = Field(ge=1)
    taus: list[Annotated[int, Field(ge=0)]] = Field(min_length=1)
    seed: int = Field(ge=0)
    chunk: int = Field(ge=1)

    @field_validator("modes")
    @classmethod
    def _known_modes(cls, modes: list[str]) -> list[str]:
        from uav_firmware_sim.brain.modes import MODES

        for m in modes:
            if m not in MODES:
                raise ValueError(f"unknown mode {m!r} (choose from {', '.join(MODES)})")
        return modes


def grid_from(args) -> dict:
    """The validated grid of ``args`` as a plain dict; a bad value is a one-line UsageError naming its flag."""
    try:
        return SweepGrid(modes=args.modes, sizes=args.sizes, runs=args.runs, taus=args.taus, seed=args.seed,
                         chunk=args.chunk).model_dump()
    except ValidationError as exc:
        err = exc.errors()[0]
        flag = "--" + str(err["loc"][0]).replace("_", "-")
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "too_short":
            msg = "give at least one value"
        raise UsageError(f"{flag}: {msg}") from None


def _key(row) -> tuple:
    return (str(row["mode"]), int(row["n_agents"]), int(row["tau"]), int(row["run"]), int(row["seed"]))


def _complete(row, fields) -> bool:
    try:
        if any(row.get(f) in (None, "") for f in fields):
            return False
        float(row["wall_s"])
        _key(row)
        return True
    except (KeyError, TypeError, ValueError):
        return False


def _done_keys(path: Path, fields) -> set:
    """Keys of the complete rows of an existing runs.csv; torn rows (an interrupted write)
    are dropped from the file so those runs are simply redone."""
    if not path.is_file() or path.stat().st_size == 0:
        return set()
    try:
        with path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None or any(f not in reader.fieldnames for f in fields):
                raise UsageError(f"{path}: not a runs.csv of this tool (columns differ); use another --out")
            header = list(reader.fieldnames)
            rows = list(reader)
        good = [r for r in rows if _complete(r, fields)]
        if len(good) != len(rows):
            log.warning("%s: dropping %d incomplete row(s)", path, len(rows) - len(good))
            tmp = path.with_suffix(".csv.tmp")
            with tmp.open("w", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=header, extrasaction="ignore")
                w.writeheader()
                w.writerows(good)
            tmp.replace(path)
        return {_key(r) for r in good}
    except OSError as exc:
        raise UsageError(f"{path}: cannot read ({exc.strerror})") from None


def _tasks(grid: dict, done: set) -> list[tuple]:
    from gcs_mec.batch.parallel import chunk_tasks

    configs = []
    for mode in grid["modes"]:
        for n in grid["sizes"]:
            for tau in grid["taus"]:
                todo = [r for r in range(grid["runs"]) if (mode, n, tau, r, grid["seed"]) not in done]
                if todo:
                    configs.append((mode, n, tau, todo))
    return chunk_tasks(configs, grid["chunk"])


def package_versions() -> dict:
    """Versions of the packages results can depend on (recorded in sweep.json)."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in ("numpy", "scipy", "ompl", "pymavlink", "pydantic", "eclipse-zenoh", "matplotlib", "gcs-mec"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            continue
    return out


def run_grid(mission, grid: dict, out: Path, profile: str | None = None, overrides: dict | None = None,
             workers: int = 1, progress: bool = True, meta_extra: dict | None = None, settings: dict | None = None,
             run_options: dict | None = None, cluster: str | None = None) -> dict:
    """Run the configurations of ``grid`` (modes, sizes, taus, runs, seed, chunk) missing from
    ``out``/runs.csv, appending rows as chunks finish. ``mission`` is the file's mission (the
    workers apply ``profile`` and ``overrides`` themselves); ``settings`` are the other row
    settings (recorded; a folder never mixes two values), ``run_options`` their ``run_batch``
    options. Returns counts and wall time."""
    from gcs_mec.batch.engine import ROW_FIELDS
    from gcs_mec.batch.parallel import ClusterError, run_parallel

    overrides = dict(overrides or {})
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out: cannot create {out} ({exc.strerror})") from None
    csv_path = out / "runs.csv"
    settings = {"profile": profile, "overrides": overrides, **(settings or {})}
    _check_same_settings(out / "sweep.json", settings)
    done = _done_keys(csv_path, ROW_FIELDS)
    meta = {"mission": str(mission.path), **grid, **settings, "workers": workers, "cluster": cluster,
            "argv": sys.argv[1:], "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "packages": package_versions(), **(meta_extra or {})}
    (out / "sweep.json").write_text(json.dumps(meta, indent=2) + "\n")
    tasks = _tasks(grid, done)
    total = sum(len(t[3]) for t in tasks)
    new_file = not csv_path.is_file() or csv_path.stat().st_size == 0
    t0 = time.perf_counter()
    finished = 0
    with csv_path.open("a", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(ROW_FIELDS), extrasaction="ignore")
        if new_file:
            writer.writeheader()
            fh.flush()
        bar = _bar(total, not progress)
        try:
            for rows in run_parallel(str(mission.path), tasks, grid["seed"], workers, profile,
                                     tuple(sorted(overrides.items())), cluster=cluster,
                                     **(run_options or {})):
                writer.writerows(rows)
                fh.flush()
                finished += len(rows)
                bar.update(len(rows))
        except ClusterError as exc:
            raise UsageError(str(exc)) from None
        finally:
            fh.flush()
            bar.close()
    wall = time.perf_counter() - t0
    log.info("%d runs in %.1f s; %d already done", finished, wall, len(done))
    return {"finished": finished, "already": len(done), "wall_s": wall, "csv": csv_path}


def run(args) -> int:
    setup_logging(args.verbose)
    grid = grid_from(args)
    mission = load_mission_or_usage(args.mission)
    _check_sizes(mission, args.sizes, args.mission)
    res = run_grid(mission, grid, Path(args.out), args.profile, workers=args.workers, progress=not args.no_progress,
                   settings=_row_settings(args), cluster=args.cluster,
                   run_options={"per": args.per, "small_fleet": small_fleet_from(args, mission)})
    wall, finished = res["wall_s"], res["finished"]
    sys.stderr.write(f"sweep: {finished} runs in {wall:.1f} s ({finished / max(wall, 1e-9):.1f} runs/s), "
                     f"{res['already']} already in {res['csv']}\n")
    return 0


def _check_sizes(mission, sizes, where) -> None:
    from gcs_mec.batch.engine import _spawn_cells

    for n in sizes:
        if len(_spawn_cells(mission)) < n:
            raise UsageError(f"--sizes: {n} agents do not fit the spawn box of {where}")


def _row_settings(args) -> dict:
    """The settings that change rows but are not columns of the resume key (flag -> value)."""
    return {"per": args.per, "small_fleet": args.small_fleet, "small_fleet_below": args.small_fleet_below}


def _check_same_settings(meta_path: Path, settings: dict) -> None:
    """Rows of one folder share one value of each row setting: resuming with another is refused."""
    try:
        old = json.loads(meta_path.read_text())
    except (OSError, ValueError):
        return
    if not isinstance(old, dict):
        return
    for key, value in settings.items():
        if key in old and old[key] != value:
            flag = "--" + key.replace("_", "-") if key != "overrides" else "overrides"
            was = "unset" if old[key] is None else old[key]
            raise UsageError(f"{flag}: {meta_path.parent} holds rows made with {flag} {was}; use another --out")


def _bar(total: int, disabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, unit="run", desc="sweep", file=sys.stderr, disable=disabled, dynamic_ncols=True)
