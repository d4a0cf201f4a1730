"""The geofence (PX4 navigator ``geofence.cpp``, ``Navigator::geofence_breach_check``,
commander ``geofenceCheck.cpp`` and the GF_ACTION failsafe of ``failsafe.cpp`` /
``framework.cpp``): the pure area tests on FENCE items built here, then flights of the in-memory
vehicle that breach a fence in OFFBOARD and get each GF_ACTION."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as M

from simbridge.autopilot import geofence as gf
from simbridge.autopilot.failsafe import GF_ACTIONS, fence_action
from simbridge.autopilot.geo import ne_of
from simbridge.autopilot.geofence import Area, Breach, admit, check, parse_fence
from simbridge.autopilot.geofence_monitor import GEOFENCE_CHECK_INTERVAL_US
from simbridge.autopilot.messages import geo
from simbridge.autopilot.mission_item import FENCE, MissionItem
from simbridge.protocol.px4 import Mode
from tests.fence_helpers import LAT0, LON0, SITE, circle, polygon
from tests.simbridge_helpers import Client, acks, arm_offboard_hover, make_core, texts

I32 = M.MAV_PARAM_TYPE_INT32
SQUARE = ((-15.0, -15.0), (-15.0, 15.0), (15.0, 15.0), (15.0, -15.0))


# ------------------------------------------------------------------ areas, pure
def test_polygon_is_pnpoly_on_north_east_also_concave():
    L = Area(gf.POLYGON_INCLUSION, 0, ((0, 0), (0, 10), (5, 10), (5, 5), (10, 5), (10, 0)))
    assert L.contains(2, 2) and L.contains(8, 2) and L.contains(2, 8)
    assert not L.contains(8, 8)  # the notch of the L
    assert not L.contains(-1, 2) and not L.contains(2, 11)
    assert L.allows(2, 2) and not L.allows(8, 8)
    X = Area(gf.POLYGON_EXCLUSION, 0, L.vertices_ne)
    assert not X.allows(2, 2) and X.allows(8, 8)


def test_circle_is_strictly_inside_its_radius():
    c = Area(gf.CIRCLE_INCLUSION, 0, ((10.0, -5.0),), 4.0)
    assert c.contains(10.0, -5.0) and c.contains(13.99, -5.0)
    assert not c.contains(14.0, -5.0)  # geofence.cpp insideCircle: dx^2 + dy^2 < r^2


def test_latlon_map_is_the_inverse_of_the_vehicle_global_position():
    for n, e in ((0.0, 0.0), (123.4, -56.7), (-2000.0, 1500.0)):
        lat, lon, _ = geo(SITE, n, e, 0.0)
        back = ne_of(LAT0, LON0, lat * 1e-7, lon * 1e-7)
        assert math.isclose(back[0], n, abs_tol=0.012) and math.isclose(back[1], e, abs_tol=0.01)


def test_parse_fence_reads_polygons_and_circles_as_geofence_cpp_walks_them():
    items = [
        MissionItem(0, M.MAV_FRAME_GLOBAL_INT, gf.RETURN_POINT, mission_type=FENCE),
        *polygon(1, SQUARE),
        circle(5, 5.0, 5.0, 3.0, inclusion=False, frame=M.MAV_FRAME_GLOBAL_INT),
        *polygon(6, ((20, 20), (20, 30), (30, 25)), inclusion=False, frame=M.MAV_FRAME_GLOBAL),
    ]
    for i, it in enumerate(items):
        assert it.seq == i
    p = parse_fence(items, LAT0, LON0)
    assert p.skipped == ()
    assert [(a.command, a.seq, len(a.vertices_ne)) for a in p.areas] == [
        (gf.POLYGON_INCLUSION, 1, 4),
        (gf.CIRCLE_EXCLUSION, 5, 1),
        (gf.POLYGON_EXCLUSION, 6, 3),
    ]
    assert p.areas[1].radius_m == 3.0
    for (n, e), (vn, ve) in zip(SQUARE, p.areas[0].vertices_ne):
        assert abs(vn - n) < 0.012 and abs(ve - e) < 0.012


def test_parse_fence_skips_every_bad_area_and_says_why():
    bad = [
        *polygon(0, ((0, 0),), count=0),  # 0 vertices
        *polygon(1, ((0, 0), (0, 5))),  # 2 vertices
        *polygon(3, ((0, 0), (0, 5), (5, 5))[:2], count=3),  # announced 3, list ends
    ]
    p = parse_fence(bad, LAT0, LON0)
    assert p.areas == ()
    assert p.skipped == (
        "Geofence: polygon at item 0 skipped: 0 vertices",
        "Geofence: polygon at item 1 skipped: 2 vertices (3 or more)",
        "Geofence: polygon at item 3 skipped: 3 vertices announced, 2 in the list",
    )
    mixed = polygon(0, SQUARE[:2]) + polygon(2, SQUARE[2:], inclusion=False)
    mixed = [
        MissionItem(i, it.frame, it.command, 4.0, x=it.x, y=it.y) for i, it in enumerate(mixed)
    ]
    local = polygon(0, SQUARE, frame=M.MAV_FRAME_LOCAL_NED)
    others = [
        circle(0, 0, 0, 0.0),
        MissionItem(1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_WAYPOINT),
    ]
    assert parse_fence(mixed, LAT0, LON0).skipped == (
        "Geofence: polygon at item 0 skipped: its vertices are not all of one polygon command",
    )
    assert parse_fence(local, LAT0, LON0).skipped == (
        "Geofence: polygon at item 0 skipped: frame 1 not supported (global frames only)",
    )
    assert parse_fence(others, LAT0, LON0).skipped == (
        "Geofence: circle at item 0 skipped: radius must be > 0",
        "Geofence: item 1 skipped: command 16 is not a fence area",
    )


def test_admit_drops_an_area_without_home_or_without_the_flying_vehicle():
    areas = parse_fence(
        [circle(0, 0, 0, 10.0), circle(1, 30, 0, 5.0), circle(2, 20, 0, 5.0, inclusion=False)],
        LAT0,
        LON0,
    ).areas
    kept, why = admit(areas, (0.0, 0.0), None)
    assert [a.seq for a in kept] == [0, 2] and why == (gf.TEXT_NO_HOME,)
    kept, why = admit(areas, (0.0, 0.0), (20.0, 1.0))  # flying outside 0, inside 2
    assert kept == () and why == (gf.TEXT_NO_POSITION, gf.TEXT_NO_HOME, gf.TEXT_NO_POSITION)


def test_check_limits_and_areas_every_area_must_allow_the_position():
    home = (1.0, 2.0, -0.5)
    assert check((), 0.0, 0.0, (1e4, 1e4, -1e4), home) == Breach()  # all off
    assert check((), 10.0, 0.0, (11.0, 2.0, -3.0), home) == Breach(max_dist=True)  # 10 m: >=
    assert check((), 10.0, 0.0, (10.99, 2.0, -3.0), home) == Breach()
    assert check((), 0.0, 5.0, (0.0, 0.0, -5.5), home) == Breach(max_alt=True)  # 5 m above home
    assert check((), 0.0, 5.0, (0.0, 0.0, -5.49), home) == Breach()
    two = parse_fence([circle(0, 0, 0, 10.0), circle(1, 10, 0, 10.0)], LAT0, LON0).areas
    # geofence.cpp isInsidePolygonOrCircle (PX4 main): checksPass &= every area
    assert not check(two, 0, 0, (5.0, 0.0, 0.0), home).any
    assert check(two, 0, 0, (-5.0, 0.0, 0.0), home) == Breach(custom=True)
    assert gf.breach_texts(Breach(True, True, True)) == [
        "Geofence: exceeding maximum distance to Home",
        "Geofence: exceeding maximum altitude above Home",
        "Geofence: approaching or outside geofence",
    ]


def test_gf_action_table_is_px4s_from_gf_act_param():
    assert {k: (a.action, a.clear, a.delayed) for k, a in GF_ACTIONS.items()} == {
        0: ("none", "condition", False),
        1: ("warn", "condition", False),
        2: ("hold", "mode_change", False),
        3: ("return", "mode_change", True),
        4: ("terminate", "never", False),
        5: ("land", "condition", True),
    }
    assert fence_action(9).action == "warn"  # fromGfActParam default


# ------------------------------------------------------------------ flights
def vehicle(**params):
    core = make_core()
    cl = Client(core)
    for name, value in params.items():
        cl.set_param(name, value, I32 if isinstance(value, int) else M.MAV_PARAM_TYPE_REAL32)
    return core, cl


def fly(core, cl, target, seconds: float, stream: bool = True):
    """Stream a position setpoint at 50 Hz for ``seconds``; returns (output, modes): the mode
    at every setpoint with its time."""
    out, modes = [], []
    for _ in range(int(round(seconds * 50))):
        if stream:
            out += cl.position(*target)
        out += core.advance(20)
        modes.append((core.time_us, core.mode))
    return out, modes


def first(modes, mode):
    return next(t for t, m in modes if m is mode)


def test_max_altitude_breach_in_offboard_holds_then_user_takes_over():
    """GF_ACTION 2 (default): Hold at once (AlwaysModeSwitchOnly, no delay), system CRITICAL;
    a mode change back to OFFBOARD while still outside is PX4's user takeover (no new action
    until the breach clears); a new breach holds again."""
    core, cl = vehicle(GF_MAX_VER_DIST=5.0)
    arm_offboard_hover(core, cl, z=-2.0, settle_s=3.0)
    out, modes = fly(core, cl, (0, 0, -10.0), 6.0)
    assert core.mode is Mode.AUTO_LOITER and core.failsafe.reason == "geofence breached"
    assert core.system_status() == M.MAV_STATE_CRITICAL
    assert texts(out) == ["Geofence: exceeding maximum altitude above Home", "Failsafe activated"]
    assert 5.0 <= -float(core.x[2]) < 6.5  # held where it crossed (within one 200 ms check)
    # user takeover: OFFBOARD again, still above 5 m: it stays OFFBOARD and climbs
    assert acks(cl.command(176, 1, 6, 0))[0].result == M.MAV_RESULT_ACCEPTED
    out, modes = fly(core, cl, (0, 0, -8.0), 5.0)
    assert {m for _, m in modes} == {Mode.OFFBOARD} and core.failsafe is None
    assert abs(float(core.x[2]) + 8.0) < 0.3 and texts(out) == []
    fly(core, cl, (0, 0, -2.0), 6.0)  # back inside: the breach clears
    assert core.geofence.state == "idle"
    out, modes = fly(core, cl, (0, 0, -10.0), 6.0)
    assert core.mode is Mode.AUTO_LOITER and "Failsafe activated" in texts(out)


def test_return_holds_com_fail_act_t_then_returns_home_and_lands():
    """GF_ACTION 3: allow_user_takeover Auto -> Hold of COM_FAIL_ACT_T first ("Failsafe
    activated: entering Hold for 5 seconds"), then Return (failsafe.cpp fromGfActParam,
    framework.cpp checkFailsafe / getSelectedAction / notifyUser)."""
    core, cl = vehicle(GF_ACTION=3, GF_MAX_HOR_DIST=10.0, RTL_RETURN_ALT=4.0)
    arm_offboard_hover(core, cl, z=-3.0, settle_s=3.0)
    out, modes = fly(core, cl, (20.0, 0, -3.0), 12.0)
    t_hold, t_rtl = first(modes, Mode.AUTO_LOITER), first(modes, Mode.AUTO_RTL)
    assert abs((t_rtl - t_hold) - 5_000_000) <= 40_000
    assert texts(out) == [
        "Geofence: exceeding maximum distance to Home",
        "Failsafe activated: entering Hold for 5 seconds",
        "Failsafe activated",
    ]
    _, modes = fly(core, cl, (20.0, 0, -3.0), 20.0)
    assert core.landed and math.hypot(float(core.x[0]), float(core.x[1])) < 0.5


def test_land_ends_when_the_breach_clears_and_offboard_comes_back():
    """GF_ACTION 5 with COM_FAIL_ACT_T 0: Land at once; Land's clear condition is the default
    WhenConditionClears, so below GF_MAX_VER_DIST again the vehicle is back in the mode the
    user had (OFFBOARD, its stream still alive) - which climbs it out again."""
    core, cl = vehicle(GF_ACTION=5, GF_MAX_VER_DIST=5.0, COM_FAIL_ACT_T=0.0)
    arm_offboard_hover(core, cl, z=-3.0, settle_s=3.0)
    _, modes = fly(core, cl, (0, 0, -7.0), 14.0)
    seq = [m for i, (_, m) in enumerate(modes) if i == 0 or m is not modes[i - 1][1]]
    assert seq[:4] == [Mode.OFFBOARD, Mode.AUTO_LAND, Mode.OFFBOARD, Mode.AUTO_LAND]
    assert -float(core.x[2]) < 6.5


def test_terminate_cuts_the_motors_and_arming_stays_refused():
    core, cl = vehicle(GF_ACTION=4, GF_MAX_HOR_DIST=5.0)
    arm_offboard_hover(core, cl, z=-3.0, settle_s=3.0)
    out, _ = fly(core, cl, (10.0, 0, -3.0), 3.0)
    assert not core.armed and max(core.omega_cmd) <= core.vehicle.omega_min_rad_s + 1e-9
    assert texts(out)[-3:] == [
        "Geofence: exceeding maximum distance to Home",
        "Failsafe activated",
        "Flight termination active",
    ]
    assert acks(cl.command(400, 1))[0].result == M.MAV_RESULT_TEMPORARILY_REJECTED


def test_warning_only_says_so_on_every_new_breach_and_no_action_checks_nothing():
    core, cl = vehicle(GF_ACTION=1, GF_MAX_VER_DIST=4.0)
    arm_offboard_hover(core, cl, z=-2.0, settle_s=3.0)
    out, modes = fly(core, cl, (0, 0, -6.0), 5.0)
    out2, _ = fly(core, cl, (0, 0, -2.0), 5.0)
    out3, modes3 = fly(core, cl, (0, 0, -6.0), 5.0)
    assert {m for _, m in modes + modes3} == {Mode.OFFBOARD} and core.failsafe is None
    warn = ["Geofence: exceeding maximum altitude above Home", "Failsafe activated"]
    assert texts(out) == warn and texts(out2) == [] and texts(out3) == warn
    cl.set_param("GF_ACTION", 0, I32)
    fly(core, cl, (0, 0, -2.0), 4.0)
    out, modes = fly(core, cl, (0, 0, -6.0), 4.0)
    assert texts(out) == [] and core.geofence.breach == Breach()


def test_inclusion_polygon_breach_and_no_arming_outside_it():
    """An inclusion square of 30 m about home: flying out holds at its edge; landed outside
    (after a takeover) the arming check refuses (geofenceCheck.cpp, NavModes::All)."""
    core, cl = vehicle()
    core.set_fence(polygon(0, SQUARE))
    assert len(core.geofence.areas) == 1
    arm_offboard_hover(core, cl, z=-3.0, settle_s=3.0)
    out, _ = fly(core, cl, (25.0, 0, -3.0), 8.0)
    assert core.mode is Mode.AUTO_LOITER and 15.0 <= float(core.x[0]) < 17.5
    assert texts(out) == ["Geofence: approaching or outside geofence", "Failsafe activated"]
    assert acks(cl.command(176, 1, 6, 0))[0].result == M.MAV_RESULT_ACCEPTED  # takeover
    fly(core, cl, (20.0, 0, -3.0), 4.0)
    assert acks(cl.command(21))[0].result == M.MAV_RESULT_ACCEPTED  # NAV_LAND
    fly(core, cl, (20.0, 0, -3.0), 12.0, stream=False)
    assert core.landed and not core.armed and float(core.x[0]) > 15.0
    assert acks(cl.command(176, 1, 4, 3))[0].result == M.MAV_RESULT_ACCEPTED  # Hold
    out = cl.command(400, 1)
    assert acks(out)[0].result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert "".join(texts(out)) == "Arming denied: Geofence: approaching or outside geofence"


def test_a_fence_without_home_or_without_the_flying_vehicle_is_not_loaded():
    core, cl = vehicle()
    assert core.set_fence([circle(0, 40, 0, 5.0)]) == ()
    assert texts(core.advance(1)) == ["Geofence invalid, doesn't contain Home position"]
    arm_offboard_hover(core, cl, z=-3.0, settle_s=4.0)
    fly(core, cl, (10.0, 0, -3.0), 5.0)
    core.set_fence([circle(0, 10, 0, 3.0, inclusion=False)])
    out = core.advance(1)
    assert core.geofence.areas == ()
    assert "".join(texts(out)) == "Geofence invalid, doesn't contain current vehicle position"
    core.set_fence([circle(0, 30, 0, 3.0, inclusion=False), *polygon(1, SQUARE)])
    assert len(core.geofence.areas) == 2 and core.mode is Mode.OFFBOARD


def test_no_global_position_no_geofence():
    """No GPS (--no-gps): the navigator has no global position to test (PX4 returns from
    geofence_breach_check without one)."""
    core = make_core(gps=False)
    cl = Client(core)
    cl.set_param("GF_MAX_VER_DIST", 3.0)
    arm_offboard_hover(core, cl, z=-2.0, settle_s=3.0)
    out, modes = fly(core, cl, (0, 0, -5.0), 4.0)
    assert {m for _, m in modes} == {Mode.OFFBOARD} and texts(out) == []


def test_the_check_runs_every_200_ms_of_vehicle_time():
    """navigator_main.cpp GEOFENCE_CHECK_INTERVAL_US: a breach acts at the next check."""
    core, cl = vehicle(GF_MAX_VER_DIST=1.0)
    runs = []
    run = core.geofence.run
    core.geofence.run = lambda: (runs.append(core.time_us), run())
    core.advance(1000)
    assert GEOFENCE_CHECK_INTERVAL_US == 200_000
    assert [b - a for a, b in zip(runs, runs[1:])] == [200_000] * (len(runs) - 1)
    assert len(runs) == 5
