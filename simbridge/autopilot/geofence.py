"""The geofence, pure (PX4 ``src/modules/navigator/geofence.cpp``): the FENCE list's items ->
inclusion/exclusion polygons and circles, the areas PX4 keeps once loaded, and whether a
position breaches the fence (the areas, GF_MAX_HOR_DIST, GF_MAX_VER_DIST).

Functions of ``Sequence[MissionItem]`` and positions in local NED (``geo.ne_of``); the
stateful part (the 200 ms check, the texts, the GF_ACTION failsafe) is
``geofence_monitor.py``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as M

from .geo import ne_of_e7
from .mission_item import MissionItem

RETURN_POINT = M.MAV_CMD_NAV_FENCE_RETURN_POINT  # 5000
POLYGON_INCLUSION = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION  # 5001
POLYGON_EXCLUSION = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION  # 5002
CIRCLE_INCLUSION = M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION  # 5003
CIRCLE_EXCLUSION = M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION  # 5004
POLYGONS = (POLYGON_INCLUSION, POLYGON_EXCLUSION)
CIRCLES = (CIRCLE_INCLUSION, CIRCLE_EXCLUSION)
INCLUSIONS = (POLYGON_INCLUSION, CIRCLE_INCLUSION)
# the frames geofence.cpp ``insidePolygon`` / ``insideCircle`` accept (NAV_FRAME_GLOBAL[_INT],
# NAV_FRAME_GLOBAL_RELATIVE_ALT[_INT]); a fence ignores altitude
GLOBAL_FRAMES = (
    M.MAV_FRAME_GLOBAL,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    M.MAV_FRAME_GLOBAL_INT,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
)
FLT_EPSILON = 1.1920929e-07  # a GF_MAX_* at or below it is off (geofence.cpp)

# geofence.cpp ``checkHomeRequirementsForGeofence`` / ``checkCurrentPositionRequirements...``
TEXT_NO_HOME = "Geofence invalid, doesn't contain Home position"
TEXT_NO_POSITION = "Geofence invalid, doesn't contain current vehicle position"


@dataclass(frozen=True)
class Area:
    """One inclusion or exclusion area: a polygon (its vertices, north/east m, in order) or a
    circle (``vertices_ne[0]`` its centre, ``radius_m``). ``seq`` is its first item."""

    command: int
    seq: int
    vertices_ne: tuple[tuple[float, float], ...]
    radius_m: float = 0.0

    @property
    def inclusion(self) -> bool:
        return self.command in INCLUSIONS

    def contains(self, n: float, e: float) -> bool:
        """Inside the area: ``insideCircle`` (strictly inside the radius) or ``insidePolygon``
        (PNPOLY, W. R. Franklin: latitude as PX4's y, longitude as its x; only simple
        polygons)."""
        v = self.vertices_ne
        if self.command in CIRCLES:
            dn, de = n - v[0][0], e - v[0][1]
            return dn * dn + de * de < self.radius_m * self.radius_m
        inside = False
        j = len(v) - 1
        for i in range(len(v)):
            (ni, ei), (nj, ej) = v[i], v[j]
            if (ei >= e) != (ej >= e) and n <= (nj - ni) * (e - ei) / (ej - ei) + ni:
                inside = not inside
            j = i
        return inside

    def allows(self, n: float, e: float) -> bool:
        """``checkPointAgainstPolygonCircle``: inside an inclusion, outside an exclusion."""
        return self.contains(n, e) == self.inclusion


@dataclass(frozen=True)
class Parsed:
    """What a FENCE list holds: the areas, and why any items were skipped (one text each)."""

    areas: tuple[Area, ...]
    skipped: tuple[str, ...] = ()


def parse_fence(items: Sequence[MissionItem], lat0_deg: float, lon0_deg: float) -> Parsed:
    """The areas of a FENCE list, walked as ``Geofence::_updateFence``: a polygon is its first
    vertex's param1 (vertex count, rounded) consecutive vertices, a circle one item with its
    radius in param1, a FENCE_RETURN_POINT is skipped. Where PX4 only logs on its console (or
    refuses the upload: ``mavlink_mission.cpp``, fewer than 3 vertices) the area is skipped
    here and the reason given, so that a bad list is never silently a smaller fence."""
    areas: list[Area] = []
    skipped: list[str] = []
    i = 0
    while i < len(items):
        it = items[i]
        cmd = it.command
        if cmd == RETURN_POINT:
            i += 1
            continue
        if cmd in CIRCLES:
            i += 1
            why = _frame_problem(it) or (
                None if it.param1 > 0.0 and math.isfinite(it.param1) else "radius must be > 0"
            )
            if why:
                skipped.append(f"Geofence: circle at item {it.seq} skipped: {why}")
                continue
            areas.append(Area(cmd, it.seq, (ne_of_e7(lat0_deg, lon0_deg, it.x, it.y),), it.param1))
            continue
        if cmd not in POLYGONS:
            skipped.append(f"Geofence: item {it.seq} skipped: command {cmd} is not a fence area")
            i += 1
            continue
        count = int(it.param1 + 0.5) if math.isfinite(it.param1) else 0
        if count <= 0:  # PX4: "Polygon with 0 vertices. Skipping"
            skipped.append(f"Geofence: polygon at item {it.seq} skipped: 0 vertices")
            i += 1
            continue
        verts = items[i : i + count]
        i += count
        why = None
        if count < 3:
            why = f"{count} vertices (3 or more)"
        elif len(verts) < count:
            why = f"{count} vertices announced, {len(verts)} in the list"
        elif any(v.command != cmd for v in verts):
            why = "its vertices are not all of one polygon command"
        else:
            why = next((p for p in map(_frame_problem, verts) if p), None)
        if why:
            skipped.append(f"Geofence: polygon at item {it.seq} skipped: {why}")
            continue
        ne = tuple(ne_of_e7(lat0_deg, lon0_deg, v.x, v.y) for v in verts)
        areas.append(Area(cmd, it.seq, ne))
    return Parsed(tuple(areas), tuple(skipped))


def _frame_problem(it: MissionItem) -> str | None:
    if it.frame in GLOBAL_FRAMES:
        return None
    return f"frame {it.frame} not supported (global frames only)"


def admit(
    areas: Sequence[Area], home_ne: tuple[float, float], pos_ne: tuple[float, float] | None
) -> tuple[tuple[Area, ...], tuple[str, ...]]:
    """The areas PX4 keeps when it loads a fence (``_updateFence``): one that does not allow
    Home is discarded, and, while flying with a GF_ACTION (``pos_ne`` given), one that does not
    allow the vehicle's position; each discard says so as PX4 does."""
    kept: list[Area] = []
    texts: list[str] = []
    for a in areas:
        if not a.allows(*home_ne):
            texts.append(TEXT_NO_HOME)
        elif pos_ne is not None and not a.allows(*pos_ne):
            texts.append(TEXT_NO_POSITION)
        else:
            kept.append(a)
    return tuple(kept), tuple(texts)


@dataclass(frozen=True)
class Breach:
    """``geofence_result``: which limit a position breaks (``Navigator::geofence_breach_check``)."""

    max_dist: bool = False  # GF_MAX_HOR_DIST from Home
    max_alt: bool = False  # GF_MAX_VER_DIST above Home
    custom: bool = False  # the uploaded areas

    @property
    def any(self) -> bool:
        return self.max_dist or self.max_alt or self.custom


NO_BREACH = Breach()
# what commander's HealthAndArmingChecks/checks/geofenceCheck.cpp says of each flag
TEXT_MAX_DIST = "Geofence: exceeding maximum distance to Home"
TEXT_MAX_ALT = "Geofence: exceeding maximum altitude above Home"
TEXT_CUSTOM = "Geofence: approaching or outside geofence"


def check(
    areas: Sequence[Area],
    max_hor_dist_m: float,
    max_ver_dist_m: float,
    pos_ned: Sequence[float],
    home_ned: Sequence[float],
) -> Breach:
    """Whether ``pos_ned`` breaks the fence (``isCloserThanMaxDistToHome``: closer than
    GF_MAX_HOR_DIST; ``isBelowMaxAltitude``: less than GF_MAX_VER_DIST above Home;
    ``isInsidePolygonOrCircle``: every area allows it, an empty fence allows all)."""
    n, e, d = float(pos_ned[0]), float(pos_ned[1]), float(pos_ned[2])
    max_dist = max_hor_dist_m > FLT_EPSILON and not (
        math.hypot(n - home_ned[0], e - home_ned[1]) < max_hor_dist_m
    )
    max_alt = max_ver_dist_m > FLT_EPSILON and not (home_ned[2] - d < max_ver_dist_m)
    custom = not all(a.allows(n, e) for a in areas)
    return Breach(max_dist, max_alt, custom)


def breach_texts(b: Breach) -> list[str]:
    """The texts of the flags ``b`` raises, in geofenceCheck.cpp's order."""
    flags = ((b.max_dist, TEXT_MAX_DIST), (b.max_alt, TEXT_MAX_ALT), (b.custom, TEXT_CUSTOM))
    return [text for on, text in flags if on]
