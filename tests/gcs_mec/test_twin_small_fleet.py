"""The small-fleet rule (gcs_mec.twin.small_fleet): pure function, batch engine, flags.

The batch figure of issue 12: 50 seeded runs each with 1 and with 2 vehicles starting
50-150 m from the leak on the paper plant reach the convergence radius within 120 s of
sim time in at least 90 % of runs. With the flag off the engine's rows are untouched.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest

from gcs_mec.__main__ import main
from gcs_mec.batch import run_batch
from gcs_mec.external import ExternalFleet, GuidanceConfig
from gcs_mec.twin import small_fleet as sf
from missions import builtin_mission, load_mission
from mission_helpers import write_tiny_mission


@pytest.fixture(scope="module")
def plant():
    return load_mission(builtin_mission("paper_plant"))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return load_mission(write_tiny_mission(tmp_path_factory.mktemp("tiny")))


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


@pytest.mark.parametrize("n", [1, 2])
def test_lone_and_paired_vehicles_reach_the_leak_within_120_s(plant, n):
    cfg = sf.config_for("auto", mission=plant)
    rows = run_batch(plant, "dt1", n, 0, range(50), 0, small_fleet=cfg, spawn_ring_m=(50.0, 150.0))
    limit = int(120.0 / plant.config.motion.iteration_s)
    ok = [r for r in rows if r["converged"] and r["iterations"] <= limit]
    assert len(ok) >= 45, sorted(r["iterations"] for r in rows)
    assert np.median([r["estimate_error_m"] for r in rows]) < 1.0


def test_flag_off_leaves_rows_unchanged_and_on_changes_them(tiny):
    base = _strip(run_batch(tiny, "dt1", 3, 0, range(4), 5))
    assert _strip(run_batch(tiny, "dt1", 3, 0, range(4), 5, small_fleet=None)) == base
    inactive = sf.config_for("auto", below=3, mission=tiny)  # 3 vehicles are not fewer than 3
    assert _strip(run_batch(tiny, "dt1", 3, 0, range(4), 5, small_fleet=inactive)) == base
    active = _strip(run_batch(tiny, "dt1", 3, 0, range(4), 5, small_fleet=sf.config_for("auto", mission=tiny)))
    assert active != base
    # p2p has no MEC: the rule never applies
    on = sf.config_for("auto", mission=tiny)
    assert _strip(run_batch(tiny, "p2p", 3, 0, range(2), 5, small_fleet=on)) == _strip(run_batch(tiny, "p2p", 3, 0, range(2), 5))


def test_collinear_readings_are_never_trusted_a_triangle_is(plant):
    cfg = sf.SmallFleetConfig(min_readings=3)
    leak = np.array([300.0, 300.0])
    line = np.stack([np.linspace(100, 140, 9), np.full(9, 180.0)], -1)  # ranges 140-240 m, one line
    tri = np.concatenate([line, [[120.0, 200.0], [130.0, 160.0]]])
    batch = sf.init_small_fleet((2,), 11, cfg)
    pos = np.stack([np.concatenate([line, line[-2:]]), tri])
    d = np.linalg.norm(pos - leak, axis=-1)
    batch = sf.record(batch, np.ones((2, 11), bool), pos, d)
    est, rms, sigma, trusted = sf.leak_estimate(batch, cfg)
    assert not trusted[0] and trusted[1]
    assert np.linalg.norm(est[1] - leak) < 0.5 and rms[1] < 1e-6
    assert sigma[0] > 10 * sigma[1]
    # the ring buffer keeps the newest readings
    small = sf.init_small_fleet((), 2, sf.SmallFleetConfig(memory=3))
    for k in range(3):
        small = sf.record(small, np.array([True, k == 1]), np.full((2, 2), float(k)), np.array([k, 10.0 + k]))
    assert sorted(small.d_m.tolist()) == [1.0, 2.0, 11.0] and int(small.head) == 1


def test_guidance_is_obstacle_safe(plant):
    g, cfg = plant.grid, sf.config_for("auto", mission=plant)
    vmax = plant.v_max_cells
    start = np.array([[258, 242]])  # behind the courtyard's west wall
    st = sf.init_small_fleet((), 1, cfg)
    pos_m = g.center_m(np.array([[258, 242], [262, 250], [250, 250], [258, 232], [266, 240]]))
    d = np.linalg.norm(pos_m - np.asarray(plant.config.leak.position_m), axis=-1)
    for p, dd in zip(pos_m, d):
        st = sf.record(st, np.array([True]), p[None], np.array([dd]))
    st, gd = sf.guide(st, g, start, np.array([False]), np.array([True]), np.array([False]), cfg, vmax)
    assert gd.trusted and np.abs(gd.goal[0] - plant.leak_cell).max() <= 1
    assert gd.detour[0] and gd.deliver[0]  # the wall: a planner detour, not a straight line
    from uav_firmware_sim.brain.validation import trap

    assert not trap(g, start, gd.step)[0] and np.hypot(*(gd.step[0] - start[0])) <= vmax + 1e-9
    # a located vehicle is sent nowhere (it holds)
    _, held = sf.guide(st, g, start, np.array([True]), np.array([True]), np.array([False]), cfg, vmax)
    assert not held.deliver[0]


def test_pattern_advances_around_the_best_reading(plant):
    g, cfg = plant.grid, sf.config_for("auto", mission=plant)
    st = sf.init_small_fleet((), 1, cfg)
    here = np.array([[450, 450]])
    st = sf.record(st, np.array([True]), g.center_m(here), np.array([200.0]))
    st, gd = sf.guide(st, g, here, np.array([False]), np.array([True]), np.array([False]), cfg, plant.v_max_cells)
    assert not gd.trusted and int(st.vertex[0]) == 0
    assert abs(np.hypot(*(gd.goal[0] - here[0])) - cfg.pattern_radius_m) <= 1.5
    st = sf.record(st, np.array([True]), g.center_m(gd.goal), np.array([190.0]))
    st, gd2 = sf.guide(st, g, gd.goal, np.array([False]), np.array([True]), np.array([False]), cfg, plant.v_max_cells)
    assert int(st.vertex[0]) == 1 and np.any(gd2.goal != gd.goal)


def test_swarm_and_programmatic_fleets_keep_pso(plant):
    assert GuidanceConfig().small_fleet is None
    fleet = ExternalFleet(plant, lambda s, m: None, lambda: 0.0)
    assert fleet.small is None
    on = ExternalFleet(plant, lambda s, m: None, lambda: 0.0, GuidanceConfig(small_fleet=sf.SmallFleetConfig()))
    assert on.small is not None and on.small.status()["estimate_m"] is None


def test_sweep_flag_off_by_default_and_bad_values_exit_2(tmp_path, capsys):
    mission = write_tiny_mission(tmp_path, max_it=30)
    base = ["sweep", "--mission", str(mission), "--modes", "dt1", "--sizes", "2", "--runs", "2", "--seed", "3",
            "--workers", "1", "--no-progress"]
    assert main([*base, "--out", str(tmp_path / "a")]) == 0
    assert main([*base, "--out", str(tmp_path / "b"), "--small-fleet", "off"]) == 0
    assert main([*base, "--out", str(tmp_path / "c"), "--small-fleet", "auto"]) == 0

    def rows(name):
        with open(tmp_path / name / "runs.csv", newline="") as fh:
            return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(fh)]

    assert rows("a") == rows("b") and rows("a") != rows("c")
    capsys.readouterr()
    for bad in (["--small-fleet", "maybe"], ["--small-fleet-below", "0"]):
        try:
            rc = main([*base, "--out", str(tmp_path / "d"), *bad])
        except SystemExit as exc:
            rc = exc.code
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert rc == 2 and len(err) == 1 and bad[0] in err[0]
