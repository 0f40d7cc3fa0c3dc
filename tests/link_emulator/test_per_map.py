"""per_map(): shape, range, obstacles, caches, link directions; the per-map CLI."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from link_emulator.__main__ import main as link_main
from link_emulator.per_map import cache_dir, cache_key, clear_memory_cache, mission_layers, per_map
from missions import builtin_mission, load_mission


@pytest.fixture(scope="module")
def plant():
    return load_mission(builtin_mission("paper_plant"))


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SWARM_DT_SITL_CACHE", str(tmp_path / "cache"))
    clear_memory_cache()
    yield
    clear_memory_cache()


def _with_link(mission, **link):
    cfg = mission.config.model_copy(update={"link": mission.config.link.model_copy(update=link)})
    return dataclasses.replace(mission, config=cfg)


def test_shape_range_obstacles_and_meaningful_default(plant):
    per = per_map(plant)
    assert per.shape == plant.grid.shape and per.dtype == np.float64
    assert np.all((per >= 0.0) & (per <= 1.0))
    assert np.all(per[plant.grid.occupied] == 1.0)
    free = per[~plant.grid.occupied]
    bs = plant.base_station_cell
    assert per[bs[1], bs[0]] < 1e-6  # good coverage at the BS
    assert np.median(free) < 0.01  # mostly good ...
    assert 0.02 < np.mean(free > 0.5) < 0.5  # ... with real dead zones
    assert not per.flags.writeable


def test_memory_and_disk_cache(plant):
    t0 = time.perf_counter()
    a = per_map(plant)
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    b = per_map(plant)
    assert b is a and time.perf_counter() - t0 < 0.05
    files = list((cache_dir() / "per_map").glob("*.npy"))
    assert [f.stem for f in files] == [cache_key(plant)]
    clear_memory_cache()
    t0 = time.perf_counter()
    c = per_map(plant)
    assert time.perf_counter() - t0 < max(0.1, cold / 2)
    np.testing.assert_array_equal(a, c)


def test_key_changes_with_link_budget_and_direction(plant):
    assert cache_key(plant) != cache_key(_with_link(plant, ue_tx_power_dbm=3.0))
    assert cache_key(plant, "ul") != cache_key(plant, "dl")


def test_default_dl_equals_ul_and_power_lowers_per(plant):
    # defaults: BS 20 dBm - UE 16 dBm = UE NF 9 dB - BS NF 5 dB -> the paper's single map
    np.testing.assert_allclose(per_map(plant, "dl"), per_map(plant, "ul"), atol=1e-12)
    weak = per_map(_with_link(plant, ue_tx_power_dbm=10.0))
    free = ~plant.grid.occupied
    assert np.all(weak[free] >= per_map(plant)[free] - 1e-12)
    assert weak[free].mean() > per_map(plant)[free].mean()


def test_obstacle_blind_is_all_los_and_never_worse(plant):
    aware = mission_layers(_with_link(plant, shadowing=False))
    blind = mission_layers(_with_link(plant, shadowing=False, obstacle_aware_los=False))
    free = ~plant.grid.occupied
    assert blind.los.all() and 0.0 < aware.los[free].mean() < 1.0
    assert np.all(blind.per[free] <= aware.per[free] + 1e-12)
    assert np.all(aware.shadowing_db == 0.0)


def test_shadowing_is_seeded(plant):
    a = mission_layers(plant).shadowing_db
    b = mission_layers(_with_link(plant, shadowing_seed=2)).shadowing_db
    assert 3.0 < a.std() < 5.5 and not np.allclose(a, b)
    np.testing.assert_array_equal(a, mission_layers(plant).shadowing_db)


def test_bad_direction(plant):
    with pytest.raises(ValueError, match="direction must be 'ul' or 'dl'"):
        per_map(plant, "up")


def test_cli_writes_npy_and_png(tmp_path, capsys):
    out = tmp_path / "out"
    rc = link_main(["per-map", "--mission", str(builtin_mission("paper_plant")), "--out", str(out), "--direction", "dl"])
    assert rc == 0
    per = np.load(out / "per.npy")
    assert per.shape == (600, 600)
    assert (out / "per.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "per map 600x600 (dl)" in capsys.readouterr().out


@pytest.mark.parametrize("argv, needle", [
    (["per-map", "--mission", "no/such/mission.toml", "--out", "x"], "mission file not found"),
    (["per-map", "--mission", "m.toml", "--out", "x", "--direction", "sideways"], "invalid choice"),
    (["per-map", "--out", "x"], "--mission"),
])
def test_cli_usage_errors_exit_2_with_one_line(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    try:
        rc = link_main(argv)
    except SystemExit as exc:
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err
