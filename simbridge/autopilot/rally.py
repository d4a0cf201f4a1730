"""Rally points and Return's destination, pure (PX4 ``src/modules/navigator/rtl.cpp``
``RTL::findRtlDestination`` and ``setSafepointAsDestination``): the RALLY list's
NAV_RALLY_POINT items in local NED, and the place Return flies to: Home, or the closest rally
point when it is closer (RTL_TYPE 0, PX4's default), or rally points only (RTL_TYPE 1).

PX4's mission-landing destinations (RTL_TYPE 1 and 3 with a DO_LAND_START, RTL_TYPE 2's
mission path) need a mission with a landing sequence: simbridge has none, so Return never
chooses one (RTL_TYPE 2 and 3 choose as 0; docs/geofence.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as M

from .geo import ne_of_e7
from .mission_item import MissionItem

RALLY_POINT = M.MAV_CMD_NAV_RALLY_POINT  # 5100
# rtl.cpp: a safe point this close to Home is not a destination of its own
MAX_DIST_FROM_HOME_FOR_LAND_APPROACHES_M = 10.0
MIN_DIST_THRESHOLD_M = 2.0  # a destination must be this much closer than the best so far
AMSL_FRAMES = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
RELATIVE_FRAMES = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
RTL_TYPE_RALLY_ONLY = 1  # rtl_params.c: "Return to closest mission landing or rally point"


@dataclass(frozen=True)
class RallyPoint:
    """One rally point: north/east m about the site's origin and its altitude, AMSL or above
    Home (``setSafepointAsDestination``: MAV_FRAME_GLOBAL or GLOBAL_RELATIVE_ALT)."""

    seq: int
    n: float
    e: float
    alt_m: float
    relative: bool
    origin_alt_m: float  # AMSL of the NED origin (messages.geo)

    def down_m(self, home_down_m: float) -> float:
        """The point's NED down with Home at ``home_down_m`` (a relative altitude is above
        Home as it is when Return starts, not when the point was uploaded)."""
        return home_down_m - self.alt_m if self.relative else self.origin_alt_m - self.alt_m


def parse_rally(
    items: Sequence[MissionItem], lat0_deg: float, lon0_deg: float, origin_alt_m: float
) -> tuple[tuple[RallyPoint, ...], tuple[str, ...]]:
    """The rally points of a RALLY list, and a text for each item Return cannot use. Other
    commands (PX4 reads NAV_LOITER_TO_ALT there as VTOL landing approaches) are not
    destinations; a rally point in another frame is skipped with PX4's "RTL: unsupported
    MAV_FRAME" (PX4 says it when Return picks that point)."""
    points: list[RallyPoint] = []
    skipped: list[str] = []
    for it in items:
        if it.command != RALLY_POINT:
            continue
        if it.frame not in AMSL_FRAMES + RELATIVE_FRAMES or not math.isfinite(it.z):
            skipped.append(f"RTL: unsupported MAV_FRAME ({it.frame}), rally point {it.seq} skipped")
            continue
        n, e = ne_of_e7(lat0_deg, lon0_deg, it.x, it.y)
        points.append(
            RallyPoint(it.seq, n, e, float(it.z), it.frame in RELATIVE_FRAMES, origin_alt_m)
        )
    return tuple(points), tuple(skipped)


@dataclass(frozen=True)
class Destination:
    """Where Return goes: NED (north, east, down) and the rally point's seq, or None for Home."""

    ned: tuple[float, float, float]
    rally_seq: int | None = None


def rtl_destination(
    points: Sequence[RallyPoint], rtl_type: int, pos_ned: Sequence[float], home_ned: tuple
) -> Destination:
    """``RTL::findRtlDestination`` for a multicopter: Home, unless a rally point more than
    10 m from Home is closer (by more than 2 m) to the vehicle; RTL_TYPE 1 does not count Home
    as a candidate (with no rally point it stays the destination, as in PX4)."""
    best = Destination(home_ned)
    px, py = float(pos_ned[0]), float(pos_ned[1])
    hx, hy = home_ned[0], home_ned[1]
    min_dist = math.inf if rtl_type == RTL_TYPE_RALLY_ONLY else math.hypot(px - hx, py - hy)
    for p in points:
        if math.hypot(p.n - hx, p.e - hy) <= MAX_DIST_FROM_HOME_FOR_LAND_APPROACHES_M:
            continue
        dist = math.hypot(px - p.n, py - p.e)
        if dist + MIN_DIST_THRESHOLD_M < min_dist:
            min_dist = dist
            best = Destination((p.n, p.e, p.down_m(home_ned[2])), p.seq)
    return best
