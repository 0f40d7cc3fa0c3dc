"""``python -m gcs_mec check-mission``: JSON summary, and exit 2 with one line on bad input."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from gcs_mec.__main__ import main
from missions import OccupancyGrid, builtin_mission
from missions.mapfile import save_map_yaml
from mission_helpers import TINY_TOML, tiny_mission

TOML = TINY_TOML


def _break_image(mode):
    def f(tmp_path):
        pgm = tmp_path / "maps" / "tiny.pgm"
        if mode == "missing":
            pgm.unlink()
        elif mode == "truncated":
            pgm.write_bytes(pgm.read_bytes()[:200])
        else:
            pgm.write_bytes(b"this is not an image\n" * 10)
    return f


def _edit_yaml(old, new):
    def f(tmp_path):
        y = tmp_path / "maps" / "tiny.yaml"
        y.write_text(y.read_text().replace(old, new))
    return f


CASES = {
    "misspelt key": (TOML.replace("antenna_height_m", "antena_height_m"), None, "base_station.antena_height_m", "did you mean"),
    "unknown key": (TOML.replace("[leak]", "[leak]\ncolour = 3"), None, "leak.colour", "unknown key"),
    "missing key": (TOML.replace("alt_m = 100.0", ""), None, "geodetic_origin.alt_m", "missing key"),
    "wrong type": (TOML.replace("lat_deg = 50.0", 'lat_deg = "north"'), None, "geodetic_origin.lat_deg", "number"),
    "table not a table": (TOML.replace("[leak]\nposition_m = [15.25, 3.25]", "").replace("[mission]", 'leak = 3\n[mission]'),
                          None, "leak", "must be a table"),
    "zero motion": (TOML + "[motion]\nv_max_m_per_iter = 0.0\n", None, "motion.v_max_m_per_iter", "> 0"),
    "negative antenna": (TOML.replace("= 8.0", "= -1.0"), None, "base_station.antenna_height_m", "> 0"),
    "lat out of range": (TOML.replace("lat_deg = 50.0", "lat_deg = 95.0"), None, "geodetic_origin.lat_deg", "<= 90"),
    "leak in obstacle": (TOML.replace("[15.25, 3.25]", "[10.0, 7.0]"), None, "leak.position_m", "inside an obstacle"),
    "leak off map": (TOML.replace("[15.25, 3.25]", "[-1.0, 3.25]"), None, "leak.position_m", "off the map"),
    "base in obstacle": (TOML.replace("[2.25, 12.25]", "[6.0, 6.0]"), None, "base_station.position_m", "inside an obstacle"),
    "spawn off map": (TOML.replace("min_m = [1.0, 1.0]", "min_m = [-5.0, 1.0]"), None, "spawn.min_m", "off the map"),
    "spawn unordered": (TOML.replace("min_m = [1.0, 1.0]", "min_m = [19.5, 1.0]"), None, "spawn", "greater than"),
    "spawn no free cell": (TOML.replace("min_m = [1.0, 1.0]", "min_m = [6.0, 6.0]").replace("max_m = [19.0, 14.0]", "max_m = [14.0, 9.0]"),
                           None, "spawn", "no free cell"),
    "extent disagrees": (TOML.replace("[20.0, 15.0]", "[20.0, 30.0]"), None, "map.extent_m", "declared"),
    "extent negative": (TOML.replace("[20.0, 15.0]", "[-20.0, 15.0]"), None, "map.extent_m[0]", "> 0"),
    "bool for a number": (TOML.replace("lat_deg = 50.0", "lat_deg = true"), None, "geodetic_origin.lat_deg", "boolean"),
    "union value": (TOML + "[twin]\nretries_dt2 = \"x\"\n", None, "twin.retries_dt2", "must be one of"),
    "map yaml missing": (TOML.replace("maps/tiny.yaml", "maps/other.yaml"), None, "map.yaml", "not found"),
    "image missing": (TOML, _break_image("missing"), "image", "not found"),
    "image truncated": (TOML, _break_image("truncated"), "image", "truncated"),
    "image garbage": (TOML, _break_image("garbage"), "image", "unreadable"),
    "yaml bad resolution": (TOML, _edit_yaml("resolution: 0.5", "resolution: -0.5"), "resolution", "positive"),
    "yaml unknown key": (TOML, _edit_yaml("negate: 0", "negate: 0\ncolour: 1"), "colour", "unknown key"),
    "yaml misspelt key": (TOML, _edit_yaml("origin:", "orign:"), "orign", "did you mean 'origin'"),
    "yaml nan resolution": (TOML, _edit_yaml("resolution: 0.5", "resolution: .nan"), "resolution", "positive"),
    "yaml invalid": (TOML, _edit_yaml("negate: 0", "negate: [0"), "", "not valid YAML"),
    "yaml not a mapping": (TOML, lambda d: (d / "maps" / "tiny.yaml").write_text("- a\n- b\n"), "", "not a mapping"),
    "invalid toml": (TOML.replace("[leak]", "[leak"), None, "", "not valid TOML"),
    "not utf-8": (None, None, "", "not valid TOML"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_exit_2_one_line(tmp_path, capsys, case):
    text, breaker, field, words = CASES[case]
    path = tiny_mission(tmp_path, text if text is not None else TOML)
    if text is None:
        path.write_bytes(b"\xff\xfe[mission]\n")
    if breaker:
        breaker(tmp_path)
    assert main(["check-mission", str(path), "--no-per"]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("python -m gcs_mec check-mission: error: ")
    assert (f": {field}: " in err) if field else True
    assert words in err and "Traceback" not in err


def test_good_tiny_mission_summary(tmp_path, capsys):
    assert main(["check-mission", str(tiny_mission(tmp_path)), "--no-per"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["map"]["width_cells"] == 40 and s["map"]["height_cells"] == 30
    assert s["map"]["width_m"] == 20.0 and s["map"]["resolution_m"] == 0.5
    assert s["map"]["obstacle_occupancy"] == pytest.approx(200 / 1200, abs=1e-6)
    assert s["free_space"]["connected"] and s["free_space"]["components"] == 1
    assert s["leak"]["cell"] == [30, 6] and s["base_station"]["cell"] == [4, 24]


def test_disconnected_map_is_reported(tmp_path, capsys):
    path = tiny_mission(tmp_path)
    occ = np.zeros((30, 40), bool)
    occ[:, 20] = True  # a wall cuts the map in two: base west, leak east
    save_map_yaml(OccupancyGrid(occ, 0.5, (0.0, 0.0)), tmp_path / "maps" / "tiny.yaml")
    assert main(["check-mission", str(path), "--no-per"]) == 0
    fs = json.loads(capsys.readouterr().out)["free_space"]
    assert fs == {"free_cells": 1170, "connected": False, "components": 2, "leak_reachable_from_base": False}


def test_paper_plant_subprocess_with_per(tmp_path):
    """The real command in a fresh interpreter: the paper's numbers and PER statistics."""
    env = dict(os.environ, SWARM_DT_SITL_CACHE=str(tmp_path))  # cold PER cache, not the user's
    proc = subprocess.run(
        [sys.executable, "-m", "gcs_mec", "check-mission", str(builtin_mission("paper_plant"))],
        capture_output=True, text=True, timeout=120, env=env,
    )
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)
    assert s["map"]["width_cells"] == 600 and s["map"]["width_m"] == 600.0
    assert abs(s["map"]["obstacle_occupancy"] - 0.1371) <= 0.003
    assert s["free_space"]["connected"]
    per = s["per"]
    if per["available"]:
        assert 0.0 <= per["min"] <= per["median"] <= per["max"] <= 1.0
        assert 0.0 <= per["share_free_above_0.5"] <= per["share_free_above_0.1"] <= 1.0
    else:
        assert "per_map" in per["reason"]


def test_missing_file_and_bad_flag_subprocess(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "gcs_mec", "check-mission", str(tmp_path / "nope.toml")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "not found" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "gcs_mec", "check-mission"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
