"""Local ENU <-> WGS-84 round trip around each shipped mission's origin."""

import numpy as np
import pytest

from missions import builtin_mission, load_mission
from missions.geodesy import geodetic_to_local, local_to_geodetic


@pytest.mark.parametrize("name", ["paper_plant", "warehouse_maze", "open_field"])
def test_local_wgs84_round_trip_within_1mm(name):
    origin = load_mission(builtin_mission(name)).config.geodetic_origin
    east = np.array([0.0, 0.5, 599.5, 1000.0, -20.0])
    north = np.array([0.0, 299.5, 599.5, 3.0, 1000.0])
    up = np.array([0.0, 10.0, 25.0, 0.0, 3.0])
    lat, lon, alt = local_to_geodetic(origin, east, north, up)
    assert np.all(np.abs(lat - origin.lat_deg) < 0.02)
    e2, n2, u2 = geodetic_to_local(origin, lat, lon, alt)
    assert np.max(np.abs(np.stack([e2 - east, n2 - north, u2 - up]))) < 1e-3


def test_north_is_north():
    origin = load_mission(builtin_mission("paper_plant")).config.geodetic_origin
    lat, lon, _ = local_to_geodetic(origin, 0.0, 100.0, 0.0)
    assert lat > origin.lat_deg and abs(lon - origin.lon_deg) < 1e-9
