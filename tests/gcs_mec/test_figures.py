"""Figures, summary claims and the figures CLI on synthetic runs tables."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from gcs_mec.figures import RunsTableError, as_columns, load_runs, make_all
from gcs_mec.figures import claims, paper_figs, stats
from gcs_mec.figures.runs import REQUIRED_COLUMNS
from gcs_mec.figures.snapshots import fig_snapshots, phase_indices
from gcs_mec.figures.summary import render_summary
from gcs_mec.figures import style
from gcs_mec.figures.style import DOUBLE_IN

SIZES = (10, 20, 40)


def synth_runs(runs=12, sizes=SIZES, dt_moves=1.0, p2p_moves=2.0, rw_ratio=11.0, rw_conv=0.1,
               dt2_ul=1.5, dt2_dl=0.8, tau_effect=0.02, taus=(0, 1, 2, 3), seed=0, dt2_it=0.8) -> list[dict]:
    """A runs table with known answers (moves/traffic factors relative to dt1)."""
    rng = np.random.default_rng(seed)
    rows = []

    def add(mode, n, tau, r, conv, it, moves, ul, dl):
        rows.append(dict(mode=mode, n_agents=n, tau=tau, run=r, seed=seed, converged=bool(conv), iterations=int(it),
                         moves=int(moves), ul_tx=int(ul), dl_tx=int(dl), ul_ok=int(0.9 * ul), dl_ok=int(0.9 * dl),
                         conv_fraction=0.95 if conv else 0.1, estimate_error_m=float(rng.uniform(0.5, 3)),
                         detours=int(rng.integers(0, 5)), wall_s=0.01))

    for n in sizes:
        for r in range(runs):
            it = rng.uniform(40, 60)
            base_mv = n * it * 0.8
            ul1, dl1 = n * it, 0.9 * n * it
            add("dt1", n, 0, r, True, it, base_mv * dt_moves, ul1, dl1)
            add("dt2", n, 0, r, True, it * dt2_it, base_mv * dt_moves * 0.95, ul1 * dt2_ul, dl1 * dt2_dl)
            add("p2p", n, 0, r, True, it * 2, base_mv * p2p_moves, n * (n - 1) * it * 2, n * (n - 1) * it * 2)
            for m in ("rw1", "rw2"):
                conv = r < int(round(rw_conv * runs))
                add(m, n, 0, r, conv, 500, n * 400, ul1 * rw_ratio, dl1 * rw_ratio)
            for t in taus:
                if t:
                    add("dt1", n, t, r, True, it, base_mv * dt_moves * (1 + tau_effect * t), ul1, dl1)
    return rows


def write_csv(path: Path, rows: list[dict], drop: str | None = None) -> None:
    cols = [c for c in REQUIRED_COLUMNS if c != drop]
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


TEST_DPI = 120  # the figures' 300 dpi is slow to render; the layout is the same


@pytest.fixture(autouse=True)
def _low_dpi(monkeypatch):
    monkeypatch.setattr(style, "DPI", TEST_DPI)


def _check_images(paths, width_in):
    assert [p.suffix for p in paths] == [".png", ".pdf"]
    png, pdf = paths
    assert png.stat().st_size > 8_000 and pdf.stat().st_size > 8_000
    assert pdf.read_bytes()[:5] == b"%PDF-"
    with Image.open(png) as im:
        im.load()
        w, h = im.size
        colours = len(im.convert("RGB").getcolors(maxcolors=1 << 20) or [])
    assert abs(w - width_in * TEST_DPI) <= 2  # exact column width (constrained layout, no tight bbox)
    assert 0.25 * w < h < w
    assert colours > 50  # something was drawn, not a blank canvas


@pytest.fixture(scope="module")
def table():
    return as_columns(synth_runs())


@pytest.mark.parametrize("fn,width", [(paper_figs.fig_moves, DOUBLE_IN), (paper_figs.fig_traffic, DOUBLE_IN),
                                      (paper_figs.fig_random_walk, DOUBLE_IN), (paper_figs.fig_delay, 0.75 * DOUBLE_IN)])
def test_table_figures_write_png_and_pdf(table, tmp_path, fn, width):
    _check_images(fn(table, tmp_path / "f"), width)


def test_figures_skip_without_data(tmp_path):
    only_dt = [r for r in synth_runs(taus=(0,)) if r["mode"] in ("dt1", "dt2")]
    with pytest.raises(paper_figs.NoData, match="rw"):
        paper_figs.fig_random_walk(only_dt, tmp_path / "f6")
    with pytest.raises(paper_figs.NoData, match="tau"):
        paper_figs.fig_delay(only_dt, tmp_path / "f7")
    unconverged = [dict(r, converged=False) for r in only_dt]
    with pytest.raises(paper_figs.NoData, match="converged"):
        paper_figs.fig_moves(unconverged, tmp_path / "f4")


def test_snapshots_figure(tmp_path):
    from missions import OccupancyGrid

    occ = np.zeros((60, 80), bool)
    occ[20:30, 30:40] = True
    grid = OccupancyGrid(occ, 1.0, (0.0, 0.0))
    rng = np.random.default_rng(3)
    T, N = 30, 12
    start = rng.uniform([0, 0], [80, 60], (N, 2))
    goal = np.array([50.0, 40.0])
    frac = np.linspace(0, 1, T)[:, None, None]
    pos = np.rint(start * (1 - frac) + goal * frac).astype(np.int64)
    trace = {"positions": pos, "gbest": np.repeat(goal[None].astype(int), T, 0), "conv_fraction": np.linspace(0, 1, T)}
    per = np.clip(np.hypot(*np.meshgrid(np.arange(80) - 40, np.arange(60) - 30)) / 50, 0, 1)
    _check_images(fig_snapshots(trace, grid, per, np.array([50, 40]), tmp_path / "f3"), DOUBLE_IN)
    assert phase_indices(np.array([0, 0.2, 0.5, 0.91, 1.0])) == (0, 1, 3)
    assert phase_indices(np.array([0, 0.1, 0.2])) == (0, 1, 2)


ALL_CLAIMS = ("moves", "traffic", "dl_below_ul", "dt2_vs_dt1", "dt2_rounds", "random_walk", "delay", "complexity")


def _verdicts(rows, sens=None):
    return {c.key: c.verdict for c in claims.evaluate(as_columns(rows), sens)}


def test_claims_hold_on_paper_like_data():
    assert _verdicts(synth_runs()) == {k: stats.HOLDS for k in ALL_CLAIMS}


def test_claims_fail_on_opposite_data():
    v = _verdicts(synth_runs(dt_moves=3.0, p2p_moves=1.0, rw_ratio=1.0, rw_conv=0.9, dt2_ul=0.5, dt2_dl=1.5,
                             tau_effect=0.3, dt2_it=1.2))
    for k in ("moves", "dt2_vs_dt1", "dt2_rounds", "random_walk", "delay"):
        assert v[k] == stats.FAILS, k


def test_claims_partly_and_no_data():
    rows = synth_runs(rw_ratio=11.0, rw_conv=0.9, tau_effect=0.06)  # ratio ok, agents converged too high; 12 % mean change
    v = _verdicts(rows)
    assert v["random_walk"] == stats.PARTLY and v["delay"] == stats.PARTLY
    only_dt1 = [r for r in rows if r["mode"] == "dt1" and r["tau"] == 0]
    v = _verdicts(only_dt1)
    assert v["moves"] == v["random_walk"] == v["delay"] == v["complexity"] == stats.NO_DATA


def test_numbers_in_claims_and_stats(table):
    ch = stats.tau_changes(table)
    assert ch[(20, 2)] == pytest.approx(4.0, abs=1e-6)  # 2 % per tau step, built in
    assert claims.rw_ratio(table, "rw1", 40) == pytest.approx(11.0, rel=1e-2)
    assert stats.conv_rate(table, "rw2", 10) == pytest.approx(1 / 12)
    res = {c.key: c for c in claims.evaluate(table)}
    rw = res["random_walk"]
    assert "n=40" in rw.measured and "11.0x" in rw.measured and "agents converged at the end: 17%" in rw.measured
    assert "dt1 1.00" in res["complexity"].measured and "p2p 2.0" in res["complexity"].measured
    c = claims.cell(table, "rw1", 40, "ul_tx")
    assert c.lo <= c.mean <= c.hi and c.censored == 11 and c.reached == pytest.approx(1 / 12)
    assert "reached 8%, 11 censored" in c.fmt()
    assert claims.cell(table, "rw1", 40, "ul_tx") == c  # bootstrap seeded by the cell: reproducible
    med, q1, q3 = stats.median_iqr(np.arange(1, 6))
    assert (med, q1, q3) == (3.0, 2.0, 4.0)


def test_summary_markdown(table):
    text = render_summary(table, skipped={"fig3_snapshots": "no mission"})
    assert "| dt1 | 40 | 0 | 12 | 100 % |" in text
    assert text.count("**holds**") == 8
    assert "fig3_snapshots: **skipped** (no mission)" in text
    assert "tau=3" in text


def test_runs_csv_roundtrip_and_errors(tmp_path):
    rows = synth_runs(runs=2, sizes=(10,), taus=(0,))
    write_csv(tmp_path / "runs.csv", rows)
    cols = load_runs(tmp_path / "runs.csv")
    assert cols["converged"].dtype == bool and cols["moves"].dtype == np.int64 and len(cols["mode"]) == len(rows)
    with (tmp_path / "runs.csv").open("a") as fh:
        fh.write("dt1,10,0,7,0,True,3")  # a torn last line (interrupted sweep) is ignored
    assert len(load_runs(tmp_path / "runs.csv")["mode"]) == len(rows)
    write_csv(tmp_path / "bad.csv", rows, drop="ul_tx")
    with pytest.raises(RunsTableError, match="ul_tx"):
        load_runs(tmp_path / "bad.csv")


def test_make_all_skips_missing_figures(tmp_path):
    rows = [r for r in synth_runs(runs=6, taus=(0,)) if r["mode"] in ("dt1", "dt2", "p2p")]
    write_csv(tmp_path / "runs.csv", rows)
    rep = make_all(tmp_path, figures=["fig4_moves", "fig6_random_walk", "fig7_delay"])
    assert set(rep.made) == {"fig4_moves"} and set(rep.skipped) == {"fig6_random_walk", "fig7_delay"}
    assert (tmp_path / "fig4_moves.png").stat().st_size > 8_000
    summary = (tmp_path / "summary.md").read_text()
    assert "fig6_random_walk: **skipped**" in summary and "no data" in summary


def _cli(capsys, *args):
    from gcs_mec.__main__ import main

    try:
        code = main(["figures", *map(str, args)])
    except SystemExit as exc:  # argparse errors
        code = exc.code
    err = capsys.readouterr().err
    lines = [ln for ln in err.strip().splitlines() if "WARNING" not in ln]
    return code, lines


def test_cli_usage_errors(tmp_path, capsys):
    code, err = _cli(capsys, tmp_path / "nope")
    assert code == 2 and len(err) == 1 and "not a directory" in err[0]
    code, err = _cli(capsys, tmp_path)
    assert code == 2 and len(err) == 1 and "runs.csv" in err[0]
    write_csv(tmp_path / "runs.csv", synth_runs(runs=1, sizes=(10,), taus=(0,)), drop="dl_tx")
    code, err = _cli(capsys, tmp_path)
    assert code == 2 and len(err) == 1 and "dl_tx" in err[0] and "missing column" in err[0]
    (tmp_path / "runs.csv").write_text("mode,n_agents\n")
    code, err = _cli(capsys, tmp_path)
    assert code == 2 and len(err) == 1 and "missing column" in err[0]
    write_csv(tmp_path / "runs.csv", [dict(r, moves="lots") for r in synth_runs(runs=1, sizes=(10,), taus=(0,))])
    code, err = _cli(capsys, tmp_path)
    assert code == 2 and len(err) == 1 and "moves" in err[0]
    code, err = _cli(capsys, tmp_path, "--only", "fig9")
    assert code == 2 and len(err) == 1 and "fig9" in err[0]


def test_cli_subprocess_one_line():
    """The real entry point: exit status 2 and a single stderr line, no traceback."""
    p = subprocess.run([sys.executable, "-m", "gcs_mec", "figures", "/nonexistent/sweep"], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr


def test_claims_use_p2p_lower_bound_when_p2p_never_converges():
    rows = [dict(r, converged=False) if r["mode"] == "p2p" else r for r in synth_runs(runs=4, taus=(0,))]
    moves = next(c for c in claims.evaluate(as_columns(rows)) if c.key == "moves")
    assert moves.verdict == stats.HOLDS and any(">=" in d for d in moves.details) and "<=0.5" in "".join(moves.details)
    rows = [dict(r, converged=False) if r["mode"] == "p2p" else r for r in synth_runs(runs=4, taus=(0,), dt_moves=5.0)]
    assert next(c for c in claims.evaluate(as_columns(rows)) if c.key == "moves").verdict == stats.FAILS


def test_sensitivity_line_and_combined_summary(tmp_path):
    rows = synth_runs(runs=6, taus=(0,))
    sens = as_columns([dict(r, iterations=2000, ul_tx=r["ul_tx"] * 3) for r in rows if r["mode"] in ("rw1", "rw2")])
    rw = next(c for c in claims.evaluate(as_columns(rows), sens) if c.key == "random_walk")
    assert "sensitivity, cap 2000: rw1: >=33.0x" in rw.measured
    from gcs_mec.figures.summary import render_combined

    meta = {"seed": 1, "mission": "m.toml", "profile": "paper"}
    text = render_combined({"paper": (rows, sens, meta), "ours": (rows, None, dict(meta, profile="ours"))})
    assert "| paper: measured | paper: verdict | ours: measured | ours: verdict |" in text
    assert text.count("| 4b |") == 1 and "### Claim details (ours)" in text
