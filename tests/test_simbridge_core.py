"""The sans-IO vehicle core, driven in memory (no sockets, no clock)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from simbridge.core import API, API_RATES_HZ, GCS, GCS_RATES_HZ, STREAM_IDS
from simbridge.protocol.px4 import Mode
from simbridge_helpers import (
    MASK_POS,
    MASK_VEL,
    Client,
    acks,
    arm_offboard_hover,
    fly_offboard,
    make_core,
    of_type,
    texts,
)

HOLD = 0x03040000
OFFBOARD = 0x00060000


def heartbeat(core):
    """The HEARTBEAT the 1 Hz stream would send now (``core.heartbeat()``, the lockstep
    keepalive, repeats the last streamed one)."""
    return core.build("HEARTBEAT")


# ------------------------------------------------------------------ identity / heartbeat
def test_heartbeat_identity_mode_encoding_and_status():
    core = make_core()
    out = core.advance(1)
    hb = of_type(out, "HEARTBEAT", API)[0]
    assert (hb.type, hb.autopilot) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4)
    assert hb.custom_mode == HOLD == 50593792
    assert hb.base_mode == 1 | 4 | 8 | 16  # custom | auto | guided | stabilize, not armed
    assert hb.system_status == M.MAV_STATE_STANDBY
    assert Mode.OFFBOARD.custom_mode == 393216 and Mode.POSCTL.custom_mode == 196608
    assert Mode.AUTO_TAKEOFF.custom_mode == 0x02040000 and Mode.AUTO_LAND.custom_mode == 0x06040000
    assert Mode.AUTO_RTL.custom_mode == 0x05040000
    cl = Client(core)
    cl.command(400, 1)
    hb = heartbeat(core)
    assert hb.base_mode & 128 and hb.system_status == M.MAV_STATE_ACTIVE


# ------------------------------------------------------------------ commands and acks
@pytest.mark.parametrize(
    "cmd,params,result",
    [
        (400, (1,), M.MAV_RESULT_ACCEPTED),
        (400, (0.5,), M.MAV_RESULT_DENIED),
        (176, (1, 3, 0), M.MAV_RESULT_ACCEPTED),  # Position (Hold-like)
        (176, (1, 1, 0), M.MAV_RESULT_TEMPORARILY_REJECTED),  # Manual needs RC
        (176, (1, 6, 0), M.MAV_RESULT_TEMPORARILY_REJECTED),  # Offboard without stream
        (176, (1, 4, 4), M.MAV_RESULT_TEMPORARILY_REJECTED),  # Mission without mission
        (176, (1, 9, 0), M.MAV_RESULT_DENIED),  # no such mode
        (22, (0, 0, 0, 0, 0, 0, float("nan")), M.MAV_RESULT_ACCEPTED),
        (21, (), M.MAV_RESULT_ACCEPTED),
        (20, (), M.MAV_RESULT_ACCEPTED),
        (511, (M.MAVLINK_MSG_ID_ATTITUDE, 20000), M.MAV_RESULT_ACCEPTED),
        (511, (M.MAVLINK_MSG_ID_HEARTBEAT, 20000), M.MAV_RESULT_FAILED),
        (511, (12345, 20000), M.MAV_RESULT_FAILED),
        (512, (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,), M.MAV_RESULT_ACCEPTED),
        (512, (M.MAVLINK_MSG_ID_HOME_POSITION,), M.MAV_RESULT_ACCEPTED),
        (512, (9999,), M.MAV_RESULT_DENIED),
        (520, (1,), M.MAV_RESULT_ACCEPTED),
        (31000, (), M.MAV_RESULT_UNSUPPORTED),
    ],
)
def test_each_command_gets_exactly_one_ack_addressed_to_sender(cmd, params, result):
    core = make_core()
    core.advance(5)
    cl = Client(core, sysid=42, compid=77)
    for link in (API, GCS):
        out = cl.command(cmd, *params, link=link)
        a = acks(out)
        assert len(a) == 1, out
        assert (a[0].command, a[0].target_system, a[0].target_component) == (cmd, 42, 77)
        assert all(lk == link for lk, m in out if m.get_type() == "COMMAND_ACK")
        if link == API:
            assert a[0].result == result


def test_command_int_and_set_mode_message_are_acked_like_do_set_mode():
    core = make_core()
    cl = Client(core)
    msg = M.MAVLink_command_int_message(1, 1, 0, 176, 0, 0, 1, 3, 0, 0, 0, 0, 0.0)
    out = cl.until_ack(cl.send(msg))
    assert [a.result for a in acks(out)] == [M.MAV_RESULT_ACCEPTED] and core.mode is Mode.POSCTL
    out = cl.until_ack(cl.send(M.MAVLink_set_mode_message(1, 1, HOLD)))
    a = acks(out)
    assert (
        len(a) == 1 and a[0].command == 176 and a[0].result == 0 and core.mode is Mode.AUTO_LOITER
    )


def test_requested_messages_follow_the_ack():
    core = make_core()
    cl = Client(core)
    out = cl.command(512, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    types = [m.get_type() for _, m in out]
    assert types == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    av = out[1][1]
    for cap in (
        M.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
        M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
        M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
        M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
        M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
    ):
        assert av.capabilities & cap
    assert av.flight_sw_version >> 24 == 1
    home = of_type(cl.command(512, M.MAVLINK_MSG_ID_HOME_POSITION), "HOME_POSITION")[0]
    assert home.latitude == 473977420 and home.longitude == 85455940 and home.altitude == 488000


def test_wrong_target_is_ignored_counted_and_reported_once():
    core = make_core()
    cl = Client(core)
    out = cl.send(M.MAVLink_command_long_message(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    out += core.advance(20)
    assert acks(out) == [] and not core.armed
    assert core.rejections["wrong_target"] == 1 and len(texts(out)) == 1
    out = cl.rates(thrust=0.9) + cl.send(
        M.MAVLink_set_attitude_target_message(0, 9, 1, 0x80, [1, 0, 0, 0], 0, 0, 0, 0.5)
    )
    assert core.rejections["wrong_target"] == 2 and texts(out) == []  # no flood
    assert acks(cl.command(400, 1, target=(0, 0)))[0].result == 0  # broadcast is for us


# ------------------------------------------------------------------ arming
def test_arm_denied_in_land_mode_even_when_forced():
    core = make_core()
    cl = Client(core)
    cl.command(21)
    for force in (0, 21196):
        out = cl.command(400, 1, force)
        assert acks(out)[0].result == M.MAV_RESULT_TEMPORARILY_REJECTED
        assert any(t.startswith("Arming denied") for t in texts(out))
    assert not core.armed
    hs = of_type(core.advance(200), "SYS_STATUS", API)[-1]
    assert not hs.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    cl.command(176, 1, 4, 3)
    hs = of_type(core.advance(200), "SYS_STATUS", API)[-1]
    assert hs.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK


def test_low_battery_denies_arming_and_clears_health_bits():
    core = make_core()
    cl = Client(core)
    cl.set_param("SIM_BAT_DRAIN", 2.0)
    cl.set_param("SIM_BAT_MIN_PCT", 5.0)
    cl.command(400, 1)
    core.advance(2500)
    assert core.battery == pytest.approx(0.05)
    cl.command(400, 0)
    out = cl.command(400, 1)
    assert acks(out)[0].result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert "Arming denied: low battery" in texts(out)
    ss = of_type(core.advance(300), "SYS_STATUS", API)[-1]
    assert not ss.onboard_control_sensors_health & (
        M.MAV_SYS_STATUS_SENSOR_BATTERY | M.MAV_SYS_STATUS_PREARM_CHECK
    )
    assert ss.battery_remaining == 5


def test_auto_preflight_disarm_after_com_disarm_prflt():
    core = make_core()
    cl = Client(core)
    cl.set_param("COM_DISARM_PRFLT", 3.0)
    cl.command(400, 1)
    core.advance(2990)
    assert core.armed
    out = core.advance(20)
    assert not core.armed and "Disarmed by auto preflight disarming" in texts(out)


def test_disarm_in_air_needs_force():
    core = make_core()
    cl = Client(core)
    arm_offboard_hover(core, cl, z=-2.0, settle_s=3.0)
    out = cl.command(400, 0)
    assert acks(out)[0].result == M.MAV_RESULT_TEMPORARILY_REJECTED and core.armed
    assert acks(cl.command(400, 0, 21196))[0].result == M.MAV_RESULT_ACCEPTED and not core.armed
    core.advance(3000)
    assert core.x[2] == 0.0 and np.all(np.isfinite(core.x))  # fell, on the ground, no NaN


# ------------------------------------------------------------------ offboard rules
def test_offboard_needs_a_live_stream_and_setpoints_outside_offboard_are_proof_of_life():
    core = make_core()
    cl = Client(core)
    cl.command(400, 1)
    out = cl.command(176, 1, 6, 0)
    assert acks(out)[0].result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("Offboard rejected" in t for t in texts(out))
    # stream "full thrust" outside offboard: only proof of life, the vehicle stays down
    fly_offboard(core, cl, 0.5, lambda: cl.rates(thrust=1.0))
    assert core.x[2] == 0.0 and core.mode is Mode.AUTO_LOITER
    assert acks(cl.command(176, 1, 6, 0))[0].result == M.MAV_RESULT_ACCEPTED
    assert heartbeat(core).custom_mode == OFFBOARD
    fly_offboard(core, cl, 0.5, lambda: cl.rates(thrust=1.0))
    assert core.x[2] < -0.5  # now it climbs


def test_stale_stream_is_rejected_after_com_of_loss_t():
    core = make_core()
    cl = Client(core)
    cl.rates(thrust=0.0)
    core.advance(1001)
    assert acks(cl.command(176, 1, 6, 0))[0].result == M.MAV_RESULT_TEMPORARILY_REJECTED


@pytest.mark.parametrize(
    "action,expected", [(4, Mode.AUTO_LAND), (0, Mode.AUTO_RTL), (5, Mode.AUTO_LOITER)]
)
def test_offboard_loss_failsafe_timing_and_action(action, expected):
    """PX4 >= 1.14: offboard loss after COM_OF_LOSS_T (offboardCheck.cpp) is a mode fallback
    applied at once (failsafe.cpp ``checkModeFallback``): the action's mode in the same
    commander step, no Hold of COM_FAIL_ACT_T first; a user mode change takes over."""
    core = make_core()
    cl = Client(core)
    cl.set_param("COM_OBL_RC_ACT", action, M.MAV_PARAM_TYPE_INT32)
    cl.set_param("COM_FAIL_ACT_T", 1.0)
    arm_offboard_hover(core, cl, z=-2.0, settle_s=3.0)
    cl.position(0, 0, -2.0)
    t_last = core.time_us
    fs_at = None
    out = []
    for _ in range(1500):
        o = core.advance(1)
        out += o
        if fs_at is None and core.failsafe is not None:
            fs_at = core.time_us
            assert core.mode is expected  # at once
    assert fs_at is not None
    assert abs((fs_at - t_last) - 1_000_000) <= 1_000  # COM_OF_LOSS_T = 1 s of sim time
    assert any(t.startswith("Failsafe activated") for t in texts(out))
    assert core.mode is expected and core.system_status() == M.MAV_STATE_CRITICAL
    assert heartbeat(core).system_status == M.MAV_STATE_CRITICAL
    # a user mode change takes over and clears the failsafe
    assert acks(cl.command(176, 1, 4, 3))[0].result == 0
    assert core.failsafe is None and heartbeat(core).system_status == M.MAV_STATE_ACTIVE


@pytest.mark.parametrize("action", [6, 7])
def test_offboard_loss_terminate_and_disarm_cut_the_motors_and_the_vehicle_falls(action):
    """COM_OBL_RC_ACT 6 Terminate / 7 Disarm (failsafe.cpp ``fromOffboardLossActParam``;
    ``checkModeFallback`` returns Disarm without further fallbacks): motors off in the air."""
    core = make_core()
    cl = Client(core)
    cl.set_param("COM_OBL_RC_ACT", action, M.MAV_PARAM_TYPE_INT32)
    arm_offboard_hover(core, cl, z=-2.0, settle_s=3.0)
    z0 = float(core.x[2])
    core.advance(1100)  # COM_OF_LOSS_T = 1 s, then the action
    assert not core.armed and max(core.omega_cmd) <= core.vehicle.omega_min_rad_s + 1e-9
    core.advance(300)
    assert float(core.x[2]) > z0 + 0.3 and float(core.x[5]) > 2.0  # falling (NED z down)
    if action == 6:  # termination is final until a reboot
        assert acks(cl.command(400, 1))[0].result == M.MAV_RESULT_TEMPORARILY_REJECTED


def test_offboard_while_disarmed_then_arm_and_stream_loss_while_disarmed_does_nothing():
    """PX4 >= 1.14 accepts OFFBOARD while disarmed (stream, OFFBOARD, arm); a stream lost while
    disarmed changes nothing (``checkModeFallback`` runs for the armed vehicle: commander keeps
    the mode); arming in OFFBOARD then needs the stream again (offboardCheck.cpp)."""
    core = make_core()
    cl = Client(core)
    cl.position(0, 0, -2.0)
    assert acks(cl.command(176, 1, 6, 0))[0].result == M.MAV_RESULT_ACCEPTED
    assert core.mode is Mode.OFFBOARD and not core.armed
    out = core.advance(2000)  # no stream for 2 s
    assert core.mode is Mode.OFFBOARD and core.failsafe is None
    assert not [t for t in texts(out) if "lost" in t]
    assert acks(cl.command(400, 1))[0].result == M.MAV_RESULT_TEMPORARILY_REJECTED
    cl.position(0, 0, -2.0)
    assert acks(cl.command(400, 1))[0].result == M.MAV_RESULT_ACCEPTED


def test_commands_take_effect_in_the_commander_cycle_after_the_latency_and_ack_then():
    """PX4: mavlink_receiver.cpp publishes a vehicle_command; Commander::run (10 ms loop)
    handles it and then acks it. No HEARTBEAT on the change: the next 1 Hz one shows it
    (streams/HEARTBEAT.hpp)."""
    for latency_us, lo, hi in ((0, 1, 10), (200_000, 200, 210)):
        core = make_core(command_latency_us=latency_us)
        cl = Client(core)
        core.advance(3)  # not on a commander cycle
        out = cl.send(M.MAVLink_command_long_message(1, 1, 176, 0, 1, 3, 0, 0, 0, 0, 0))
        assert acks(out) == [] and core.mode is Mode.AUTO_LOITER
        assert of_type(out, "HEARTBEAT") == []
        steps = 0
        while not acks(out):
            out = core.advance(1)
            steps += 1
            if not acks(out):
                assert core.mode is Mode.AUTO_LOITER
        assert lo <= steps <= hi and core.mode is Mode.POSCTL, steps
        hbs = of_type(out, "HEARTBEAT")
        assert all(h.custom_mode == Mode.POSCTL.custom_mode for h in hbs)
        # heartbeats at 1 Hz only; a keepalive repeats the last streamed one (no news)
        out = core.advance(3000)
        assert len(of_type(out, "HEARTBEAT", API)) == 3
        last = of_type(out, "HEARTBEAT", API)[-1]
        cl.send(M.MAVLink_command_long_message(1, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0))
        core.advance(300)
        assert core.mode is Mode.AUTO_LOITER
        assert of_type(core.heartbeat(), "HEARTBEAT", API)[0].custom_mode == last.custom_mode


def test_no_gps_refuses_hold_return_takeoff_and_mission_but_not_land_or_offboard():
    """--no-gps: no global position; mode_requirements.cpp ``getModeRequirements``: Hold,
    Return, Takeoff and Mission need it (refused), Land and Offboard a local one only."""
    core = make_core(gps=False)
    cl = Client(core)
    for cmd, params in ((176, (1, 4, 3)), (20, ()), (22, ()), (176, (1, 4, 4))):
        assert acks(cl.command(cmd, *params))[0].result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert acks(cl.command(21))[0].result == M.MAV_RESULT_ACCEPTED
    cl.position(0, 0, -2.0)
    assert acks(cl.command(176, 1, 6, 0))[0].result == M.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize("step_ms", [1, 5, 10])
def test_odd_lockstep_quanta_apply_the_setpoint_at_the_quantum_s_first_step(step_ms):
    """In lockstep the setpoint that opens a quantum acts from its first physics step (PX4's
    rate loop runs on every gyro sample), with --lockstep-step-ms 1, 5 or 10 (the motor path
    used to run only on even physics steps: an odd quantum applied it 1 ms late)."""
    core = make_core(lockstep_step_us=step_ms * 1000)
    cl = Client(core)
    hover = core.params["MPC_THR_HOVER"]
    cl.rates(thrust=hover)
    core.lockstep_quantum()
    cl.command(400, 1)
    cl.command(176, 1, 6, 0)
    for _ in range(max(2, 41 // step_ms)):
        cl.rates(thrust=hover)
        core.lockstep_quantum()
    assert core.mode is Mode.OFFBOARD and core.armed
    seen = []
    step = core.plant.step

    def spy(x, omega, *rest):
        seen.append(list(omega))
        return step(x, omega, *rest)

    core.plant.step = spy
    for thrust in (0.8, 0.3, 0.8, 0.3):
        before = list(core.omega_cmd)
        seen.clear()
        cl.rates(thrust=thrust)
        core.lockstep_quantum()
        assert seen[0] != before, (step_ms, thrust, core.vs.steps)
        assert math.isclose(core.thrust_sp, thrust, rel_tol=1e-6)


def test_offboard_attitude_rates_then_position_for_both_vehicles():
    for name in ("paper_quad", "iris_x"):
        core = make_core(name)
        cl = Client(core)
        hover = core.params["MPC_THR_HOVER"]
        cl.rates(thrust=hover)
        cl.command(400, 1)
        cl.command(176, 1, 6, 0)
        # fly_offboard calls the setpoint within this iteration; the defaults only say so
        fly_offboard(
            core, cl, 1.0, lambda cl=cl, hover=hover: cl.rates(thrust=min(1.0, hover * 1.3))
        )
        assert core.x[2] < -0.3, name
        fly_offboard(core, cl, 8.0, lambda cl=cl: cl.position(2.0, -1.0, -3.0, yaw=0.5))
        pos = core.x[0:3]
        assert np.allclose(pos, (2.0, -1.0, -3.0), atol=0.1), (name, pos)
        att = core.build("ATTITUDE")
        roll, pitch, yaw = att.roll, att.pitch, att.yaw
        assert abs(yaw - 0.5) < 0.05 and abs(roll) < 0.02 and abs(pitch) < 0.02


def test_velocity_and_body_frame_setpoints():
    core = make_core()
    cl = Client(core)
    arm_offboard_hover(core, cl, z=-2.0, settle_s=3.0)
    fly_offboard(core, cl, 3.0, lambda: cl.position(0, 0, 0, mask=MASK_VEL, vel=(1.0, 0.0, 0.0)))
    assert core.x[3] == pytest.approx(1.0, abs=0.05)
    # BODY_OFFSET_NED: 1 m to the right of where we are, at constant altitude
    x0 = core.x[0:3].copy()
    cl.position(0.0, 1.0, 0.0, mask=MASK_POS, frame=M.MAV_FRAME_BODY_OFFSET_NED)
    sp = core.offboard_sp.pos.pos_ned_m
    assert sp[0] == pytest.approx(x0[0], abs=1e-3) and sp[1] == pytest.approx(x0[1] + 1.0, abs=1e-3)


def test_attitude_setpoint_and_thrust_body():
    core = make_core()
    cl = Client(core)
    arm_offboard_hover(core, cl, z=-3.0, settle_s=3.0)
    hover = core.params["MPC_THR_HOVER"]
    q = (math.cos(0.05), math.sin(0.05), 0.0, 0.0)  # 0.1 rad roll
    fly_offboard(core, cl, 1.0, lambda: cl.rates(mask=0x07, q=q, thrust=hover))
    att = core.build("ATTITUDE")
    assert att.roll == pytest.approx(0.1, abs=0.01)
    # thrust_body (bit 32): thrust = -thrust_body[2]; pymavlink lacks the field, so append it
    msg = M.MAVLink_set_attitude_target_message(0, 1, 1, 0x07 | 32, list(q), 0, 0, 0, 0.0)
    frame = msg.pack(cl.mav)
    payload = bytes(frame[10 : 10 + frame[1]]).ljust(39, b"\0") + struct.pack("<3f", 0.0, 0.0, -0.3)
    mav2 = M.MAVLink(None, 255, 190)
    raw = mav2.parse_buffer(bytes(_frame_with_payload(mav2, 82, payload)))
    core.receive(API, raw[0])
    assert core.offboard_sp.thrust == pytest.approx(0.3, abs=1e-6)


def _frame_with_payload(mav, msgid: int, payload: bytes) -> bytes:
    from pymavlink.generator.mavcrc import x25crc

    hdr = struct.pack(
        "<BBBBBBBHB", 253, len(payload), 0, 0, 0, 255, 190, msgid & 0xFFFF, msgid >> 16
    )
    crc = x25crc(hdr[1:] + payload)
    crc.accumulate_str(struct.pack("B", M.mavlink_map[msgid].crc_extra))
    return hdr + payload + struct.pack("<H", crc.crc)


def test_actuator_control_target_drives_the_motors_through_the_thrust_curve():
    """Per-motor normalized thrust (PX4's ActuatorMotors): the vehicle inverts THR_MDL_FAC
    (mixer_module FunctionMotors::updateValues), the motor follows the curve: the rotor speed
    is that of the thrust, whatever THR_MDL_FAC; SERVO_OUTPUT_RAW shows the command."""
    core = make_core("iris_x")
    cl = Client(core)

    def act(t):
        return cl.send(
            M.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, list(t) + [0.0] * 4)
        )

    act((0.0,) * 4)
    cl.command(400, 1)
    cl.command(176, 1, 6, 0)
    core.advance(2)
    hover = core.vehicle.hover_thrust_normalized
    fly_offboard(core, cl, 1.0, lambda: act((hover * 1.1,) * 4))
    w = core.vehicle.omega_max_rad_s * math.sqrt(hover * 1.1)
    assert core.omega_cmd == pytest.approx([w] * 4)
    assert core.x[2] < -0.1  # 10 % above hover: climbing
    servo = core.build("SERVO_OUTPUT_RAW")
    assert servo.servo1_raw == round(1000 + 1000 * hover * 1.1)  # THR_MDL_FAC 0: u = t
    # THR_MDL_FAC changes the command, not the thrust
    cl.set_param("THR_MDL_FAC", 1.0)
    act((0.5,) * 4)
    core.advance(2)
    assert core.omega_cmd[0] == pytest.approx(core.vehicle.omega_max_rad_s * math.sqrt(0.5))
    assert core.motor_u[0] == pytest.approx(math.sqrt(0.5))  # fac 1: t = u^2
    assert core.build("SERVO_OUTPUT_RAW").servo1_raw == round(1000 + 1000 * math.sqrt(0.5))


# ------------------------------------------------------------------ bad input
BAD_SETPOINTS = [
    ("nan_setpoint", lambda cl: cl.rates(thrust=float("nan"))),
    ("nan_setpoint", lambda cl: cl.rates(rates=(float("inf"), 0, 0))),
    ("out_of_range", lambda cl: cl.rates(thrust=1.5)),
    ("out_of_range", lambda cl: cl.rates(rates=(0, 80.0, 0))),
    ("non_unit_quaternion", lambda cl: cl.rates(mask=0x07, q=(0.5, 0, 0, 0))),
    ("nan_setpoint", lambda cl: cl.rates(mask=0x07, q=(float("nan"), 0, 0, 0))),
    ("empty_setpoint", lambda cl: cl.rates(mask=0x87)),
    ("nan_setpoint", lambda cl: cl.position(float("nan"), 0, -1)),
    ("out_of_range", lambda cl: cl.position(1e7, 0, -1)),
    ("unsupported_frame", lambda cl: cl.position(0, 0, -1, frame=M.MAV_FRAME_GLOBAL_INT)),
    ("empty_setpoint", lambda cl: cl.position(0, 0, -1, mask=0x1FF)),
    (
        "out_of_range",
        lambda cl: cl.send(
            M.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [1.2] + [0.0] * 7)
        ),
    ),
    (
        "nan_setpoint",
        lambda cl: cl.send(
            M.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [float("nan")] * 8)
        ),
    ),
    (
        "unsupported_setpoint",
        lambda cl: cl.send(M.MAVLink_set_actuator_control_target_message(0, 2, 1, 1, [0.0] * 8)),
    ),
]


def test_bad_setpoints_are_rejected_counted_reported_once_and_never_reach_physics():
    core = make_core()
    cl = Client(core)
    arm_offboard_hover(core, cl, z=-2.0, settle_s=3.0)
    for kind, send in BAD_SETPOINTS:
        before = core.rejections[kind]
        first = kind not in core.outbox.reported
        out = send(cl)
        assert core.rejections[kind] == before + 1, kind
        assert not out.setpoint_accepted
        assert (len(texts(out)) >= 1) == first, kind  # one STATUSTEXT per kind
        core.advance(20)
    assert np.all(np.isfinite(core.x)) and core.x[2] == pytest.approx(-2.0, abs=0.05)
    # only bad setpoints for > COM_OF_LOSS_T: they are no proof of life -> failsafe
    for _ in range(60):
        cl.rates(thrust=float("nan"))
        core.advance(20)
    assert core.failsafe is not None and np.all(np.isfinite(core.x))


def test_bad_params_are_rejected_with_the_current_value_echoed():
    core = make_core()
    cl = Client(core)
    out = cl.set_param("COM_OF_LOSS_T", float("nan"))
    assert of_type(out, "PARAM_VALUE")[0].param_value == 1.0
    assert core.rejections["param_rejected"] == 1
    # out of range: stored and echoed, as PX4's param_set (no range check; issue 13)
    for value in (1e5, -5.0):
        out = cl.set_param("COM_OF_LOSS_T", value)
        assert of_type(out, "PARAM_VALUE")[0].param_value == value
    assert core.rejections["param_out_of_range"] == 2
    out = cl.set_param("NO_SUCH_PARAM", 1.0)
    assert of_type(out, "PARAM_VALUE") == [] and core.rejections["unknown_param"] == 1
    out = cl.set_param("MAV_SYS_ID", 3, M.MAV_PARAM_TYPE_INT32)
    assert core.params["MAV_SYS_ID"] == 1


# ------------------------------------------------------------------ params
def test_param_list_read_set_with_int_params_bytewise():
    core = make_core("iris_x")
    cl = Client(core)
    out = cl.send(M.MAVLink_param_request_list_message(1, 1))
    pv = [p for p in of_type(out, "PARAM_VALUE") if p.param_id != "_HASH_CHECK"]
    names = [p.param_id for p in pv]
    for required in (
        "COM_OF_LOSS_T",
        "COM_DISARM_PRFLT",
        "MIS_TAKEOFF_ALT",
        "MPC_THR_HOVER",
        "THR_MDL_FAC",
    ):
        assert required in names
    assert [p.param_index for p in pv] == list(range(len(pv))) and {p.param_count for p in pv} == {
        len(pv)
    }
    hover = next(p for p in pv if p.param_id == "MPC_THR_HOVER")
    assert (
        hover.param_value == pytest.approx(0.5206, abs=1e-4)
        and hover.param_type == M.MAV_PARAM_TYPE_REAL32
    )
    act = next(p for p in pv if p.param_id == "COM_OBL_RC_ACT")
    assert act.param_type == M.MAV_PARAM_TYPE_INT32
    # PX4 puts int32 bytewise into the float field
    bits = struct.pack("<i", 4)
    out = cl.set_param("COM_OBL_RC_ACT", 4, M.MAV_PARAM_TYPE_INT32)
    echoed = of_type(out, "PARAM_VALUE")[0]
    assert struct.pack("<f", echoed.param_value) == bits and core.params["COM_OBL_RC_ACT"] == 4
    out = cl.set_param("MIS_TAKEOFF_ALT", 4.0)
    assert of_type(out, "PARAM_VALUE")[0].param_value == 4.0
    out = cl.send(M.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1))
    assert of_type(out, "PARAM_VALUE")[0].param_value == 4.0
    idx = names.index("THR_MDL_FAC")
    out = cl.send(M.MAVLink_param_request_read_message(1, 1, b"", idx))
    assert of_type(out, "PARAM_VALUE")[0].param_id == "THR_MDL_FAC"


def test_takeoff_uses_mis_takeoff_alt_holds_then_lands_and_disarms():
    core = make_core("iris_x")
    cl = Client(core)
    cl.set_param("MIS_TAKEOFF_ALT", 3.0)
    cl.command(400, 1)
    cl.command(22, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"))
    landed = []
    for _ in range(30):
        landed.append(of_type(core.advance(200), "EXTENDED_SYS_STATE", API)[-1].landed_state)
    assert M.MAV_LANDED_STATE_TAKEOFF in landed and landed[-1] == M.MAV_LANDED_STATE_IN_AIR
    assert core.mode is Mode.AUTO_LOITER and core.x[2] == pytest.approx(-3.0, abs=0.15)
    assert acks(cl.command(21))[0].result == 0
    out = []
    for _ in range(80):
        out += core.advance(100)
        if not core.armed:
            break
    states = [m.landed_state for m in of_type(out, "EXTENDED_SYS_STATE", API)]
    assert M.MAV_LANDED_STATE_LANDING in states and states[-1] == M.MAV_LANDED_STATE_ON_GROUND
    assert not core.armed and "Disarmed by auto disarm on land" in texts(out)


def test_return_to_launch_flies_home_and_lands():
    core = make_core()
    cl = Client(core)
    cl.set_param("RTL_RETURN_ALT", 4.0)
    arm_offboard_hover(core, cl, z=-2.0, settle_s=3.0)
    fly_offboard(core, cl, 5.0, lambda: cl.position(5.0, 3.0, -2.0))
    cl.command(20)
    for _ in range(300):
        core.advance(100)
        if not core.armed:
            break
    assert not core.armed
    assert np.allclose(core.x[0:3], (0, 0, 0), atol=0.3)


# ------------------------------------------------------------------ streams, time
def _gcs_hello(core) -> None:
    """A ground station's heartbeat on the GCS link (QGC sends one every second)."""
    Client(core).send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), link=GCS)


def test_gcs_link_is_quiet_until_a_ground_station_speaks():
    core = make_core()
    out = core.advance(2000)
    assert len(of_type(out, "HEARTBEAT", GCS)) >= 2
    assert of_type(out, "ATTITUDE", GCS) == [] and len(of_type(out, "ATTITUDE", API)) > 100
    _gcs_hello(core)
    assert len(of_type(core.advance(1000), "ATTITUDE", GCS)) >= 45


def test_stream_rates_match_px4_within_10_percent():
    core = make_core()
    _gcs_hello(core)
    core.advance(1)  # t = 0 burst
    out = core.advance(10_000)
    for link, table in ((API, API_RATES_HZ), (GCS, GCS_RATES_HZ)):
        for name, hz in table.items():
            n = len(of_type(out, name, link))
            assert abs(n - hz * 10) <= max(1, 0.1 * hz * 10), (link, name, n, hz)


def test_set_message_interval_changes_rate_and_can_stop_a_stream():
    core = make_core()
    cl = Client(core)
    _gcs_hello(core)
    cl.command(511, STREAM_IDS["ATTITUDE"], 5000)  # 200 Hz on the API link
    cl.command(511, STREAM_IDS["ODOMETRY"], -1)
    out = core.advance(1000)
    assert abs(len(of_type(out, "ATTITUDE", API)) - 200) <= 1
    assert of_type(out, "ODOMETRY", API) == []
    assert abs(len(of_type(out, "ATTITUDE", GCS)) - 50) <= 1  # other link unchanged
    cl.command(511, STREAM_IDS["ATTITUDE"], 0)  # back to default
    assert abs(len(of_type(core.advance(1000), "ATTITUDE", API)) - 100) <= 1
    mi = of_type(cl.command(510, STREAM_IDS["ODOMETRY"]), "MESSAGE_INTERVAL")[0]
    assert mi.interval_us == -1


def test_timesync_answers_requests_with_sim_time():
    core = make_core()
    cl = Client(core)
    core.advance(1234)
    out = cl.send(M.MAVLink_timesync_message(0, 987654321))
    ts = of_type(out, "TIMESYNC")
    assert len(ts) == 1 and ts[0].tc1 == 1_234_000_000 and ts[0].ts1 == 987654321
    assert of_type(cl.send(M.MAVLink_timesync_message(5, 6)), "TIMESYNC") == []  # a reply: ignored


def test_lockstep_quantum_contract():
    core = make_core()
    cl = Client(core)
    cl.rates(thrust=0.0)
    for i in range(1, 4):
        out = core.lockstep_quantum()
        assert core.time_us == i * 10_000
        tail = [(lk, m.get_type()) for lk, m in out[-3:]]
        assert tail == [
            (API, "ATTITUDE_QUATERNION"),
            (API, "LOCAL_POSITION_NED"),
            (API, "ODOMETRY"),  # last: it closes the quantum's state
        ]
        assert out[-2][1].time_boot_ms == out[-3][1].time_boot_ms == i * 10
        assert out[-1][1].time_usec == i * 10_000
    t = core.time_us
    ka = core.keepalive()
    assert core.time_us == t and of_type(ka, "HEARTBEAT", API) and of_type(ka, "SYS_STATUS", GCS)


def test_two_identical_runs_are_bit_identical_with_noise_and_disturbance():
    from simbridge.core import TelemetryConfig
    from simbridge.disturbances import make_disturbance
    from simbridge.model.vehicle import load_vehicle

    def run():
        v = load_vehicle("paper_quad")
        core = make_core(
            telemetry=TelemetryConfig(pos_noise_m=0.01, att_noise_rad=0.01, latency_ms=5),
            disturbance=make_disturbance("turbulence", v, 3),
            seed=3,
        )
        cl = Client(core)
        cl.position(0, 0, -1)
        cl.command(400, 1)
        cl.command(176, 1, 6, 0)
        frames = []
        for i in range(150):
            cl.position(0.01 * i, 0, -1)
            core.keepalive()  # must not perturb the simulation
            frames += [m.pack(M.MAVLink(None, 1, 1)) for _, m in core.lockstep_quantum()]
        return core.x.copy(), frames

    a, b = run(), run()
    assert np.array_equal(a[0], b[0]) and a[1] == b[1]


def test_odometry_velocity_is_ned_and_hover_thrust_is_exact():
    """PX4 >= 1.14 streams/ODOMETRY.hpp: velocity in the local NED frame (simbridge sent it in
    the body frame); MPC_THR_HOVER is the vehicle's exact value, not rounded to 4 digits."""
    core = make_core()
    assert core.params["MPC_THR_HOVER"] == core.vehicle.hover_thrust_normalized
    core.vs.x[3:6] = (1.0, 2.0, -0.5)
    q = (math.cos(0.4), 0.0, 0.0, math.sin(0.4))  # yawed 0.8 rad: body != NED
    core.vs.x[6:10] = q
    od = core.build("ODOMETRY")
    assert od.frame_id == M.MAV_FRAME_LOCAL_NED and od.child_frame_id == M.MAV_FRAME_LOCAL_NED
    assert (od.vx, od.vy, od.vz) == pytest.approx((1.0, 2.0, -0.5))


def test_rates_setpoint_with_an_ignored_roll_or_pitch_rate_is_dropped_and_no_proof_of_life():
    """mavlink_receiver.cpp handle_message_set_attitude_target: with the attitude ignored, a
    rates setpoint is published only when roll and pitch rates are used (an ignored yaw rate
    is 0); otherwise nothing, so no offboard_control_mode either: no proof of life."""
    core = make_core()
    cl = Client(core)
    for mask in (0x80 | 1, 0x80 | 2):
        out = cl.rates(thrust=0.5, mask=mask)
        assert not out.setpoint_accepted and core.last_sp_us is None
    assert core.rejections["empty_setpoint"] == 2
    out = cl.rates(rates=(0.0, 0.0, 0.3), thrust=0.5, mask=0x80 | 4)
    assert out.setpoint_accepted and core.offboard_sp.rates == (0.0, 0.0, 0.0)


def test_a_keepalive_repeats_what_was_streamed_and_tells_no_news():
    """A wall-clock keepalive at the frozen time repeats the last message of each stream: a
    loaded client must not learn the landed state or a battery reading before the stream of
    vehicle time sends it (the lockstep flight would end a tick earlier)."""
    core = make_core()
    last = {}
    for link, m in core.advance(1234) + core.advance(400):
        last[(link, m.get_type())] = m
    ka = core.keepalive()
    assert core.time_us == 1_634_000
    repeated = {(link, m.get_type()) for link, m in ka if (link, m.get_type()) in last}
    for link, m in ka:
        if (link, m.get_type()) in last:
            assert m is last[(link, m.get_type())], m.get_type()
    for t in ("HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "BATTERY_STATUS", "ODOMETRY"):
        assert (API, t) in repeated, t
