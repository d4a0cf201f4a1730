"""Ground-station commands on the sans-IO vehicle (issue 13 item 4): go-to (DO_REPOSITION),
orbit (DO_ORBIT), DO_CHANGE_SPEED, PROTOCOL_VERSION. Vehicle time only: every figure is
simulated seconds, so load cannot change a result."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from simbridge.autopilot import messages
from simbridge.autopilot.guided import Orbit
from simbridge.core import API
from simbridge.model.quat import yaw_of
from simbridge.protocol.codec import LinkCodec
from simbridge.protocol.px4 import Mode
from simbridge_helpers import Client, acks, make_core, of_type, texts

NAN = float("nan")


def _airborne(alt_m: float = 3.0):
    """iris_x armed, taken off (NAV_TAKEOFF) and holding at ``alt_m`` above home."""
    core = make_core("iris_x")
    cl = Client(core)
    cl.set_param("MIS_TAKEOFF_ALT", alt_m)
    cl.command(400, 1)
    cl.command(22, 0, 0, 0, NAN, NAN, NAN, NAN)
    core.advance(6000)
    assert core.mode is Mode.AUTO_LOITER and core.x[2] == pytest.approx(-alt_m, abs=0.15)
    return core, cl


def _command_int(cl: Client, cmd: int, frame: int, p: list, x: int, y: int, z: float) -> list:
    msg = M.MAVLink_command_int_message(1, 1, frame, cmd, 0, 0, *p, x, y, z)
    return cl.until_ack(cl.send(msg))


def _latlon_e7(core, n: float, e: float) -> tuple[int, int]:
    lat, lon, _ = messages.geo(core.snapshot.site, n, e, 0.0)
    return lat, lon


def _fly(core, seconds: float, every_ms: int = 20) -> list[np.ndarray]:
    """States sampled every ``every_ms`` of vehicle time."""
    out = []
    for _ in range(int(seconds * 1000 / every_ms)):
        core.advance(every_ms)
        out.append(core.x.copy())
    return out


def test_goto_flies_to_the_global_target_at_the_asked_speed_facing_it_then_holds():
    core, cl = _airborne()
    lat, lon = _latlon_e7(core, 12.0, 5.0)
    out = _command_int(
        cl,
        M.MAV_CMD_DO_REPOSITION,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        [2.0, M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, NAN],
        lat,
        lon,
        4.0,
    )
    assert [a.result for a in acks(out)] == [M.MAV_RESULT_ACCEPTED]
    assert core.mode is Mode.AUTO_LOITER  # PX4: go-to is Hold at the new place
    xs = _fly(core, 14.0)
    speeds = [math.hypot(x[3], x[4]) for x in xs]
    assert max(speeds) == pytest.approx(2.0, abs=0.25)  # param1: ground speed
    mid = xs[len(xs) // 3]  # on the way: facing the target (MPC_YAW_MODE 0)
    assert yaw_of(tuple(mid[6:10])) == pytest.approx(math.atan2(5.0, 12.0), abs=0.1)
    assert np.allclose(core.x[0:3], (12.0, 5.0, -4.0), atol=0.2)  # 4 m above home
    assert math.hypot(core.x[3], core.x[4]) < 0.1 and core.mode is Mode.AUTO_LOITER


def test_goto_command_long_amsl_with_yaw_and_change_speed_midway():
    core, cl = _airborne()
    site = core.snapshot.site
    lat, lon, _ = messages.geo(site, -20.0, 0.0, 0.0)
    out = cl.command(
        M.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.pi / 2, lat * 1e-7, lon * 1e-7, site.home_alt_m + 5
    )
    assert acks(out)[0].result == M.MAV_RESULT_ACCEPTED
    xs = _fly(core, 2.0)
    v_default = max(math.hypot(x[3], x[4]) for x in xs)
    assert v_default == pytest.approx(5.0, abs=0.5)  # param1 -1: MPC_XY_CRUISE
    out = cl.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 1.0, -1)
    assert acks(out)[0].result == M.MAV_RESULT_ACCEPTED
    xs = _fly(core, 3.0)
    assert math.hypot(xs[-1][3], xs[-1][4]) == pytest.approx(1.0, abs=0.15)
    _fly(core, 14.0)
    assert np.allclose(core.x[0:3], (-20.0, 0.0, -5.0), atol=0.25)
    assert yaw_of(tuple(core.x[6:10])) == pytest.approx(math.pi / 2, abs=0.05)  # param4 rad


def test_goto_while_disarmed_changes_only_the_mode_and_bad_targets_are_denied():
    core = make_core("iris_x")
    cl = Client(core)
    cl.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 6)  # Land
    out = cl.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, 47.3978, 8.5456, 500)
    assert acks(out)[0].result == M.MAV_RESULT_ACCEPTED and core.mode is Mode.AUTO_LOITER
    core.advance(2000)
    assert not core.armed and np.allclose(core.x[0:3], 0.0, atol=1e-6)
    out = cl.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, 123.0, 8.5, 500)
    assert acks(out)[0].result == M.MAV_RESULT_DENIED
    assert any("Reposition rejected: lat/lon 123" in t for t in texts(out))
    nogps = make_core("iris_x", gps=False)
    out = Client(nogps).command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, 47.39, 8.54, 500)
    assert acks(out)[0].result == M.MAV_RESULT_DENIED
    assert "Reposition rejected: no global position" in texts(out)


def test_orbit_circles_the_centre_clockwise_at_the_radius_and_speed_facing_the_centre():
    core, cl = _airborne()
    lat, lon = _latlon_e7(core, 0.0, 0.0)  # centre: home, below the vehicle
    out = _command_int(
        cl, M.MAV_CMD_DO_ORBIT, M.MAV_FRAME_GLOBAL_INT, [5.0, 2.0, 0, NAN], lat, lon, NAN
    )
    assert [a.result for a in acks(out)] == [M.MAV_RESULT_ACCEPTED]
    assert core.mode is Mode.ORBIT
    hb = of_type(core.advance(1000), "HEARTBEAT", API)[-1]
    assert hb.custom_mode == (3 << 16) | (1 << 24)  # POSCTL / ORBIT, px4_custom_mode.h
    _fly(core, 8.0)  # approach and settle
    xs = _fly(core, 10.0)
    radii = [math.hypot(x[0], x[1]) for x in xs]
    speeds = [math.hypot(x[3], x[4]) for x in xs]
    assert np.mean(radii) == pytest.approx(5.0, abs=0.2) and max(radii) - min(radii) < 0.5
    assert np.mean(speeds) == pytest.approx(2.0, abs=0.15)
    # clockwise seen from above (NED): the angular rate about down is positive
    wz = [(x[0] * x[4] - x[1] * x[3]) / max(x[0] ** 2 + x[1] ** 2, 1e-6) for x in xs]
    assert np.mean(wz) == pytest.approx(2.0 / 5.0, abs=0.05)
    x = xs[-1]
    assert abs(math.remainder(yaw_of(tuple(x[6:10])) - math.atan2(-x[1], -x[0]), math.tau)) < 0.2
    assert core.x[2] == pytest.approx(-3.0, abs=0.2)  # param7 NaN: the current altitude


def test_orbit_counter_clockwise_tangent_yaw_and_a_too_fast_orbit_is_denied_with_a_reason():
    core, cl = _airborne()
    here = (NAN, NAN, NAN)  # no lat/lon/alt: around the previous centre, at this altitude
    out = cl.command(M.MAV_CMD_DO_ORBIT, 4.0, 2.5, 0, 0, *here)  # 2.5^2 < 2 * 4: accepted
    assert acks(out)[0].result == M.MAV_RESULT_ACCEPTED
    out = cl.command(M.MAV_CMD_DO_ORBIT, 2.0, 2.5, 0, 0, *here)  # 2.5^2 >= 2 * 2: too fast
    assert acks(out)[0].result == M.MAV_RESULT_DENIED
    assert any("Orbit rejected: 2.5 m/s too fast for radius 2 m" in t for t in texts(out))
    out = cl.command(M.MAV_CMD_DO_ORBIT, -4.0, 1.5, 3, 0, *here)  # counter-clockwise, tangent
    assert acks(out)[0].result == M.MAV_RESULT_ACCEPTED
    o = core.nav.orbit
    assert isinstance(o, Orbit) and o.velocity_m_s == -1.5 and o.yaw_behaviour == 3
    _fly(core, 10.0)
    xs = _fly(core, 6.0)
    x = xs[-1]
    heading = math.atan2(x[4], x[3])  # the way it flies
    assert abs(math.remainder(yaw_of(tuple(x[6:10])) - heading, math.tau)) < 0.25
    wz = [(s[0] * s[4] - s[1] * s[3]) for s in xs]
    assert max(wz) < 0  # counter-clockwise
    out = cl.command(M.MAV_CMD_DO_ORBIT, 4.0, 1.0, 7, 0, *here)
    assert acks(out)[0].result == M.MAV_RESULT_DENIED
    out = cl.command(M.MAV_CMD_NAV_LAND)
    assert acks(out)[0].result == M.MAV_RESULT_ACCEPTED and core.nav.orbit is None


def test_each_new_command_gets_exactly_one_ack_and_bad_speed_is_denied():
    core, cl = _airborne()
    for cmd, p in (
        (M.MAV_CMD_DO_CHANGE_SPEED, (1, NAN, -1)),
        (M.MAV_CMD_DO_CHANGE_SPEED, (1, -2, -1)),
        (M.MAV_CMD_DO_ORBIT, (NAN, NAN, NAN, NAN, NAN, NAN, NAN)),
        (M.MAV_CMD_DO_REPOSITION, (-1, 0, 0, NAN, NAN, NAN, NAN)),
    ):
        out = cl.command(cmd, *p) + core.advance(50)
        assert [a.command for a in acks(out)] == [cmd]
    assert core.nav.cruise_speed_m_s == -1.0  # -2: back to MPC_XY_CRUISE


def test_protocol_version_by_command_and_by_request_message_frames_as_mavlink_2():
    core = make_core()
    cl = Client(core)
    for cmd, p in ((M.MAV_CMD_REQUEST_PROTOCOL_VERSION, (1,)), (M.MAV_CMD_REQUEST_MESSAGE, (300,))):
        out = cl.command(cmd, *p)
        assert [a.result for a in acks(out)] == [M.MAV_RESULT_ACCEPTED]
        pv = [m for _, m in out if m.get_msgId() == 300]
        assert len(pv) == 1 and (pv[0].version, pv[0].min_version, pv[0].max_version) == (
            200,
            100,
            200,
        )
    frame = pv[0].pack(M.MAVLink(None, 1, 1))
    # MAVLink 2: magic, payload length (trailing zero hashes truncated), msgid 300 LE
    assert frame[0] == 0xFD and frame[1] == 5 and frame[7:10] == bytes((44, 1, 0))
    crc = M.x25crc(frame[1:-2])
    crc.accumulate(bytes([217]))
    assert int.from_bytes(frame[-2:], "little") == crc.crc
    # our own codec has no PROTOCOL_VERSION: it calls it what it is, not a bad frame
    assert LinkCodec(1, 1).decode(frame).messages == []


def test_what_qgc_requests_on_connect_is_answered_at_once_each_with_one_ack():
    """QGC's initial connection (AUTOPILOT_VERSION, PROTOCOL_VERSION, component metadata,
    available modes, home): one ACK each at receipt, the message after it when there is one;
    what simbridge does not serve is DENIED (PX4's ``handle_request_message_command`` when no
    stream sent it), so QGC moves on instead of waiting for retries."""
    core = make_core()
    cl = Client(core)
    expected = {
        M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: (M.MAV_RESULT_ACCEPTED, "AUTOPILOT_VERSION"),
        300: (M.MAV_RESULT_ACCEPTED, "PROTOCOL_VERSION"),
        M.MAVLINK_MSG_ID_HOME_POSITION: (M.MAV_RESULT_ACCEPTED, "HOME_POSITION"),
        397: (M.MAV_RESULT_DENIED, None),  # COMPONENT_METADATA (not in pymavlink common)
        395: (M.MAV_RESULT_DENIED, None),  # COMPONENT_INFORMATION
        435: (M.MAV_RESULT_DENIED, None),  # AVAILABLE_MODES
    }
    for mid, (result, name) in expected.items():
        msg = M.MAVLink_command_long_message(
            1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, mid, 0, 0, 0, 0, 0, 0
        )
        out = cl.send(msg)  # at receipt: no vehicle time needed
        assert [a.result for a in acks(out)] == [result], mid
        others = [m.get_type() for _, m in out if m.get_type() not in ("COMMAND_ACK", "STATUSTEXT")]
        assert others == ([name] if name else []), (mid, others)
