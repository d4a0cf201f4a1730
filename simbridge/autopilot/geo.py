"""Latitude/longitude -> local NED about the site's origin: the inverse of the flat-earth map
``messages.geo`` that every global message (GLOBAL_POSITION_INT, GPS_RAW_INT, HOME_POSITION,
HIL_STATE_QUATERNION) uses, so that a fence vertex or a rally point uploaded in degE7 lands
exactly where the vehicle reports that latitude/longitude.

The geofence and Return work in local NED metres: PX4 tests polygons on lat/lon directly
(``geofence.cpp`` ``insidePolygon``, PNPOLY) and circles and distances in a local projection;
on this map lat/lon -> (north, east) is a per-axis scaling, under which PNPOLY's answer does
not change, so testing in metres is the same test.
"""

from __future__ import annotations

import math

from .messages import EARTH_R_M


def ne_of(lat0_deg: float, lon0_deg: float, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """(north, east) in metres of a latitude/longitude, about the origin (lat0, lon0)."""
    n = math.radians(lat_deg - lat0_deg) * EARTH_R_M
    e = math.radians(lon_deg - lon0_deg) * EARTH_R_M * math.cos(math.radians(lat0_deg))
    return n, e


def ne_of_e7(lat0_deg: float, lon0_deg: float, lat_e7: int, lon_e7: int) -> tuple[float, float]:
    """(north, east) of a MISSION_ITEM_INT position (degE7), as ``ne_of``."""
    return ne_of(lat0_deg, lon0_deg, lat_e7 * 1e-7, lon_e7 * 1e-7)
