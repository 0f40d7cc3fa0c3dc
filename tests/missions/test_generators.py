"""Map generators: determinism, the shipped files, the paper plant's properties."""

import importlib

import numpy as np
import pytest

from missions import builtin_mission, load_mission
from missions.connectivity import label_free
from missions.generators.common import MAPS_DIR

GENERATORS = ["paper_plant", "warehouse_maze", "open_field"]


@pytest.mark.parametrize("name", GENERATORS)
def test_default_seed_rewrites_shipped_map_byte_identically(tmp_path, name, capsys):
    gen = importlib.import_module(f"missions.generators.{name}")
    assert gen.main(["--out", str(tmp_path)]) == 0
    for suffix in (".yaml", ".pgm"):
        assert (tmp_path / f"{name}{suffix}").read_bytes() == (MAPS_DIR / f"{name}{suffix}").read_bytes()
    assert "occupancy" in capsys.readouterr().out


@pytest.mark.parametrize("name", ["paper_plant", "warehouse_maze"])
def test_same_seed_same_map_other_seed_other_map(name):
    gen = importlib.import_module(f"missions.generators.{name}")
    from missions.generators.common import generator_rng

    a = gen.build(generator_rng(11)).occupied
    b = gen.build(generator_rng(11)).occupied
    c = gen.build(generator_rng(12)).occupied
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("seed", [20240613, 1, 2])
def test_paper_plant_occupancy_and_connectivity_for_any_seed(seed):
    from missions.generators import paper_plant
    from missions.generators.common import generator_rng

    grid = paper_plant.build(generator_rng(seed))
    assert grid.shape == (600, 600) and grid.resolution_m == 1.0
    assert abs(grid.occupancy - 0.1371) <= 0.003
    assert label_free(~grid.occupied)[1] == 1
    for pos in (paper_plant.LEAK_M, paper_plant.BASE_M):
        assert grid.is_free(grid.cell_of(np.asarray(pos)))


@pytest.mark.parametrize("name", GENERATORS)
def test_shipped_missions_are_sound(name):
    m = load_mission(builtin_mission(name))
    gen = importlib.import_module(f"missions.generators.{name}")
    assert m.config.leak.position_m == gen.LEAK_M
    assert m.config.base_station.position_m == gen.BASE_M
    assert label_free(~m.grid.occupied)[1] == 1
    assert bool(m.grid.is_free(m.leak_cell)) and bool(m.grid.is_free(m.base_station_cell))
    assert m.spawn_cells.shape[0] > 0.5 * (~m.grid.occupied).sum()


def test_paper_plant_has_structure_near_the_leak():
    """The straight line from base to leak is blocked: a detour is needed."""
    m = load_mission(builtin_mission("paper_plant"))
    assert abs(m.grid.occupancy - 0.1371) <= 0.003
    t = np.linspace(0.0, 1.0, 400)[:, None]
    line = np.asarray(m.config.base_station.position_m) * (1 - t) + np.asarray(m.config.leak.position_m) * t
    assert not m.grid.is_free(m.grid.cell_of(line)).all()


def test_generator_bad_flag_exits_2(capsys):
    from missions.generators import warehouse_maze

    with pytest.raises(SystemExit) as exc:
        warehouse_maze.main(["--seed", "-3"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--seed" in err


def test_regenerate_all_rejects_flags(capsys):
    from missions.generators.__main__ import main

    assert main(["--seed", "1"]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_preview_png_marks_leak_and_base(tmp_path):
    from PIL import Image

    from missions.generators.preview import render_png

    m = load_mission(builtin_mission("warehouse_maze"))
    marks = {"leak": m.config.leak.position_m, "base": m.config.base_station.position_m}
    img = np.asarray(Image.open(render_png(m.grid, tmp_path / "p.png", marks)))
    assert img.shape == (m.grid.height_cells, m.grid.width_cells, 3)
    (lc, lr), (bc, br) = m.leak_cell, m.base_station_cell
    assert tuple(img[m.grid.height_cells - 1 - lr, lc]) == (220, 30, 30)
    assert tuple(img[m.grid.height_cells - 1 - br, bc]) == (30, 90, 220)
    occ_row = np.nonzero(m.grid.occupied[:, 0])[0][0]  # the outer wall, column 0
    assert tuple(img[m.grid.height_cells - 1 - occ_row, 0]) == (60, 60, 60)
