"""The run report: report.png / report.pdf from a run folder's own files (run.rrd, rounds.jsonl, summary.json)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gcs_mec.__main__ import main
from gcs_mec.recording.rerun_log import RunRecorder
from gcs_mec.report import load_run
from udp_helpers import guided_targets, served, standard_vehicle
from missions import builtin_mission, load_mission


def _png_size(path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def _recorded_run(folder, rounds: int = 12):
    mission = load_mission(builtin_mission("paper_plant"))
    folder.mkdir(parents=True, exist_ok=True)
    rec = RunRecorder(folder / "run.rrd", mission, "report_run", np.zeros(mission.grid.shape))
    for k in range(rounds):
        pos = np.array([[100.0 + 10 * k, 200.0], [400.0, 400.0 - 10 * k]])
        rec.log_round(k, float(k), [3, 7], pos, [False, k > 8], np.array([330.5, 280.5]), np.array([338.0, 271.0 + k]),
                      {"ul_tx": 2 * (k + 1), "ul_ok": 2 * (k + 1) - k % 2, "dl_tx": k, "dl_ok": k, "conv_share": k / rounds})
        if k == 3:
            rec.log_detour(3, 3, 3.0, np.array([[130.0, 200.0], [140.0, 230.0], [150.0, 260.0]]))
    rec.close()
    (folder / "summary.json").write_text(json.dumps({"run_id": "report_run", "mode": "dt1", "n_agents": 2, "seed": 0,
                                                      "converged": False, "iterations": rounds}))
    return folder


def test_report_is_rebuilt_from_the_recording(tmp_path, capsys):
    run = _recorded_run(tmp_path / "run")
    assert main(["report", str(run)]) == 0
    out = capsys.readouterr().out
    assert "report.png" in out and (run / "report.pdf").stat().st_size > 10_000
    assert _png_size(run / "report.png") == (1800, 1032)
    d = load_run(run)
    assert d.source == "run.rrd" and sorted(d.tracks) == [3, 7] and d.tracks[3].shape == (12, 2)
    assert d.tracks[3][-1] == pytest.approx([210.0, 200.0])  # back in mission metres (north up)
    assert d.leak_m == pytest.approx([338.5, 271.5]) and d.radius_m == 10.0
    assert len(d.detours) == 1 and d.detours[0][2][-1] == pytest.approx([150.0, 260.0])
    k, v = d.series["ul_pct"]
    assert list(k) == list(range(12)) and set(np.round(v)) == {50.0, 100.0}
    assert d.series["estimate_err_m"][1][0] == pytest.approx(np.hypot(0.5, 0.5))
    assert d.extent_m == (0.0, 600.0, 0.0, 600.0) and d.per_rgba.shape == (600, 600, 4)


def test_report_falls_back_to_rounds_jsonl_and_rejects_an_empty_folder(tmp_path, capsys):
    run = tmp_path / "norerun"
    run.mkdir()
    rows = [{"round": k, "share": k / 10, "ul_tx": 5 * (k + 1), "ul_ok": 4 * (k + 1), "dl_tx": 4 * (k + 1),
             "dl_ok": 4 * (k + 1)} for k in range(10)]
    (run / "rounds.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert main(["report", str(run)]) == 0 and (run / "report.png").exists()
    d = load_run(run)
    assert d.source == "rounds.jsonl" and d.extent_m is None
    assert list(d.series["ul_pct"][1]) == [80.0] * 10 and d.series["converged_pct"][1][-1] == pytest.approx(90.0)
    empty = tmp_path / "empty"
    empty.mkdir()
    capsys.readouterr()
    assert main(["report", str(empty)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no run.rrd and no rounds.jsonl" in err[0]


@pytest.mark.slow
def test_serve_run_gets_a_recording_and_a_report(tmp_path):
    """``serve`` guiding one standard simulated vehicle: run.rrd with its track, and report.png."""
    from gcs_mec.recording.rerun_read import entity_rows

    mission_path = builtin_mission("paper_plant")
    with served("--mission", str(mission_path), "--mode", "rw1", "--log-dir", str(tmp_path), "--run-id", "served") as srv:
        with standard_vehicle(load_mission(mission_path), srv.port) as host:
            assert len(guided_targets(host.vehicles[0], 3, 25.0)) >= 3  # a few guided iterations recorded
    assert srv.proc.returncode == 0, srv.err
    run = tmp_path / "served"
    rows = entity_rows(run / "run.rrd")
    labelled = [r for r in rows["/world/vehicles"] if r.get("Points2D:labels") == ["41"]]
    assert len(labelled) >= 2 and all(r["round"] is not None and r["sim_time"] is not None for r in labelled)
    assert any("external vehicle 41 joined" in r["TextLog:text"][0] for r in rows["/mec/events"])
    assert json.loads((run / "summary.json").read_text())["rrd"] == str(run / "run.rrd")
    assert _png_size(run / "report.png") == (1800, 1032) and (run / "report.pdf").exists()
    assert "Traceback" not in srv.err


def _pdf_body(data: bytes) -> bytes:
    """A PDF without its creation date."""
    import re

    return re.sub(rb"/CreationDate \(D:[^)]*\)", b"", data)


def test_forked_pdf_gives_the_same_files_and_a_failed_child_falls_back(tmp_path, monkeypatch):
    """The PDF drawn by a forked child beside the PNG (a spare core) is the PDF drawn in
    sequence, to the byte; a child that fails leaves the PDF to the parent."""
    import os

    from gcs_mec.report import build_report
    from gcs_mec.report import figure

    run = _recorded_run(tmp_path / "run")
    monkeypatch.setattr(figure, "can_fork", lambda: False)
    build_report(run)
    serial = {p: (run / p).read_bytes() for p in ("report.png", "report.pdf")}
    forks = []
    real_fork = figure._fork_savefig
    monkeypatch.setattr(figure, "can_fork", lambda: True)
    monkeypatch.setattr(figure, "_fork_savefig", lambda fig, path: forks.append(path) or real_fork(fig, path))
    for p in serial:
        (run / p).unlink()
    build_report(run)
    assert forks == [run / "report.pdf"]
    assert (run / "report.png").read_bytes() == serial["report.png"]
    assert _pdf_body((run / "report.pdf").read_bytes()) == _pdf_body(serial["report.pdf"])

    def failing_child(fig, path):
        pid = os.fork()
        if pid == 0:
            os._exit(1)  # dies without drawing
        return pid

    (run / "report.pdf").unlink()
    monkeypatch.setattr(figure, "_fork_savefig", failing_child)
    build_report(run)
    assert _pdf_body((run / "report.pdf").read_bytes()) == _pdf_body(serial["report.pdf"])


def test_no_fork_while_another_thread_runs(monkeypatch):
    """A thread alive at the fork could hold a lock (an import's) the child then waits on for
    ever: the PDF is forked only from a process with one thread (the CLI joins its prefetch)."""
    import os
    import threading

    from gcs_mec.report import figure

    monkeypatch.setattr(os, "getloadavg", lambda: (0.0, 0.0, 0.0))
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    others = [t for t in threading.enumerate() if t is not threading.current_thread()]
    if others:
        pytest.skip(f"the test process runs other threads: {[t.name for t in others]}")
    assert figure.can_fork()
    gate = threading.Event()
    t = threading.Thread(target=gate.wait, name="busy")
    t.start()
    try:
        assert not figure.can_fork()
    finally:
        gate.set()
        t.join()
    assert figure.can_fork()
    monkeypatch.setattr(os, "getloadavg", lambda: (2.0, 0.0, 0.0))
    assert not figure.can_fork()  # both cores busy already
