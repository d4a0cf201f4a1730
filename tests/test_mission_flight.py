"""AUTO_MISSION flown by simbridge's navigator as PX4's (navigator/mission.cpp,
mission_block.cpp): take-off, waypoints with acceptance radius, hold time and heading,
DO_CHANGE_SPEED, NAV_LOITER_TIME, DO_JUMP, NAV_RETURN_TO_LAUNCH, NAV_LAND; MISSION_START,
MISSION_CURRENT and MISSION_ITEM_REACHED. In memory, vehicle time."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as M

from simbridge.core import GCS, Mode
from simbridge.model.quat import yaw_of
from tests.mission_helpers import item, upload
from tests.simbridge_helpers import Client, acks, make_core, of_type, texts

MISSION_FRAME = M.MAV_FRAME_MISSION


def fly(core, seconds: float, every_ms: int = 20, until=None):
    """Advance ``seconds`` of vehicle time; per slice: (t_s, pos, yaw, output)."""
    log = []
    for _ in range(int(seconds * 1000 / every_ms)):
        out = core.advance(every_ms)
        x = core.x
        log.append((core.time_s, tuple(float(v) for v in x[0:3]), yaw_of(tuple(x[6:10])), out))
        if until is not None and until(core):
            break
    return log


def reached(log) -> list[tuple[float, int]]:
    return [(t, m.seq) for t, _, _, out in log for m in of_type(out, "MISSION_ITEM_REACHED", GCS)]


def first_reached(log) -> dict[int, float]:
    seen: dict[int, float] = {}
    for t, seq in reached(log):
        seen.setdefault(seq, t)
    return seen


def pos_at(log, t_s):
    return min(log, key=lambda r: abs(r[0] - t_s))


def start(core, cl, how="mission_start"):
    if how == "mission_start":
        out = cl.command(M.MAV_CMD_MISSION_START, 0, 0)
    else:
        out = cl.command(176, 1, 4, 4)
        assert acks(out)[0].result == M.MAV_RESULT_ACCEPTED
        out = cl.command(400, 1)
    assert acks(out)[0].result == M.MAV_RESULT_ACCEPTED, texts(out)
    assert core.armed and core.mode is Mode.AUTO_MISSION


def test_full_mission_takeoff_waypoints_hold_yaw_speed_loiter_land_then_disarm():
    core = make_core()
    cl = Client(core)
    items = [
        item(core, 0, M.MAV_CMD_NAV_TAKEOFF, alt=3.0),
        item(core, 1, M.MAV_CMD_NAV_WAYPOINT, 8.0, 0.0, 3.0, p1=2.0, p2=0.5),  # hold 2 s
        item(core, 2, M.MAV_CMD_DO_CHANGE_SPEED, p1=1, p2=1.0, frame=MISSION_FRAME),
        item(core, 3, M.MAV_CMD_NAV_WAYPOINT, 8.0, 8.0, 4.0, p4=90.0),  # heading east
        item(core, 4, M.MAV_CMD_NAV_LOITER_TIME, 0.0, 8.0, 3.0, p1=3.0),
        item(core, 5, M.MAV_CMD_NAV_LAND, 0.0, 8.0),
    ]
    assert of_type(upload(cl, items), "MISSION_ACK")[0].type == M.MAV_MISSION_ACCEPTED
    start(core, cl)
    log = fly(core, 90.0, until=lambda c: not c.armed)
    seen = first_reached(log)
    assert sorted(seen) == [0, 1, 2, 3, 4, 5]
    order = [seq for seq, _ in sorted(seen.items(), key=lambda kv: kv[1])]
    assert order == [0, 1, 2, 3, 4, 5]
    # take-off: straight up to 3 m over home
    _, p0, _, _ = pos_at(log, seen[0])
    assert abs(p0[2] + 3.0) < 0.8 and math.hypot(p0[0], p0[1]) < 0.3
    # waypoint 1 inside its 0.5 m radius, held 2 s there before it counts as reached
    _, p1, _, _ = pos_at(log, seen[1])
    assert math.hypot(p1[0] - 8.0, p1[1]) < 0.6 and abs(p1[2] + 3.0) < 0.8
    arrive1 = next(t for t, p, _, _ in log if math.hypot(p[0] - 8.0, p[1]) < 0.5)
    assert seen[1] - arrive1 >= 2.0 - 0.05
    # DO_CHANGE_SPEED 1 m/s: the leg to waypoint 3 is flown at about 1 m/s (PX4 cruise 5 m/s)
    leg = [(t, p) for t, p, _, _ in log if seen[2] + 1.0 < t < seen[3] - 2.0]
    speeds = [
        math.hypot(b[1][0] - a[1][0], b[1][1] - a[1][1]) / (b[0] - a[0])
        for a, b in zip(leg, leg[1:])
    ]
    assert speeds and max(speeds) < 1.3 and sum(speeds) / len(speeds) > 0.6
    # waypoint 3: heading 90 deg within MIS_YAW_ERR (12 deg) when reached
    _, p3, yaw3, _ = pos_at(log, seen[3])
    assert math.hypot(p3[0] - 8.0, p3[1] - 8.0) < 2.0 + 0.1
    assert abs(math.degrees(math.remainder(yaw3 - math.pi / 2, math.tau))) < 12.0
    # loiter time: 3 s at the point
    arrive4 = next(t for t, p, _, _ in log if t > seen[3] and math.hypot(p[0], p[1] - 8.0) < 2.0)
    assert seen[4] - arrive4 >= 3.0 - 0.05
    # landed there and auto-disarmed
    assert not core.armed and core.landed
    assert math.hypot(float(core.x[0]), float(core.x[1]) - 8.0) < 0.5
    # MISSION_CURRENT: every item became current, the last state is "complete"
    cur = [m for _, _, _, out in log for m in of_type(out, "MISSION_CURRENT", GCS)]
    # (the DO item is done in the cycle it becomes current: PX4 runs DO items at once too)
    assert {m.seq for m in cur} >= {0, 1, 3, 4, 5} and {m.total for m in cur} == {6}
    assert cur[-1].mission_state == 5 and cur[0].mission_mode == 1


def test_no_mission_current_without_a_mission():
    core = make_core()
    out = core.advance(3000)
    assert of_type(out, "MISSION_CURRENT") == [] and of_type(out, "MISSION_ITEM_REACHED") == []


def test_do_jump_repeats_then_continues():
    core = make_core()
    cl = Client(core)
    items = [
        item(core, 0, M.MAV_CMD_NAV_TAKEOFF, alt=2.5),
        item(core, 1, M.MAV_CMD_NAV_WAYPOINT, 3.0, 0.0, 2.5),
        item(core, 2, M.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 2.5),
        item(core, 3, M.MAV_CMD_DO_JUMP, p1=1, p2=2, frame=MISSION_FRAME),  # 2 more laps
        item(core, 4, M.MAV_CMD_NAV_LAND),
    ]
    upload(cl, items)
    start(core, cl, how="mode")
    log = fly(core, 120.0, until=lambda c: not c.armed)
    seqs = [seq for _, seq in reached(log)]
    dedup = [s for i, s in enumerate(seqs) if i == 0 or s != seqs[i - 1]]
    # 1, 2 three times (the first pass and two jumps), then the jump is done and we land
    assert dedup[:8] == [0, 1, 2, 1, 2, 1, 2, 3] and 4 in dedup
    assert not core.armed


def test_return_to_launch_item_switches_to_return():
    core = make_core()
    cl = Client(core)
    items = [
        item(core, 0, M.MAV_CMD_NAV_TAKEOFF, alt=3.0),
        item(core, 1, M.MAV_CMD_NAV_WAYPOINT, 6.0, 0.0, 3.0),
        item(core, 2, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=MISSION_FRAME),
    ]
    upload(cl, items)
    start(core, cl)
    log = fly(core, 40.0, until=lambda c: c.mode is Mode.AUTO_RTL)
    assert core.mode is Mode.AUTO_RTL
    seen = first_reached(log)
    assert sorted(seen, key=seen.get) == [0, 1, 2]


def test_waypoint_first_on_the_ground_climbs_vertically_first():
    core = make_core()
    cl = Client(core)
    upload(cl, [item(core, 0, M.MAV_CMD_NAV_WAYPOINT, 6.0, 0.0, 4.0)])
    start(core, cl)
    log = fly(core, 20.0)
    below = [p for _, p, _, _ in log if -p[2] < 2.0]  # below MIS_TAKEOFF_ALT - margin
    assert below and max(math.hypot(p[0], p[1]) for p in below) < 0.3
    assert 0 in first_reached(log)


def test_mission_start_and_mode_refused_without_a_valid_mission():
    core = make_core()
    cl = Client(core)
    out = cl.command(M.MAV_CMD_MISSION_START, 0, 0)
    assert acks(out)[0].result == M.MAV_RESULT_DENIED
    assert texts(out) == ["Mission start denied! No valid mission"] and not core.armed
    out = cl.command(176, 1, 4, 4)
    assert acks(out)[0].result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert texts(out) == ["Mission rejected: no mission"]
    # a first waypoint beyond MIS_DIST_1WP: stored (ACK ACCEPTED, as PX4) but not valid
    cl.set_param("MIS_DIST_1WP", 50.0)
    out = upload(cl, [item(core, 0, M.MAV_CMD_NAV_WAYPOINT, 80.0, 0.0, 5.0)])
    assert of_type(out, "MISSION_ACK")[0].type == M.MAV_MISSION_ACCEPTED
    out = core.advance(20)
    assert "Mission rejected: first waypoint too far away: 80 m, 50 m max" in "".join(texts(out))
    out = cl.command(M.MAV_CMD_MISSION_START, 0, 0)
    assert acks(out)[0].result == M.MAV_RESULT_DENIED
    cl.set_param("MIS_DIST_1WP", 900.0)
    out = cl.command(M.MAV_CMD_MISSION_START, 0, 0)
    assert acks(out)[0].result == M.MAV_RESULT_ACCEPTED and core.mode is Mode.AUTO_MISSION


@pytest.mark.parametrize("first", [1.0, 5.0])
def test_mission_start_param1_is_the_first_item(first):
    core = make_core()
    cl = Client(core)
    upload(
        cl,
        [
            item(core, 0, M.MAV_CMD_NAV_TAKEOFF, alt=2.5),
            item(core, 1, M.MAV_CMD_NAV_WAYPOINT, 0.0, 4.0, 2.5),
        ],
    )
    out = cl.command(M.MAV_CMD_MISSION_START, first, 0)
    if first == 5.0:
        assert acks(out)[0].result == M.MAV_RESULT_DENIED and not core.armed
        return
    assert acks(out)[0].result == M.MAV_RESULT_ACCEPTED and core.missions.executor.current == 1


def test_hold_pauses_the_mission_and_mission_mode_resumes_the_current_item():
    core = make_core()
    cl = Client(core)
    upload(
        cl,
        [
            item(core, 0, M.MAV_CMD_NAV_TAKEOFF, alt=3.0),
            item(core, 1, M.MAV_CMD_NAV_WAYPOINT, 12.0, 0.0, 3.0),
            item(core, 2, M.MAV_CMD_NAV_LAND, 12.0, 0.0),
        ],
    )
    start(core, cl)
    fly(core, 30.0, until=lambda c: float(c.x[0]) > 4.0)  # on the way to waypoint 1
    assert acks(cl.command(176, 1, 4, 3))[0].result == M.MAV_RESULT_ACCEPTED  # Hold
    log = fly(core, 8.0)
    held = [p for t, p, _, _ in log if t > log[-1][0] - 1.5]
    assert max(p[0] for p in held) - min(p[0] for p in held) < 0.1  # stopped
    assert float(core.x[0]) < 11.0 and core.missions.executor.current == 1
    assert acks(cl.command(176, 1, 4, 4))[0].result == M.MAV_RESULT_ACCEPTED  # resume
    log = fly(core, 60.0, until=lambda c: not c.armed)
    seen = first_reached(log)
    assert sorted(seen, key=seen.get) == [1, 2] and not core.armed
    assert abs(float(core.x[0]) - 12.0) < 0.5


def test_a_list_uploaded_on_one_link_is_the_vehicles_on_both():
    core = make_core()
    cl = Client(core)
    from tests.mission_helpers import download

    items = [item(core, 0, M.MAV_CMD_NAV_WAYPOINT, 3.0, 0.0, 3.0)]
    upload(cl, items, link=GCS)
    (got,) = download(cl)  # on the API link
    assert (got.x, got.y, got.z) == (items[0].x, items[0].y, items[0].z)
