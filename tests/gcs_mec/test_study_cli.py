"""``python -m gcs_mec study``: both profiles end to end on a tiny grid, resumable, claims written."""

import json

import pytest

import gcs_mec.cli.study as study
from gcs_mec.__main__ import main
from mission_helpers import write_tiny_mission


@pytest.fixture()
def small_grid(monkeypatch):
    from gcs_mec.figures import style

    monkeypatch.setattr(style, "DPI", 60)  # the layout is tested in test_figures; here only that they are written
    monkeypatch.setattr(study, "SIZES", [3, 5])
    monkeypatch.setattr(study, "DELAYS", [2])
    monkeypatch.setattr(study, "SENS_SIZE", 5)


def test_study_both_profiles_resumes_and_writes_claims(small_grid, tmp_path, capsys):
    mission = write_tiny_mission(tmp_path, max_it=30)
    out = tmp_path / "study"
    args = ["study", "--mission", str(mission), "--profile", "paper,ours", "--out", str(out), "--runs", "2",
            "--workers", "1", "--no-progress", "--sensitivity-cap", "60"]
    assert main(args) == 0
    for p in ("paper", "ours"):
        meta = json.loads((out / p / "sweep.json").read_text())
        assert meta["profile"] == p and meta["study"]["from_empty"] and meta["packages"]["numpy"]
        assert meta["study"]["parts"]["modes"]["runs_done"] == 5 * 2 * 2
        assert meta["study"]["parts"]["delay"]["runs_done"] == 2 * 2
        assert json.loads((out / p / "sensitivity" / "sweep.json").read_text())["overrides"] == {
            "convergence.max_iterations": 60}
        text = (out / p / "summary.md").read_text()
        assert f"profile={p}" in text and "Study wall time" in text
    combined = (out / "summary.md").read_text()
    assert all(f"| {k} |" in combined for k in ("1", "2", "3", "4", "4b", "5", "6", "7"))
    assert main(args) == 0  # resume: nothing left to run
    meta = json.loads((out / "paper" / "sweep.json").read_text())
    assert meta["study"]["parts"]["modes"]["runs_done"] == 0 and not meta["study"]["from_empty"]


def test_bad_profile_exit_2(tmp_path, capsys):
    rc = main(["study", "--mission", str(write_tiny_mission(tmp_path)), "--profile", "papr", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "papr" in err[0]
