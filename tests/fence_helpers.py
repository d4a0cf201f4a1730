"""FENCE and RALLY items built in the tests: positions given in local NED metres about the
simbridge site's origin, turned into MISSION_ITEM_INT degE7 by the vehicle's own flat-earth map
(``messages.geo``), so that an item at (n, e) is where the vehicle reports (n, e) to be."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as M

from simbridge.autopilot.messages import Site, geo
from simbridge.autopilot.mission_item import FENCE, RALLY, MissionItem
from simbridge.core import CoreConfig
from simbridge.model.vehicle import load_vehicle

_CFG = CoreConfig(load_vehicle("paper_quad"))
SITE = Site(1, _CFG.home_lat_deg, _CFG.home_lon_deg, _CFG.home_alt_m, 0, 9.81)
LAT0, LON0, ALT0 = _CFG.home_lat_deg, _CFG.home_lon_deg, _CFG.home_alt_m
REL_INT = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def at(n: float, e: float) -> tuple[int, int]:
    lat, lon, _ = geo(SITE, n, e, 0.0)
    return lat, lon


def polygon(seq0: int, pts, inclusion: bool = True, frame: int = REL_INT, count=None) -> list:
    cmd = (
        M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
        if inclusion
        else M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
    )
    n = len(pts) if count is None else count
    return [
        MissionItem(seq0 + i, frame, cmd, float(n), x=at(*p)[0], y=at(*p)[1], mission_type=FENCE)
        for i, p in enumerate(pts)
    ]


def circle(seq: int, n: float, e: float, r: float, inclusion: bool = True, frame=REL_INT):
    cmd = (
        M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION if inclusion else M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
    )
    lat, lon = at(n, e)
    return MissionItem(seq, frame, cmd, float(r), x=lat, y=lon, mission_type=FENCE)


def rally_point(seq: int, n: float, e: float, alt: float = 0.0, frame: int = REL_INT):
    lat, lon = at(n, e)
    return MissionItem(
        seq, frame, M.MAV_CMD_NAV_RALLY_POINT, x=lat, y=lon, z=alt, mission_type=RALLY
    )
