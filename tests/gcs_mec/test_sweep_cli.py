import csv
import json
import subprocess
import sys

import pytest

from gcs_mec.__main__ import main
from mission_helpers import write_tiny_mission


@pytest.fixture(scope="module")
def tiny_path(tmp_path_factory):
    return write_tiny_mission(tmp_path_factory.mktemp("tinysweep"), max_it=40)


def _rows(path):
    with open(path, newline="") as fh:
        return sorted(({k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(fh)),
                      key=lambda r: (r["mode"], int(r["n_agents"]), int(r["tau"]), int(r["run"])))


def _sweep(tiny_path, out, *extra):
    return main(["sweep", "--mission", str(tiny_path), "--modes", "dt1,p2p,rw2", "--sizes", "3,5", "--runs", "3",
                 "--seed", "11", "--out", str(out), "--chunk", "2", "--no-progress", *extra])


def test_workers_do_not_change_rows_and_resume_skips(tiny_path, tmp_path):
    assert _sweep(tiny_path, tmp_path / "w1", "--workers", "1") == 0
    assert _sweep(tiny_path, tmp_path / "w2", "--workers", "2") == 0
    r1, r2 = _rows(tmp_path / "w1" / "runs.csv"), _rows(tmp_path / "w2" / "runs.csv")
    assert len(r1) == 3 * 2 * 3 and r1 == r2
    meta = json.loads((tmp_path / "w1" / "sweep.json").read_text())
    assert meta["seed"] == 11 and meta["mission"].endswith("tiny.toml")
    # simulate an interrupted sweep: keep the header, 5 rows and a torn 6th row, then resume
    lines = (tmp_path / "w1" / "runs.csv").read_text().splitlines(keepends=True)
    (tmp_path / "w1" / "runs.csv").write_text("".join(lines[:6]) + lines[6][:12])
    assert _sweep(tiny_path, tmp_path / "w1", "--workers", "1") == 0
    assert _rows(tmp_path / "w1" / "runs.csv") == r2
    assert _sweep(tiny_path, tmp_path / "w1", "--workers", "1") == 0  # nothing left to do
    assert len(_rows(tmp_path / "w1" / "runs.csv")) == len(r2)


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--modes", "dt9"], "unknown mode"),
        (["--sizes", "1"], "must be >= 2"),
        (["--runs", "0"], "--runs"),
        (["--taus", "-1"], "--taus"),
        (["--sizes", "a,b"], "--sizes"),
        (["--workers", "0"], "--workers"),
    ],
)
def test_bad_arguments_one_line_exit_2(tiny_path, tmp_path, args, needle, capsys):
    base = ["sweep", "--mission", str(tiny_path), "--out", str(tmp_path / "o"), "--no-progress"]
    try:
        rc = main([*base, *args])
    except SystemExit as exc:  # argparse type errors exit from the parser
        rc = exc.code
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert rc == 2
    assert len(err) == 1 and needle in err[0]
    assert not (tmp_path / "o" / "runs.csv").exists()


def test_unreadable_mission_exit_2(tmp_path):
    p = subprocess.run([sys.executable, "-m", "gcs_mec", "sweep", "--mission", str(tmp_path / "nope.toml"),
                        "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "Traceback" not in p.stderr and "nope.toml" in p.stderr


@pytest.mark.parametrize("first,second,flag", [
    ((), ("--per", "0.3"), "--per"),
    ((), ("--small-fleet", "auto"), "--small-fleet"),
])
def test_resume_with_another_row_setting_is_refused(tiny_path, tmp_path, capsys, first, second, flag):
    """Rows of one folder share every row-changing setting: a resume with another value would mix them."""
    assert _sweep(tiny_path, tmp_path / "r", *first) == 0
    before = (tmp_path / "r" / "runs.csv").read_text()
    capsys.readouterr()
    assert _sweep(tiny_path, tmp_path / "r", *second) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"sweep: error: {flag}: " in err[0] and "use another --out" in err[0]
    assert (tmp_path / "r" / "runs.csv").read_text() == before


def test_profile_recorded_with_versions_and_never_mixed(tiny_path, tmp_path, capsys):
    out = tmp_path / "prof"
    args = ["sweep", "--mission", str(tiny_path), "--modes", "rw2", "--sizes", "3", "--runs", "2", "--seed", "2",
            "--out", str(out), "--no-progress", "--workers", "1"]
    assert main([*args, "--profile", "paper"]) == 0
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["profile"] == "paper" and meta["packages"]["numpy"] and "ompl" in meta["packages"]
    capsys.readouterr()
    assert main([*args, "--profile", "ours"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--profile: " in err[0] and "--profile paper" in err[0]
    assert main([*args, "--profile", "paper"]) == 0  # the same profile resumes
