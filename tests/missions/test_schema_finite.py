"""NaN and +-inf are refused in every float field of the mission schema, with the one-line
``FILE: FIELD: PROBLEM`` error (missions.loader), and check-mission exits 2 on them."""

from __future__ import annotations

import subprocess
import sys
import tomllib
import typing

import pytest
from pydantic import BaseModel

from mission_helpers import TINY_TOML, tiny_mission
from missions import MissionError
from missions.loader import parse_config
from missions.schema import MissionConfig


def _is_float(ann) -> bool:
    if ann is float:
        return True
    return typing.get_origin(ann) is typing.Annotated and typing.get_args(ann)[0] is float


def float_fields(model: type[BaseModel] = MissionConfig, prefix: str = "") -> list[tuple[str, bool]]:
    """Every float leaf of the schema as (dotted path, is a 2-vector)."""
    out = []
    for key, field in model.model_fields.items():
        ann = field.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            out += float_fields(ann, f"{prefix}{key}.")
        elif _is_float(ann):
            out.append((prefix + key, False))
        elif typing.get_origin(ann) is tuple and all(_is_float(a) for a in typing.get_args(ann)):
            out.append((prefix + key, True))
    return out


FIELDS = float_fields()


def test_the_walk_finds_the_fields_of_the_issue():
    names = {f for f, _ in FIELDS}
    assert {"geodetic_origin.alt_m", "pso.r_low", "pso.r_high", "latency.uplink.fixed_s", "leak.position_m"} <= names
    assert len(FIELDS) >= 35  # the schema has 37 float keys (the walk must not miss whole tables)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")], ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("field,vector", FIELDS, ids=[f for f, _ in FIELDS])
def test_non_finite_refused_in_every_float_field(tmp_path, field, vector, bad):
    path = tiny_mission(tmp_path)
    data = tomllib.loads(TINY_TOML)
    *tables, key = field.split(".")
    node = data
    for t in tables:
        node = node.setdefault(t, {})
    node[key] = [bad, 1.0] if vector else bad
    with pytest.raises(MissionError) as exc:
        parse_config(data, path)
    text = str(exc.value)
    expected_field = field + ("[0]" if vector else "")
    assert exc.value.field == expected_field, text
    assert text.startswith(f"{path}: {expected_field}: ") and "finite" in text and "\n" not in text


@pytest.mark.parametrize("table,line", [("geodetic_origin", "alt_m = nan"), ("pso", "r_low = nan"),
                                        ("pso", "r_high = inf"), ("latency.uplink", "fixed_s = -inf")])
def test_check_mission_cli_exit_2_one_line(tmp_path, table, line):
    text = TINY_TOML.replace("alt_m = 100.0", line) if table == "geodetic_origin" else TINY_TOML + f"[{table}]\n{line}\n"
    path = tiny_mission(tmp_path, text)
    p = subprocess.run([sys.executable, "-m", "gcs_mec", "check-mission", str(path), "--no-per"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and p.stdout == ""
    field = f"{table}.{line.split(' = ')[0]}"
    assert p.stderr.count("\n") == 1 and f"{path}: {field}: must be a finite number" in p.stderr, p.stderr
