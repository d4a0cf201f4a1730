"""FENCE and RALLY lists uploaded over the mission protocol reach the geofence and Return at
once, and a clear empties them (PX4's navigator re-reads the dataman's fence and safe points
on every change: ``geofence.cpp`` ``updateFence``, ``rtl.cpp`` ``updateSafePoints``)."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as M

from simbridge.autopilot.mission_item import FENCE, RALLY
from tests.mission_helpers import item, upload
from tests.simbridge_helpers import Client, make_core, of_type


def test_uploaded_fence_and_rally_lists_are_used_and_a_clear_removes_them():
    core = make_core()
    cl = Client(core)
    fence = [item(core, 0, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, p1=50.0, mission_type=FENCE)]
    out = upload(cl, fence, FENCE)
    assert of_type(out, "MISSION_ACK")[-1].type == M.MAV_MISSION_ACCEPTED
    assert len(core.geofence.areas) == 1
    rally = [item(core, 0, M.MAV_CMD_NAV_RALLY_POINT, n=40.0, alt=5.0, mission_type=RALLY)]
    upload(cl, rally, RALLY)
    assert len(core.nav.rally) == 1 and abs(core.nav.rally[0].n - 40.0) < 0.05
    cl.send(M.MAVLink_mission_count_message(1, 1, 0, FENCE))
    assert core.geofence.areas == ()
    cl.send(M.MAVLink_mission_clear_all_message(1, 1, M.MAV_MISSION_TYPE_ALL))
    assert core.nav.rally == ()
