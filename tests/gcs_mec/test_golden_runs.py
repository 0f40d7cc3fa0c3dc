"""Golden rows: optimisations never change results.

5 runs per mode at n = 10 and 40 on the paper plant, under both profiles, capped at
``GOLDEN_CAP`` iterations (to keep the test short; about 5 s per profile), must equal the checked-in
``golden/runs_<profile>.csv`` (every column but ``wall_s``). The files are regenerated only by a
deliberate change of the random-number layout (record it in CHANGELOG.md):

    PYTHONPATH=$PWD python tests/gcs_mec/test_golden_runs.py --write

The test fails (it does not skip) when a file is missing.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import pytest

GOLDEN_DIR = Path(__file__).resolve().parent / "golden"
GOLDEN_CAP = 120
MODES = ("dt1", "dt2", "p2p", "rw1", "rw2")
SIZES = (10, 40)
RUNS = 5
SEED = 1


def golden_rows(profile: str) -> list[dict]:
    from gcs_mec.batch.engine import run_batch
    from missions import builtin_mission, load_mission
    from missions.profiles import apply_profile, with_overrides

    m = with_overrides(apply_profile(load_mission(builtin_mission("paper_plant")), profile),
                       {"convergence.max_iterations": GOLDEN_CAP})
    rows = []
    for mode in MODES:
        for n in SIZES:
            rows += run_batch(m, mode, n, 0, range(RUNS), SEED)
    return [{k: str(v) for k, v in r.items() if k != "wall_s"} for r in rows]


def _path(profile: str) -> Path:
    return GOLDEN_DIR / f"runs_{profile}.csv"


@pytest.mark.slow
@pytest.mark.parametrize("profile", ["paper", "ours"])
def test_rows_equal_golden(profile):
    path = _path(profile)
    assert path.is_file(), f"no {path.name}: regenerate with 'python tests/gcs_mec/test_golden_runs.py --write'"
    with path.open(newline="") as fh:
        want = list(csv.DictReader(fh))
    assert golden_rows(profile) == want


def write() -> None:
    GOLDEN_DIR.mkdir(exist_ok=True)
    for profile in ("paper", "ours"):
        rows = golden_rows(profile)
        with _path(profile).open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        sys.stdout.write(f"{_path(profile)}: {len(rows)} rows\n")


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.stderr.write("usage: python tests/gcs_mec/test_golden_runs.py --write\n")
        raise SystemExit(2)
    write()
