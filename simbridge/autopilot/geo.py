"""The one flat-earth map between local NED about the site's origin and latitude/longitude:
``geo`` is what every global message (GLOBAL_POSITION_INT, GPS_RAW_INT, HOME_POSITION,
HIL_STATE_QUATERNION) reports, ``ne_of`` / ``ned_of`` its inverse, so that a mission item, a
fence vertex, a rally point, a go-to or a global setpoint lands exactly where the vehicle reports
that latitude/longitude.

The geofence and Return work in local NED metres: PX4 tests polygons on lat/lon directly
(``geofence.cpp`` ``insidePolygon``, PNPOLY) and circles and distances in a local projection;
on this map lat/lon -> (north, east) is a per-axis scaling, under which PNPOLY's answer does
not change, so testing in metres is the same test.
"""

from __future__ import annotations

import math

EARTH_R_M = 6378137.0


def geo(site, n: float, e: float, d: float) -> tuple[int, int, int]:
    """Local NED about home -> (lat e7, lon e7, alt mm AMSL), flat earth (``site``: a
    ``messages.Site``)."""
    lat0 = math.radians(site.home_lat_deg)
    lat = site.home_lat_deg + math.degrees(n / EARTH_R_M)
    lon = site.home_lon_deg + math.degrees(e / (EARTH_R_M * math.cos(lat0)))
    alt_mm = int(round((site.home_alt_m - d) * 1000))
    return int(round(lat * 1e7)), int(round(lon * 1e7)), alt_mm


def ned_of(site, lat_deg: float, lon_deg: float, alt_amsl_m: float):
    """(lat deg, lon deg, alt m AMSL) -> local NED about the site's home: the inverse of
    ``geo`` (what a go-to, an orbit centre or a global setpoint means)."""
    n, e = ne_of(site.home_lat_deg, site.home_lon_deg, lat_deg, lon_deg)
    return n, e, site.home_alt_m - alt_amsl_m


def ne_of(lat0_deg: float, lon0_deg: float, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """(north, east) in metres of a latitude/longitude, about the origin (lat0, lon0)."""
    n = math.radians(lat_deg - lat0_deg) * EARTH_R_M
    e = math.radians(lon_deg - lon0_deg) * EARTH_R_M * math.cos(math.radians(lat0_deg))
    return n, e


def ne_of_e7(lat0_deg: float, lon0_deg: float, lat_e7: int, lon_e7: int) -> tuple[float, float]:
    """(north, east) of a MISSION_ITEM_INT position (degE7), as ``ne_of``."""
    return ne_of(lat0_deg, lon0_deg, lat_e7 * 1e-7, lon_e7 * 1e-7)
