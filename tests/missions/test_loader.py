"""The one mission loader: round trip, and one readable MissionError per bad input."""

import numpy as np
import pytest

from missions import Mission, MissionError, builtin_mission, load_mission
from missions.mapfile import load_map_yaml, save_map_yaml
from missions.schema import Motion, Pso
from mission_helpers import TINY_TOML, tiny_mission

TOML = TINY_TOML


def test_round_trip(tmp_path):
    m = load_mission(tiny_mission(tmp_path))
    assert isinstance(m, Mission) and m.name == "tiny"
    assert m.grid.shape == (30, 40) and m.grid.resolution_m == 0.5
    assert list(m.leak_cell) == [30, 6] and list(m.base_station_cell) == [4, 24]
    assert m.v_max_cells == pytest.approx(10.0)
    assert m.config.pso == Pso() and m.config.motion == Motion()  # defaults fill the tables left out
    out = tmp_path / "copy"
    out.mkdir()
    back = load_map_yaml(save_map_yaml(m.grid, out / "tiny.yaml"))
    assert np.array_equal(back.occupied, m.grid.occupied) and back.origin_m == m.grid.origin_m
    assert m.spawn_cells.shape == (int((~m.grid.occupied[2:28, 2:38]).sum()), 2)
    assert m.grid.is_free(m.spawn_cells).all()


def test_config_is_frozen(tmp_path):
    m = load_mission(tiny_mission(tmp_path))
    with pytest.raises(Exception):
        m.config.leak.position_m = (1.0, 1.0)


@pytest.mark.parametrize(
    "old,new,field,words",
    [
        ("position_m = [15.25, 3.25]", "positon_m = [15.25, 3.25]", "leak.positon_m", "did you mean 'position_m'"),
        ("position_m = [15.25, 3.25]", "", "leak.position_m", "missing key"),
        ("[spawn]", "[spwan]\n[spawn]", "spwan", "did you mean 'spawn'"),
        ("antenna_height_m = 8.0", "antenna_height_m = -8.0", "base_station.antenna_height_m", "must be > 0"),
        ("antenna_height_m = 8.0", 'antenna_height_m = "high"', "base_station.antenna_height_m", "must be a number"),
        ("position_m = [15.25, 3.25]", "position_m = [15.25, 3.25, 1.0]", "leak.position_m", "must have 2 items"),
        ("position_m = [15.25, 3.25]", "position_m = [nan, 3.25]", "leak.position_m[0]", "finite"),
        ("position_m = [15.25, 3.25]", "position_m = [12.25, 7.25]", "leak.position_m", "inside an obstacle"),
        ("position_m = [2.25, 12.25]", "position_m = [40.0, 12.25]", "base_station.position_m", "off the map"),
        ("max_m = [19.0, 14.0]", "max_m = [19.0, 40.0]", "spawn.max_m", "off the map"),
        ("min_m = [1.0, 1.0]\nmax_m = [19.0, 14.0]", "min_m = [6.0, 6.0]\nmax_m = [14.0, 9.0]", "spawn", "no free cell"),
        ("extent_m = [20.0, 15.0]", "extent_m = [600.0, 600.0]", "map.extent_m", "declared"),
        ('yaml = "maps/tiny.yaml"', 'yaml = "maps/none.yaml"', "map.yaml", "not found"),
    ],
)
def test_bad_mission_names_the_field(tmp_path, old, new, field, words):
    assert old in TOML
    path = tiny_mission(tmp_path, TOML.replace(old, new))
    with pytest.raises(MissionError) as exc:
        load_mission(path)
    assert exc.value.field == field
    assert words in str(exc.value) and "\n" not in str(exc.value)
    assert str(path) in str(exc.value)


def test_builtin_mission_path():
    assert builtin_mission("paper_plant").name == "paper_plant.toml"
    assert builtin_mission("paper_plant").is_file()
