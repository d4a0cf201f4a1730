"""Pure pieces of simbridge: thrust curve, allocation, rate controller API, MAVLink codec."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as M

from simbridge.autopilot.control import Mixer, RateController
from simbridge.model.thrust_curve import ThrustCurve
from simbridge.model.vehicle import load_vehicle
from simbridge.physics import Plant
from simbridge.protocol.codec import LinkCodec


@pytest.mark.parametrize("name,hover", [("paper_quad", 0.1415), ("iris_x", 0.5206)])
def test_hover_thrust_per_vehicle_config(name, hover):
    p = load_vehicle(name)
    assert p.hover_thrust_normalized == pytest.approx(hover, abs=5e-4)
    # all motors at the hover thrust fraction give exactly the hover rotor speed
    assert ThrustCurve.for_vehicle(p).speed_for_fraction(
        p.hover_thrust_normalized
    ) == pytest.approx(p.hover_omega_rad_s)


@given(fac=st.floats(0.0, 1.0), t=st.floats(0.0, 1.0))
@settings(max_examples=200, deadline=None)
def test_thrust_curve_inverse_round_trip(fac, t):
    c = ThrustCurve(0.0, 1000.0, fac)
    u = c.command(t)
    assert 0.0 <= u <= 1.0
    assert c.thrust_fraction(u) == pytest.approx(t, abs=1e-9)


def test_thrust_curve_endpoints_and_clipping():
    c = ThrustCurve(50.0, 1000.0, 0.5)
    assert c.rotor_speed(1.0) == 1000.0 and c.rotor_speed(2.0) == 1000.0
    assert c.rotor_speed(0.0) == 50.0 and c.rotor_speed(float("nan")) == 50.0
    assert c.thrust_fraction(0.5) == pytest.approx(0.5 * 0.25 + 0.5 * 0.5)
    with pytest.raises(ValueError):
        ThrustCurve(0.0, 1.0, 1.5)


@pytest.mark.parametrize("name", ["paper_quad", "iris_x"])
def test_mixer_is_exact_when_unsaturated_and_stays_in_range_when_not(name):
    p = load_vehicle(name)
    mix = Mixer(p)
    T = p.weight_N
    t = mix.allocate(T, 0.05, -0.03, 0.01)
    wrench = p.mixer @ (np.array(t) * p.omega_max_rad_s**2)
    assert np.allclose(wrench, (T, 0.05, -0.03, 0.01), atol=1e-9) and not mix.saturated
    # impossible demand: full thrust plus full roll and yaw -> clipped, roll kept over yaw
    lo, hi = p.wrench_bounds()
    t = mix.allocate(p.max_thrust_N, 0.5 * hi[1], 0.0, hi[3])
    assert mix.saturated and all(0.0 <= v <= 1.0 for v in t)
    w = p.mixer @ (np.array(t) * p.omega_max_rad_s**2)
    assert w[1] == pytest.approx(0.5 * hi[1], rel=0.05)


def test_rate_controller_public_api_holds_rates_in_the_loop():
    p = load_vehicle("iris_x")
    plant = Plant(p, 1e-3)
    x = plant.hover_state((0, 0, -10.0))
    rc = RateController(p)
    sp = (0.5, -0.3, 0.2)
    for _ in range(1500):
        cmd = rc.update(1e-3, sp, p.hover_thrust_normalized, x)
        assert isinstance(cmd, np.ndarray) and cmd.shape == (4,)
        x = plant.step(x, cmd)
    assert np.allclose(x[10:13], sp, atol=0.02)
    assert all(0.0 <= u <= 1.0 for u in rc.motor_u)


def _step_response(p, gains, sp=(0.0, 3.0, 0.0), t_s=0.3):
    plant = Plant(p, 1e-3)
    x = plant.hover_state((0, 0, -10.0))
    rc = RateController(p, gains=gains)
    trace = []
    for _ in range(int(round(t_s / 1e-3))):
        x = plant.step(x, rc.update(1e-3, sp, p.hover_thrust_normalized, x))
        trace.append(x[11])
    return np.array(trace)


def test_rate_feedforward_cancels_rotational_drag():
    """paper_quad's k_r / I is 13 /s: without PX4's rate FF the P term holds only
    18 / (18 + 13) of a steady rate and the integrator (15 /s) takes seconds; with the
    default FF = k_r / I the loop is first order, tau = 1 / (k_p + k_r / I) = 32 ms, which
    the tracking MPC models (rates_interface)."""
    from simbridge.autopilot.control import Gains

    p = load_vehicle("paper_quad")
    tau = 1.0 / (18.0 + p.drag_rotational_N_m_s[1] / p.inertia_kg_m2[1])
    w = _step_response(p, Gains())
    k = int(round(tau / 1e-3)) - 1
    assert w[k] == pytest.approx(3.0 * (1 - math.exp(-1)), rel=0.05)
    assert w[-1] == pytest.approx(3.0, rel=0.02)  # (the integrator overshoots by ~1.4 %)
    w0 = _step_response(p, Gains(rate_ff=(0.0, 0.0, 0.0)))
    assert w0[-1] < 0.8 * 3.0  # PX4's default FF = 0: still lagging after 0.3 s


def _frame(msg) -> bytes:
    return bytes(msg.pack(M.MAVLink(None, 255, 190)))


def test_codec_classifies_every_kind_of_bad_datagram():
    codec = LinkCodec(1, 1)
    good = _frame(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    assert codec.decode(good).messages[0].get_type() == "HEARTBEAT"
    bad_crc = bytearray(good)
    bad_crc[-2] ^= 0x55
    unknown = bytearray(good)
    unknown[7:10] = b"\x39\x30\x00"
    cases = {
        b"\x01\x02hello": ["garbage"],
        bytes(bad_crc): ["bad_crc"],
        good[:7]: ["truncated"],
        bytes(unknown): ["unknown_id"],
        b"": ["garbage"],  # an empty datagram is counted too
    }
    for data, kinds in cases.items():
        d = codec.decode(data)
        assert d.messages == [] and d.errors == kinds, (data, d.errors)
    # a truncated frame does not swallow the next datagram
    d = codec.decode(good)
    assert [m.get_type() for m in d.messages] == ["HEARTBEAT"] and d.errors == []
    # two frames in one datagram
    assert len(codec.decode(good + good).messages) == 2


@given(st.binary(max_size=300))
@settings(max_examples=300, deadline=None)
def test_codec_never_raises_on_random_bytes(data):
    d = LinkCodec(1, 1).decode(data)
    assert all(
        k in ("garbage", "bad_crc", "unknown_id", "truncated", "malformed") for k in d.errors
    )


def test_codec_sequence_numbers_wrap_per_link():
    a, b = LinkCodec(1, 1), LinkCodec(1, 1)
    hb = M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
    seqs = [a.encode(hb)[4] for _ in range(300)]
    assert seqs[:3] == [0, 1, 2] and seqs[256] == 0 and b.encode(hb)[4] == 0
    assert math.isfinite(seqs[-1])
