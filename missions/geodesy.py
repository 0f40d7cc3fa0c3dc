"""Local ENU metres <-> WGS-84, around the mission's geodetic origin (pymap3d)."""

from __future__ import annotations

import numpy as np
import pymap3d

from .schema import GeodeticOrigin


def local_to_geodetic(origin: GeodeticOrigin, east_m, north_m, up_m=0.0):
    """(lat_deg, lon_deg, alt_m) of local ENU points."""
    return pymap3d.enu2geodetic(
        np.asarray(east_m, float), np.asarray(north_m, float), np.asarray(up_m, float),
        origin.lat_deg, origin.lon_deg, origin.alt_m,
    )


def geodetic_to_local(origin: GeodeticOrigin, lat_deg, lon_deg, alt_m):
    """(east_m, north_m, up_m) of WGS-84 points."""
    return pymap3d.geodetic2enu(
        np.asarray(lat_deg, float), np.asarray(lon_deg, float), np.asarray(alt_m, float),
        origin.lat_deg, origin.lon_deg, origin.alt_m,
    )
