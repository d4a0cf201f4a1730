"""Offboard global setpoints (SET_POSITION_TARGET_GLOBAL_INT) and every setpoint type MAVSDK's
offboard plugin sends, each flown or refused with a clear STATUSTEXT (issue 13 item 5).
Sans-IO, vehicle time."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from simbridge.autopilot import messages
from simbridge.model.quat import yaw_of
from simbridge.protocol.px4 import Mode
from simbridge_helpers import Client, acks, arm_offboard_hover, make_core, texts

NAN = float("nan")
MASK_POS = 0x9F8  # MAVSDK set_position_global / set_position_ned


def _global(core, n, e, alt, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mask=MASK_POS, yaw=0.0):
    lat, lon, _ = messages.geo(core.snapshot.site, n, e, 0.0)
    return M.MAVLink_set_position_target_global_int_message(
        0, 1, 1, frame, mask, lat, lon, alt, 0, 0, 0, 0, 0, 0, yaw, 0
    )


def _stream(core, cl, seconds: float, msg, hz: float = 20.0) -> list:
    out = []
    for _ in range(int(seconds * hz)):
        out += cl.send(msg)
        out += core.advance(int(1000 / hz))
    return out


def test_offboard_started_and_flown_with_global_setpoints_only():
    core = make_core()
    cl = Client(core)
    sp = _global(core, 0.0, 0.0, 0.0)
    _stream(core, cl, 0.5, sp)  # the stream first: PX4's rule, now met by global setpoints
    out = cl.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    assert acks(out)[0].result == M.MAV_RESULT_ACCEPTED and core.mode is Mode.OFFBOARD
    assert acks(cl.command(400, 1))[0].result == M.MAV_RESULT_ACCEPTED
    out = _stream(core, cl, 10.0, _global(core, 4.0, -3.0, 3.0, yaw=math.radians(90)))
    assert np.allclose(core.x[0:3], (4.0, -3.0, -3.0), atol=0.15)  # 3 m above home
    assert yaw_of(tuple(core.x[6:10])) == pytest.approx(math.pi / 2, abs=0.05)
    site = core.snapshot.site
    amsl = _global(core, 0.0, 2.0, site.home_alt_m + 2.0, frame=M.MAV_FRAME_GLOBAL_INT)
    _stream(core, cl, 8.0, amsl)
    assert np.allclose(core.x[0:3], (0.0, 2.0, -2.0), atol=0.15)
    assert core.failsafe is None and core.rejections == {}


@pytest.mark.parametrize(
    "frame, mask, lat_e7, alt, kind, text",
    [
        (M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, MASK_POS, None, 3.0, "unsupported_frame", "terrain"),
        (M.MAV_FRAME_LOCAL_NED, MASK_POS, None, 3.0, "unsupported_frame", "frame 1 unsupported"),
        (6, MASK_POS | 2, None, 3.0, "unsupported_setpoint", "lat and lon go together"),
        (6, MASK_POS, 95 * 10**7, 3.0, "out_of_range", "lat/lon 95"),
        (6, MASK_POS, None, NAN, "nan_setpoint", "non-finite alt"),
        (6, MASK_POS & ~0x1C0 | 0x200, None, 3.0, "unsupported_setpoint", "force"),
    ],
)
def test_bad_global_setpoints_are_refused_clearly_and_are_no_proof_of_life(
    frame, mask, lat_e7, alt, kind, text
):
    core = make_core()
    cl = Client(core)
    msg = _global(core, 1.0, 1.0, alt, frame=frame, mask=mask)
    if lat_e7 is not None:
        msg.lat_int = lat_e7
    out = _stream(core, cl, 0.5, msg)
    assert core.rejections[kind] == 10 and any(text in t for t in texts(out)), texts(out)
    out = cl.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    assert acks(out)[0].result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert "Offboard rejected: no setpoint stream" in texts(out)


def _att(mask, q=(1.0, 0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0), thrust=0.14):
    return M.MAVLink_set_attitude_target_message(0, 1, 1, mask, list(q), *rates, thrust)


def _local(frame, mask, pos=(0.0, 0.0, -2.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0)):
    return M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, mask, *pos, *vel, *acc, 0.0, 0.0
    )


def _act(group):
    return M.MAVLink_set_actuator_control_target_message(0, group, 1, 1, [0.1] * 8)


# MAVSDK offboard plugin (offboard_impl.cpp): each setpoint type's message, frame and type_mask
MAVSDK_SETPOINTS = [
    ("set_position_ned", lambda c: _local(1, 0x9F8), "position"),
    ("set_velocity_ned", lambda c: _local(1, 0x9C7), "position"),
    ("set_position_velocity_ned", lambda c: _local(1, 0x9C0), "position"),
    ("set_position_velocity_acceleration_ned", lambda c: _local(1, 0x800), "position"),
    ("set_acceleration_ned", lambda c: _local(1, 0xC3F), "position"),
    ("set_velocity_body", lambda c: _local(8, 0x5C7), "position"),
    ("set_position_global rel_home", lambda c: _global(c, 0, 0, 2.0), "position"),
    ("set_position_global amsl", lambda c: _global(c, 0, 0, 490.0, frame=5), "position"),
    ("set_position_global agl", lambda c: _global(c, 0, 0, 2.0, frame=11), "terrain frame"),
    ("set_attitude", lambda c: _att(0x07), "attitude"),
    ("set_attitude_rate", lambda c: _att(0x80), "rates"),
    ("set_actuator_control group 0", lambda c: _act(0), "actuator"),
    ("set_actuator_control group 1", lambda c: _act(1), "only group 0 supported"),
]


@pytest.mark.parametrize(
    "name, build, expect", MAVSDK_SETPOINTS, ids=[s[0] for s in MAVSDK_SETPOINTS]
)
def test_every_mavsdk_offboard_setpoint_type_is_flown_or_refused_with_a_statustext(
    name, build, expect
):
    core = make_core()
    cl = Client(core)
    arm_offboard_hover(core, cl, z=-2.0, settle_s=3.0)
    out = cl.send(build(core))
    accepted = out.setpoint_accepted
    if expect in ("position", "attitude", "rates", "actuator"):
        assert accepted and core.offboard_sp.kind == expect, texts(out)
    else:
        assert not accepted and any(expect in t for t in texts(out)), texts(out)


def test_autopilot_version_announces_global_setpoints():
    core = make_core()
    out = Client(core).command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    (av,) = [m for _, m in out if m.get_type() == "AUTOPILOT_VERSION"]
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    assert not av.capabilities & M.MAV_PROTOCOL_CAPABILITY_FTP  # FTP is only NAKs (ftp.py)
