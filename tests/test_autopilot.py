"""The autopilot's modules on their own: the mode table, the one failsafe progression, the
receiver's Setpoint | Rejection, the core's events, and the scalar quaternion helpers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from simbridge.autopilot import receiver
from simbridge.autopilot.commander import MODE_REQUIRES, PREFLIGHT_CHECKS, REQUIREMENTS
from simbridge.autopilot.receiver import Rejection
from simbridge.autopilot.state import Setpoint
from simbridge.core import API, Events, SetpointAccepted
from simbridge.endpoint import VehicleEndpoint
from simbridge.model import quat
from simbridge.protocol.px4 import Mode
from tests.simbridge_helpers import Client, acks, arm_offboard_hover, make_core, of_type, texts

NAN = float("nan")


# ------------------------------------------------------------------ commander tables
def test_mode_table_names_every_mode_and_only_known_requirements():
    assert set(MODE_REQUIRES) == set(Mode)
    assert {r for reqs in MODE_REQUIRES.values() for r in reqs} <= set(REQUIREMENTS)
    assert len(PREFLIGHT_CHECKS) == 6  # + the geofence arming check (geofenceCheck.cpp)


@pytest.mark.parametrize(
    "mode,why",
    [
        (Mode.MANUAL, "no RC in simbridge"),
        (Mode.AUTO_MISSION, "no mission"),
        (Mode.OFFBOARD, "no setpoint stream"),
    ],
)
def test_mode_refusals_come_from_the_table(mode, why):
    core = make_core()
    cl = Client(core)
    out = cl.command(176, 1, mode.main, mode.sub)
    assert acks(out)[0].result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert texts(out) == [f"{mode.label} rejected: {why}"]
    assert core.mode is Mode.AUTO_LOITER and core.rejections["mode_rejected"] == 1


def test_offboard_loss_is_a_mode_fallback_applied_at_once_without_a_heartbeat():
    """PX4 failsafe.cpp ``Failsafe::checkModeFallback``: offboard loss applies COM_OBL_RC_ACT
    at once (no COM_FAIL_ACT_T Hold first: framework.cpp's delay is for other failsafes, and
    the mode fallback "cannotBeDeferred"); the new mode shows in the next 1 Hz HEARTBEAT
    (streams/HEARTBEAT.hpp), none is sent on the change."""
    core = make_core()
    cl = Client(core)
    cl.set_param("COM_FAIL_ACT_T", 5.0)
    arm_offboard_hover(core, cl, z=-2.0, settle_s=3.0)
    out = []
    while core.failsafe is None:
        out = core.advance(1)
    assert core.mode is Mode.AUTO_RTL  # COM_OBL_RC_ACT 0 (Position) needs RC: NAV_RCL_ACT 2
    assert "Failsafe activated: offboard lost, return" in texts(out)
    assert of_type(out, "HEARTBEAT") == []


@pytest.mark.parametrize(
    "act,gps,expected",
    [
        (0, True, Mode.AUTO_RTL),  # Position: no RC -> NAV_RCL_ACT 2 Return
        (1, True, Mode.AUTO_RTL),
        (2, True, Mode.AUTO_RTL),
        (3, True, Mode.AUTO_RTL),
        (4, True, Mode.AUTO_LAND),
        (5, True, Mode.AUTO_LOITER),
        (5, False, Mode.AUTO_LAND),  # Hold needs global position: Hold -> RTL -> Land
        (3, False, Mode.AUTO_LAND),
        (0, False, Mode.AUTO_LAND),
    ],
)
def test_offboard_loss_action_follows_pxs_fallback_chain(act, gps, expected):
    """failsafe.cpp ``fromOffboardLossActParam`` (COM_OBL_RC_ACT 0 Position, 1 Altitude, 2
    Stabilized, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm), ``checkModeFallback`` (stick
    modes without manual control -> the manual-control-loss action) and framework.cpp
    ``getSelectedAction`` (Hold -> RTL -> Land -> Terminate while a mode cannot run;
    ``modeCanRun`` with mode_requirements.cpp's global-position needs)."""
    core = make_core(gps=gps)
    cl = Client(core)
    cl.set_param("COM_OBL_RC_ACT", act, M.MAV_PARAM_TYPE_INT32)
    assert (
        core.commander.offboard_loss_action()
        == {
            Mode.AUTO_RTL: "return",
            Mode.AUTO_LAND: "land",
            Mode.AUTO_LOITER: "hold",
        }[expected]
    )


# ------------------------------------------------------------------ receiver
def _pos(x=0.0, y=0.0, z=-1.0, mask=0x9F8, frame=M.MAV_FRAME_LOCAL_NED):
    return M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, mask, x, y, z, 0, 0, 0, 0, 0, 0, 0.0, 0.0
    )


def test_receiver_gives_a_setpoint_or_a_rejection():
    x = np.zeros(17)
    x[6] = 1.0
    sp = receiver.position_target_local_ned(_pos(1.0, 2.0, -3.0), x)
    assert isinstance(sp, Setpoint) and sp.kind == "position"
    assert sp.pos.pos_ned_m == (1.0, 2.0, -3.0) and math.isnan(sp.pos.vel_ned_m_s[0])
    assert receiver.position_target_local_ned(_pos(NAN), x) == Rejection(
        "nan_setpoint", "pos setpoint: non-finite pos"
    )
    assert receiver.position_target_local_ned(_pos(mask=0x1FF), x).kind == "empty_setpoint"
    x[0] = 5.0  # offset frame: relative to the current position
    off = receiver.position_target_local_ned(_pos(1.0, frame=M.MAV_FRAME_LOCAL_OFFSET_NED), x)
    assert off.pos.pos_ned_m[0] == 6.0
    att = M.MAVLink_set_attitude_target_message(0, 1, 1, 0x07 | 64, [1, 0, 0, 0], 0, 0, 0, 0.9)
    assert receiver.attitude_target(att).thrust == 0.0  # THROTTLE_IGNORE: PX4 sends zero
    act = M.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.5] * 4 + [0.0] * 4)
    assert receiver.actuator_control_target(act).motors == (0.5,) * 4


# ------------------------------------------------------------------ events
def test_receive_returns_events_with_setpoint_accepted():
    core = make_core()
    cl = Client(core)
    ok = cl.position(0, 0, -1)
    assert isinstance(ok, Events) and ok.setpoint_accepted
    assert ok.happened == [SetpointAccepted(API, "position", 0)]
    bad = cl.position(NAN, 0, -1)
    assert not bad.setpoint_accepted and bad.happened == []
    assert not core.advance(10).happened
    both = Events()
    both += bad
    both += ok
    assert both.setpoint_accepted and len(both) == len(bad) + len(ok)


def test_endpoint_steps_lockstep_on_the_event():
    core = make_core()
    ep = VehicleEndpoint(core, lockstep=True)
    mav = M.MAVLink(None, 255, 190)
    r = ep.on_datagram(API, _pos().pack(mav))
    assert r.decoded and r.setpoint_accepted and core.time_us == core.cfg.lockstep_step_us
    assert [m.get_type() for _, m in r.out][-3:] == [
        "ATTITUDE_QUATERNION",
        "LOCAL_POSITION_NED",
        "ODOMETRY",
    ]
    r = ep.on_datagram(API, _pos(NAN).pack(mav))
    assert r.decoded and not r.setpoint_accepted and core.time_us == core.cfg.lockstep_step_us
    assert of_type(r.out, "STATUSTEXT")


# ------------------------------------------------------------------ quaternions
def test_scalar_quaternion_helpers_agree_with_the_numpy_ones():
    rng = np.random.default_rng(1)
    for _ in range(50):
        a = quat.normalize(rng.standard_normal(4))
        b = quat.normalize(rng.standard_normal(4))
        v = rng.standard_normal(3)
        assert np.allclose(quat.qmul(tuple(a), tuple(b)), quat.multiply(a, b), atol=1e-15)
        assert np.allclose(quat.qconj(tuple(a)), quat.conj(a))
        assert np.allclose(quat.to_body(tuple(a), tuple(v)), quat.to_dcm(a).T @ v, atol=1e-12)
        assert np.allclose(quat.dcm_z(tuple(a)), quat.to_dcm(a)[:, 2], atol=1e-12)
        assert quat.yaw_of(tuple(a)) == pytest.approx(quat.to_euler(a)[2], abs=1e-12)
        R = quat.to_dcm(a)
        assert np.allclose(
            quat.quat_from_columns(R[:, 0], R[:, 1], R[:, 2]), quat.from_dcm(R), atol=1e-12
        )
        q = quat.quat_between((0.0, 0.0, 1.0), tuple(quat.to_dcm(a)[:, 2]))
        assert np.allclose(quat.rotate(np.array(q), np.array([0.0, 0.0, 1.0])), R[:, 2], atol=1e-12)
