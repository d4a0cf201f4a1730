"""The MAVLink mission protocol as PX4's MavlinkMissionManager answers it
(src/modules/mavlink/mavlink_mission.cpp): upload, download, clear, partial failures,
retries and timeouts, for the mission, fence and rally lists; in memory through the core."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as M

from simbridge.autopilot.mission.protocol import PROTOCOL_TIMEOUT_US, RETRY_TIMEOUT_US
from simbridge.autopilot.mission.store import MAX_COUNT, opaque_id
from simbridge.autopilot.mission_item import FENCE, MISSION, RALLY
from simbridge.core import API, GCS
from tests.mission_helpers import download, fields, item, upload
from tests.simbridge_helpers import Client, acks, make_core, of_type, texts

FENCE_POLY = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
FENCE_CIRCLE = M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
RALLY_PT = M.MAV_CMD_NAV_RALLY_POINT


def three_waypoints(core):
    return [
        item(core, 0, M.MAV_CMD_NAV_TAKEOFF, alt=3.0),
        item(core, 1, M.MAV_CMD_NAV_WAYPOINT, 10.0, 0.0, 5.0, p1=2.0, p2=1.5, p4=45.0),
        item(core, 2, M.MAV_CMD_NAV_LAND, 10.0, 5.0, 0.0),
    ]


def lists(core):
    return {
        MISSION: three_waypoints(core),
        FENCE: [
            item(core, i, FENCE_POLY, n, e, p1=4, mission_type=FENCE)
            for i, (n, e) in enumerate([(50, 50), (50, -50), (-50, -50), (-50, 50)])
        ]
        + [item(core, 4, FENCE_CIRCLE, 20, 20, p1=5.0, mission_type=FENCE)],
        RALLY: [
            item(core, 0, RALLY_PT, 30, 0, 10.0, mission_type=RALLY),
            item(core, 1, RALLY_PT, 0, 30, 12.0, mission_type=RALLY),
        ],
    }


@pytest.mark.parametrize("mtype", [MISSION, FENCE, RALLY])
def test_upload_then_download_gives_back_what_was_uploaded(mtype):
    core = make_core()
    cl = Client(core)
    items = lists(core)[mtype]
    out = upload(cl, items, mtype)
    reqs = of_type(out, "MISSION_REQUEST_INT")
    assert [r.seq for r in reqs] == list(range(len(items)))
    assert {(r.target_system, r.target_component, r.mission_type) for r in reqs} == {
        (255, 190, mtype)
    }
    (ack,) = of_type(out, "MISSION_ACK")
    assert (ack.type, ack.mission_type, ack.target_system) == (M.MAV_MISSION_ACCEPTED, mtype, 255)
    stored = core.missions.items(mtype)
    assert [s.command for s in stored] == [i.command for i in items]
    assert all(s.mission_type == mtype for s in stored)
    got = download(cl, mtype)
    assert [fields(g) for g in got] == [fields(i) for i in items]
    # the other lists stay empty, and the protocol is idle again
    assert all(len(core.missions.items(t)) == 0 for t in (MISSION, FENCE, RALLY) if t != mtype)
    assert core.missions.protocols[API].state == "idle"


def test_count_zero_and_clear_all_empty_a_list_and_255_empties_every_list():
    core = make_core()
    cl = Client(core)
    for t, items in lists(core).items():
        upload(cl, items, t)
    out = cl.send(M.MAVLink_mission_count_message(1, 1, 0, FENCE))
    assert [(a.type, a.mission_type) for a in of_type(out, "MISSION_ACK")] == [(0, FENCE)]
    assert core.missions.items(FENCE) == () and len(core.missions.items(MISSION)) == 3
    out = cl.send(M.MAVLink_mission_clear_all_message(1, 1, RALLY))
    assert [(a.type, a.mission_type) for a in of_type(out, "MISSION_ACK")] == [(0, RALLY)]
    assert core.missions.items(RALLY) == ()
    out = cl.send(M.MAVLink_mission_clear_all_message(1, 1, 255))
    assert of_type(out, "MISSION_ACK")[0].type == M.MAV_MISSION_ACCEPTED
    assert core.missions.items(MISSION) == ()
    out = cl.send(M.MAVLink_mission_request_list_message(1, 1, MISSION))
    assert of_type(out, "MISSION_COUNT")[0].count == 0


@pytest.mark.parametrize("mtype", [MISSION, FENCE, RALLY])
def test_more_items_than_px4_stores_is_no_space(mtype):
    core = make_core()
    cl = Client(core)
    out = cl.send(M.MAVLink_mission_count_message(1, 1, MAX_COUNT[mtype] + 1, mtype))
    (ack,) = of_type(out, "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_NO_SPACE and of_type(out, "MISSION_REQUEST_INT") == []
    assert any("too many items" in t for t in texts(out))


@pytest.mark.parametrize(
    "bad,result,why",
    [
        (dict(cmd=12345), M.MAV_MISSION_UNSUPPORTED, "unsupported command 12345"),
        (
            dict(cmd=M.MAV_CMD_NAV_WAYPOINT, frame=M.MAV_FRAME_LOCAL_NED),
            M.MAV_MISSION_UNSUPPORTED_FRAME,
            "unsupported frame 1",
        ),
        (dict(cmd=FENCE_POLY, p1=4), M.MAV_MISSION_ERROR, "is not a mission item"),
        (
            dict(cmd=M.MAV_CMD_DO_JUMP, frame=M.MAV_FRAME_MISSION, p1=-1),
            M.MAV_MISSION_INVALID_PARAM1,
            "DO_JUMP target",
        ),
    ],
)
def test_a_bad_item_ends_the_upload_with_its_result_and_a_text_and_keeps_the_old_mission(
    bad, result, why
):
    core = make_core()
    cl = Client(core)
    upload(cl, three_waypoints(core))
    old = core.missions.items(MISSION)
    items = three_waypoints(core)
    items[1] = item(core, 1, **{"n": 5.0, "alt": 3.0, **bad})
    out = upload(cl, items)
    (ack,) = of_type(out, "MISSION_ACK")
    assert ack.type == result
    assert [r.seq for r in of_type(out, "MISSION_REQUEST_INT")] == [0, 1]
    text = "".join(texts(out))  # STATUSTEXT chunks of 50 characters
    assert text.startswith("IGN MISSION_ITEM 1: ") and why in text
    assert core.missions.items(MISSION) == old
    assert (
        core.missions.protocols[API].state == "idle"
        and not core.missions.store.transfer_in_progress
    )


def test_fence_polygon_with_fewer_than_three_vertices_is_refused():
    core = make_core()
    cl = Client(core)
    out = upload(cl, [item(core, 0, FENCE_POLY, 5, 5, p1=2, mission_type=FENCE)], FENCE)
    assert of_type(out, "MISSION_ACK")[0].type == M.MAV_MISSION_ERROR
    assert "fence polygon needs >= 3 vertices" in "".join(texts(out))


def test_lost_item_is_requested_again_every_half_second_then_the_transfer_times_out():
    core = make_core()
    cl = Client(core)
    items = three_waypoints(core)
    out = cl.send(M.MAVLink_mission_count_message(1, 1, 3, MISSION))
    out += cl.send(items[0])
    t0 = core.time_us
    out = core.advance_to(t0 + PROTOCOL_TIMEOUT_US + 100_000)
    reqs = of_type(out, "MISSION_REQUEST_INT", API)
    assert {r.seq for r in reqs} == {1}
    # PX4 send(): a retry after RETRY_TIMEOUT_US without the item, until the protocol timeout
    assert len(reqs) == PROTOCOL_TIMEOUT_US // RETRY_TIMEOUT_US - 1 or len(reqs) == (
        PROTOCOL_TIMEOUT_US // RETRY_TIMEOUT_US
    )
    assert "Operation timeout" in texts(out)
    assert core.missions.protocols[API].state == "idle"
    assert not core.missions.store.transfer_in_progress and core.missions.items(MISSION) == ()
    out = upload(cl, items)  # and a new upload works
    assert of_type(out, "MISSION_ACK")[0].type == M.MAV_MISSION_ACCEPTED


def test_answering_the_retry_completes_the_upload():
    core = make_core()
    cl = Client(core)
    items = three_waypoints(core)
    cl.send(M.MAVLink_mission_count_message(1, 1, 3, MISSION))
    cl.send(items[0])
    out = core.advance(RETRY_TIMEOUT_US // 1000 + 20)
    assert [r.seq for r in of_type(out, "MISSION_REQUEST_INT")] == [1]
    out = cl.send(items[1]) + cl.send(items[2])
    assert of_type(out, "MISSION_ACK")[0].type == M.MAV_MISSION_ACCEPTED
    assert len(core.missions.items(MISSION)) == 3


def test_mission_count_again_before_the_first_item_asks_for_item_0_again_and_later_is_busy():
    core = make_core()
    cl = Client(core)
    items = three_waypoints(core)
    cl.send(M.MAVLink_mission_count_message(1, 1, 3, MISSION))
    out = cl.send(M.MAVLink_mission_count_message(1, 1, 3, MISSION))
    assert [r.seq for r in of_type(out, "MISSION_REQUEST_INT")] == [0]
    cl.send(items[0])
    out = cl.send(M.MAVLink_mission_count_message(1, 1, 3, MISSION))
    assert of_type(out, "MISSION_ACK")[0].type == M.MAV_MISSION_ERROR
    assert texts(out) == ["WPM: REJ. CMD: Busy"]


def test_an_item_out_of_order_is_ignored_and_the_expected_one_still_completes():
    core = make_core()
    cl = Client(core)
    items = three_waypoints(core)
    cl.send(M.MAVLink_mission_count_message(1, 1, 3, MISSION))
    cl.send(items[0])
    out = cl.send(items[2])
    assert out == [] and core.missions.protocols[API].state == "getlist"
    out = cl.send(items[1])
    assert [r.seq for r in of_type(out, "MISSION_REQUEST_INT")] == [2]


def test_last_item_again_after_the_ack_is_acked_again_other_items_without_transfer_are_errors():
    core = make_core()
    cl = Client(core)
    items = three_waypoints(core)
    upload(cl, items)
    out = cl.send(items[2])  # the client missed our ACK
    assert [a.type for a in of_type(out, "MISSION_ACK")] == [M.MAV_MISSION_ACCEPTED]
    out = cl.send(items[0])
    assert [a.type for a in of_type(out, "MISSION_ACK")] == [M.MAV_MISSION_ERROR]
    assert texts(out) == ["IGN MISSION_ITEM: No transfer"]


def test_a_cancelled_upload_goes_idle_and_keeps_the_old_list():
    core = make_core()
    cl = Client(core)
    upload(cl, three_waypoints(core))
    cl.send(M.MAVLink_mission_count_message(1, 1, 2, MISSION))
    cancel = M.MAVLink_mission_ack_message(1, 1, M.MAV_MISSION_OPERATION_CANCELLED, MISSION)
    cl.send(cancel)
    assert core.missions.protocols[API].state == "idle"
    assert len(core.missions.items(MISSION)) == 3 and not core.missions.store.transfer_in_progress


def test_one_upload_at_a_time_over_both_links():
    core = make_core()
    cl = Client(core)
    cl.send(M.MAVLink_mission_count_message(1, 1, 3, MISSION), API)
    out = cl.send(M.MAVLink_mission_count_message(1, 1, 2, FENCE), GCS)
    assert of_type(out, "MISSION_ACK", GCS)[0].type == M.MAV_MISSION_ERROR
    assert "Busy" in texts(out)[0]


def test_download_repeats_the_last_item_and_refuses_a_jump_ahead():
    core = make_core()
    cl = Client(core)
    upload(cl, three_waypoints(core))
    cl.send(M.MAVLink_mission_request_list_message(1, 1, MISSION))
    cl.send(M.MAVLink_mission_request_int_message(1, 1, 0, MISSION))
    out = cl.send(M.MAVLink_mission_request_int_message(1, 1, 0, MISSION))  # lost: again
    assert [m.seq for m in of_type(out, "MISSION_ITEM_INT")] == [0]
    out = cl.send(M.MAVLink_mission_request_int_message(1, 1, 2, MISSION))  # skips 1
    assert of_type(out, "MISSION_ACK")[0].type == M.MAV_MISSION_ERROR
    assert texts(out) == ["WPM: REJ. CMD: Req. WP was unexpected (2)"]
    assert core.missions.protocols[API].state == "idle"


def test_float_mission_request_gets_a_float_mission_item_in_degrees():
    core = make_core()
    cl = Client(core)
    items = three_waypoints(core)
    upload(cl, items)
    cl.send(M.MAVLink_mission_request_list_message(1, 1, MISSION))
    out = cl.send(M.MAVLink_mission_request_message(1, 1, 0, MISSION))
    out += cl.send(M.MAVLink_mission_request_message(1, 1, 1, MISSION))
    it = of_type(out, "MISSION_ITEM")[1]
    assert it.frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT
    assert it.x == pytest.approx(items[1].x * 1e-7, abs=1e-6)
    assert it.y == pytest.approx(items[1].y * 1e-7, abs=1e-6)
    assert it.z == 5.0 and it.param4 == 45.0


def test_a_request_from_another_client_during_a_download_is_refused():
    core = make_core()
    cl, other = Client(core), Client(core, sysid=254)
    upload(cl, three_waypoints(core))
    cl.send(M.MAVLink_mission_request_list_message(1, 1, MISSION))
    out = other.send(M.MAVLink_mission_request_int_message(1, 1, 0, MISSION))
    assert of_type(out, "MISSION_ITEM_INT") == []
    assert texts(out) == ["WPM: REJ. CMD: partner id mismatch"]


def test_mission_messages_for_another_vehicle_are_ignored_as_px4_does():
    core = make_core()
    cl = Client(core)
    out = cl.send(M.MAVLink_mission_count_message(2, 1, 3, MISSION))
    assert of_type(out, "MISSION_REQUEST_INT") == [] and core.rejections["wrong_target"] == 1
    # the mission planner component id is accepted (CHECK_SYSID_COMPID_MISSION)
    out = cl.send(M.MAVLink_mission_count_message(1, 190, 3, MISSION))
    assert [r.seq for r in of_type(out, "MISSION_REQUEST_INT")] == [0]


def test_opaque_id_follows_the_content():
    core = make_core()
    cl = Client(core)
    items = three_waypoints(core)
    upload(cl, items)
    a = core.missions.store.opaque_id(MISSION)
    upload(cl, items)
    assert core.missions.store.opaque_id(MISSION) == a != 0
    items[1] = item(core, 1, M.MAV_CMD_NAV_WAYPOINT, 10.0, 0.0, 5.5)
    upload(cl, items)
    assert core.missions.store.opaque_id(MISSION) != a
    assert opaque_id(()) == 0


def test_mission_set_current_and_do_set_mission_current():
    core = make_core()
    cl = Client(core)
    out = cl.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 1)
    assert acks(out)[0].result == M.MAV_RESULT_DENIED  # no mission
    upload(cl, three_waypoints(core))
    out = cl.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 1)
    assert acks(out)[0].result == M.MAV_RESULT_ACCEPTED and core.missions.executor.current == 1
    out = cl.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 7)
    assert acks(out)[0].result == M.MAV_RESULT_DENIED
    assert "DO_SET_MISSION_CURRENT: no item 7" in texts(out)
    out = cl.send(M.MAVLink_mission_set_current_message(1, 1, 2))
    assert core.missions.executor.current == 2
    out = cl.send(M.MAVLink_mission_set_current_message(1, 1, 9))
    assert texts(out) == ["WPM: WP CURR CMD: Not in list (9)"]
    # a downloaded item says which one is current
    assert [g.current for g in download(cl)] == [0, 0, 1]


def test_random_mission_traffic_never_raises_and_always_ends_idle():
    """Any sequence of mission messages with odd fields (NaN, huge counts, unknown types and
    frames) is answered or ignored, never an internal error; time ends every transfer."""
    import numpy as np

    core = make_core()
    cl = Client(core)
    rng = np.random.default_rng(3)
    nan = float("nan")
    odd = [0.0, 1.0, -1.0, nan, float("inf"), 3.5, 1e9]

    def pick(seq):
        return seq[int(rng.integers(len(seq)))]

    for _ in range(1500):
        mtype = pick([0, 1, 2, 3, 255])
        seq = int(rng.integers(0, 5))
        kind = int(rng.integers(0, 8))
        if kind == 0:
            msg = M.MAVLink_mission_count_message(1, 1, pick([0, 1, 3, 70, 65535]), mtype)
        elif kind in (1, 2):
            cls = (
                M.MAVLink_mission_item_int_message if kind == 1 else M.MAVLink_mission_item_message
            )
            x = int(rng.integers(-(2**31), 2**31 - 1)) if kind == 1 else pick(odd)
            msg = cls(
                1,
                1,
                seq,
                pick([0, 2, 3, 5, 6, 1, 99]),
                pick([16, 21, 22, 177, 178, 5001, 5100, 9999]),
                0,
                1,
                pick(odd),
                pick(odd),
                pick(odd),
                pick(odd),
                x,
                x,
                pick(odd),
                mtype,
            )
        elif kind == 3:
            msg = M.MAVLink_mission_request_list_message(1, 1, mtype)
        elif kind == 4:
            msg = M.MAVLink_mission_request_int_message(1, 1, seq, mtype)
        elif kind == 5:
            msg = M.MAVLink_mission_ack_message(1, 1, pick([0, 1, 3, 15]), mtype)
        elif kind == 6:
            msg = M.MAVLink_mission_clear_all_message(1, 1, mtype)
        else:
            msg = M.MAVLink_mission_set_current_message(1, 1, seq)
        cl.send(msg, pick([API, GCS]))
        if rng.random() < 0.05:
            core.advance(int(rng.integers(1, 300)))
    core.advance(PROTOCOL_TIMEOUT_US // 1000 + 100)
    assert core.rejections["internal_error"] == 0
    assert [p.state for p in core.missions.protocols] == ["idle", "idle"]
    assert not core.missions.store.transfer_in_progress
