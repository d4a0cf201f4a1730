"""Rally points used by Return (PX4 ``rtl.cpp`` ``RTL::findRtlDestination``,
``setSafepointAsDestination``): the destination choice on RALLY items built here, then Return
flown by the in-memory vehicle to the closest rally point, commanded and as the geofence's
Return action."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as M

from simbridge.autopilot.mission_item import RALLY, MissionItem
from simbridge.autopilot.rally import RallyPoint, parse_rally, rtl_destination
from simbridge.protocol.px4 import Mode
from tests.fence_helpers import ALT0, LAT0, LON0, rally_point
from tests.simbridge_helpers import Client, acks, arm_offboard_hover, make_core, texts

I32 = M.MAV_PARAM_TYPE_INT32
HOME = (0.0, 0.0, 0.0)


def points(*ne_alt, relative=True):
    return tuple(RallyPoint(i, n, e, a, relative, ALT0) for i, (n, e, a) in enumerate(ne_alt))


# ------------------------------------------------------------------ the choice, pure
def test_home_without_rally_points():
    d = rtl_destination((), 0, (30.0, 5.0, -10.0), HOME)
    assert d.ned is HOME and d.rally_seq is None


def test_the_closest_of_home_and_the_rally_points():
    pts = points((40.0, 0.0, 0.0), (-50.0, 0.0, 0.0), (30.0, 30.0, 0.0))
    assert rtl_destination(pts, 0, (35.0, 2.0, -5.0), HOME).rally_seq == 0
    assert rtl_destination(pts, 0, (-30.0, 0.0, -5.0), HOME).rally_seq == 1
    assert rtl_destination(pts, 0, (5.0, 1.0, -5.0), HOME).rally_seq is None  # home closest


def test_rally_points_near_home_and_barely_closer_ones_are_not_chosen():
    # rtl.cpp: a safe point within 10 m of Home is not a destination; one must be closer
    # than the best so far by MIN_DIST_THRESHOLD (2 m)
    near_home = points((9.0, 0.0, 0.0))
    assert rtl_destination(near_home, 0, (9.0, 0.0, -5.0), HOME).rally_seq is None
    barely = points((21.0, 0.0, 0.0))  # vehicle at 10.5: home 10.5 m, rally 10.5 m
    assert rtl_destination(barely, 0, (10.5, 0.0, -5.0), HOME).rally_seq is None
    assert rtl_destination(barely, 0, (13.0, 0.0, -5.0), HOME).rally_seq == 0  # 8 + 2 < 13


def test_rtl_type_1_prefers_a_rally_point_even_farther_than_home():
    pts = points((-60.0, 0.0, 0.0))
    assert rtl_destination(pts, 0, (5.0, 0.0, -5.0), HOME).rally_seq is None
    assert rtl_destination(pts, 1, (5.0, 0.0, -5.0), HOME).rally_seq == 0
    assert rtl_destination((), 1, (5.0, 0.0, -5.0), HOME).ned is HOME  # nothing else: home


def test_relative_altitude_is_above_home_when_return_starts_amsl_is_fixed():
    home = (0.0, 0.0, -3.0)  # armed on a 3 m roof
    rel = points((40.0, 0.0, 10.0))
    amsl = points((40.0, 0.0, ALT0 + 10.0), relative=False)
    assert rtl_destination(rel, 0, (40.0, 0.0, -5.0), home).ned == (40.0, 0.0, -13.0)
    assert rtl_destination(amsl, 0, (40.0, 0.0, -5.0), home).ned == (40.0, 0.0, -10.0)


def test_parse_rally_frames_and_other_commands():
    items = [
        rally_point(0, 40.0, 10.0, 5.0),
        rally_point(1, -20.0, 0.0, ALT0 + 2.0, frame=M.MAV_FRAME_GLOBAL_INT),
        rally_point(2, 0.0, 30.0, 0.0, frame=M.MAV_FRAME_LOCAL_NED),
        MissionItem(
            3, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_LOITER_TO_ALT, mission_type=RALLY
        ),
    ]
    pts, skipped = parse_rally(items, LAT0, LON0, ALT0)
    assert [(p.seq, p.relative) for p in pts] == [(0, True), (1, False)]
    assert abs(pts[0].n - 40.0) < 0.012 and abs(pts[0].e - 10.0) < 0.012
    assert pts[0].down_m(-1.0) == -6.0 and math.isclose(pts[1].down_m(-1.0), -2.0)
    assert skipped == ("RTL: unsupported MAV_FRAME (1), rally point 2 skipped",)


# ------------------------------------------------------------------ flights
def fly(core, cl, target, seconds: float, stream: bool = True):
    out = []
    for _ in range(int(round(seconds * 50))):
        if stream:
            out += cl.position(*target)
        out += core.advance(20)
    return out


def vehicle(**params):
    core = make_core()
    cl = Client(core)
    for name, value in params.items():
        cl.set_param(name, value, I32 if isinstance(value, int) else M.MAV_PARAM_TYPE_REAL32)
    return core, cl


def test_return_lands_at_the_closest_rally_point_above_its_altitude():
    """NAV_RETURN_TO_LAUNCH with a rally point at (30, 10), 2 m above home: climb to
    RTL_RETURN_ALT above it, fly there, land there (the far one and home are not chosen)."""
    core, cl = vehicle(RTL_RETURN_ALT=4.0)
    pts = core.set_rally([rally_point(0, 30.0, 10.0, 2.0), rally_point(1, -60.0, 0.0, 0.0)])
    assert len(pts) == 2
    arm_offboard_hover(core, cl, z=-3.0, settle_s=3.0)
    fly(core, cl, (25.0, 5.0, -3.0), 6.0)
    assert acks(cl.command(20))[0].result == M.MAV_RESULT_ACCEPTED
    assert core.mode is Mode.AUTO_RTL
    peak = 0.0
    for _ in range(30):
        core.advance(1000)
        peak = max(peak, -float(core.x[2]))
        if core.landed:
            break
    assert core.landed
    assert math.hypot(float(core.x[0]) - 30.0, float(core.x[1]) - 10.0) < 0.5
    assert 5.7 < peak < 6.5  # 2 m + RTL_RETURN_ALT 4 m
    assert core.nav.rtl_dest[:2] == (core.nav.rally[0].n, core.nav.rally[0].e)


def test_geofence_return_flies_to_the_rally_point_and_clearing_the_list_restores_home():
    core, cl = vehicle(GF_ACTION=3, GF_MAX_HOR_DIST=20.0, COM_FAIL_ACT_T=0.0, RTL_RETURN_ALT=3.0)
    core.set_rally([rally_point(0, 15.0, 15.0, 0.0)])
    arm_offboard_hover(core, cl, z=-3.0, settle_s=3.0)
    out = fly(core, cl, (30.0, 0.0, -3.0), 6.0)
    assert core.mode is Mode.AUTO_RTL and "Failsafe activated" in texts(out)
    for _ in range(30):
        core.advance(1000)
        if core.landed:
            break
    assert core.landed and math.hypot(float(core.x[0]) - 15.0, float(core.x[1]) - 15.0) < 0.5
    assert core.set_rally([]) == () and core.nav.rally == ()
