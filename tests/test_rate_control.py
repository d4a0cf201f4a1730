"""PX4's rate loop and control allocation in simbridge, and the client's model of the loop:
PX4's equations against hand-computed numbers, the allocator's priorities, the MC_* parameters
over the PARAM protocol, and the tracking MPC built from the parameters it read."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from offboard.controllers import make_controller
from offboard.controllers.tracking.ratemodel import PARAM_NAMES, RateLoopModel
from simbridge.autopilot.allocation import Allocator
from simbridge.autopilot.control import RateController
from simbridge.model.config import ConfigError
from simbridge.model.rate_control import PX4_DEFAULTS, RateGains, normalized_mix
from simbridge.model.vehicle import load_vehicle, parse_vehicle
from simbridge.physics import Plant
from tests.simbridge_helpers import Client, make_core, of_type


@pytest.fixture(scope="module")
def paper_quad():
    return load_vehicle("paper_quad")


def test_px4_defaults_and_gains_formed_as_parameters_updated():
    """mc_rate_control_params.c defaults; K scales P, I, D but not FF."""
    g = RateGains.from_params({})
    assert g.p == (0.15, 0.15, 0.2) and g.i == (0.2, 0.2, 0.1) and g.d == (0.003, 0.003, 0.0)
    assert g.ff == (0.0, 0.0, 0.0) and g.int_lim == (0.3, 0.3, 0.3)
    g = RateGains.from_params({"MC_ROLLRATE_K": 2.0, "MC_ROLLRATE_FF": 0.05})
    assert g.p[0] == 0.3 and g.i[0] == 0.4 and g.d[0] == 0.006 and g.ff[0] == 0.05
    assert PX4_DEFAULTS["MC_AIRMODE"] == 0


def test_normalized_mix_is_pxs_normalization(paper_quad):
    """ControlAllocationPseudoInverse: on the "+" frame the roll column uses two motors, so its
    normalized entries are +-1; full collective thrust is every motor at 1; yaw +-1."""
    mix, scale = normalized_mix(paper_quad)
    assert np.allclose(mix[:, 0], 1.0)
    assert np.allclose(mix[:, 1], [0, -1, 0, 1]) and np.allclose(mix[:, 2], [1, 0, -1, 0])
    assert np.allclose(mix[:, 3], [1, -1, 1, -1])
    # one unit of roll: motors 2 and 4 at -+1 of 11.268 N at 0.23 m -> 5.18 N m
    f_max = paper_quad.k_f_N_s2 * paper_quad.omega_max_rad_s**2
    assert 1.0 / scale[1] == pytest.approx(2 * 0.23 * f_max)
    iris_mix, _ = normalized_mix(load_vehicle("iris_x"))
    # X frame: roll and pitch share the larger (pitch, short x arms) scale
    assert np.allclose(np.abs(iris_mix[:, 2]), math.sqrt(0.5), atol=1e-6)
    assert np.all(np.abs(iris_mix[:, 1]) < math.sqrt(0.5))


def test_rate_loop_is_pxs_rate_control_update_by_hand(paper_quad):
    """RateControl::update + updateIntegral, two 2 ms ticks, numbers worked out by hand."""
    gains = RateGains.from_params(
        {
            "MC_ROLLRATE_P": 0.1,
            "MC_ROLLRATE_I": 0.5,
            "MC_ROLLRATE_D": 0.001,
            "MC_ROLLRATE_FF": 0.05,
            "MC_ROLLRATE_K": 2.0,
            "MC_PITCHRATE_P": 0.1,
            "MC_PITCHRATE_D": 0.0,
            "MC_YAWRATE_P": 0.1,
            "MC_YAWRATE_I": 0.0,
            "MC_PR_INT_LIM": 0.001,
        }
    )
    rc = RateController(paper_quad, gains=gains)
    sp = (1.0, 0.5, -0.5)
    rc.update_fast(0.002, sp, 0.5, (0.1, -0.2, 0.3))
    # roll: e = 0.9; K P e = 2 * 0.1 * 0.9 = 0.18; no D on the first tick; FF 0.05 * 1.0
    # pitch (K 1): e = 0.7 -> 0.1 * 0.7 = 0.07; yaw: e = -0.8 -> -0.08
    assert rc.torque_sp == pytest.approx((0.23, 0.07, -0.08), abs=1e-12)
    # integrator: f = 1 - (e / 400 deg/s)^2; roll 0.9 / 6.98132 = 0.128916 -> f = 0.983381
    # int_roll = f * (K I = 1.0) * 0.9 * 0.002 = 0.00177009; pitch: 0.2 * 0.7 * 0.002 = 0.00028
    # times f 0.989946 = 0.00027718 (limit 0.001 not reached yet)
    rc.update_fast(0.002, sp, 0.5, (0.2, 0.0, 0.3))
    # roll: e = 0.8: 0.16 + 0.00177009 - K D (0.2 - 0.1) / 0.002 = 0.002 * 50 = 0.1 ; + FF 0.05
    # pitch: e = 0.5: 0.05 + 0.00027718; yaw: -0.08 + 0
    assert rc.torque_sp == pytest.approx((0.11177009, 0.05027718, -0.08), abs=1e-8)
    for _ in range(10):  # pitch integrator: clamped at MC_PR_INT_LIM
        rc.update_fast(0.002, sp, 0.5, (0.2, 0.0, 0.3))
    assert rc.torque_sp[1] == pytest.approx(0.05 + 0.001, abs=1e-12)


def test_integrator_frozen_while_landed_and_against_an_unachieved_torque(paper_quad):
    rc = RateController(paper_quad)
    for _ in range(50):
        rc.update_fast(0.002, (1.0, 0.0, 0.0), 0.3, (0.0, 0.0, 0.0), landed=True)
    assert rc.torque_sp[0] == pytest.approx(0.15)  # P only: nothing integrated on the ground
    # a roll demand the motors cannot give (thrust 0.05: roll cut to fit, thrust not raised):
    # the positive roll error then no longer grows the roll integrator
    rc.update_fast(0.002, (5.0, 0.0, 0.0), 0.05, (0.0, 0.0, 0.0))
    assert rc.saturated and rc.allocator.unallocated[0] > 0.0
    rc.update_fast(0.002, (5.0, 0.0, 0.0), 0.05, (0.0, 0.0, 0.0))  # integrates no further
    before = rc.torque_sp[0] - 0.15 * 5.0
    assert before > 0.0  # what the first unsaturated tick integrated
    rc.update_fast(0.002, (5.0, 0.0, 0.0), 0.05, (0.0, 0.0, 0.0))
    assert rc.torque_sp[0] - 0.15 * 5.0 == pytest.approx(before, abs=1e-15)


def test_allocation_exact_when_it_fits(paper_quad):
    alloc = Allocator(paper_quad)
    t = alloc.allocate(0.3, 0.05, -0.02, 0.01)
    _, scale = normalized_mix(paper_quad)
    wrench = paper_quad.mixer @ (np.array(t) * paper_quad.omega_max_rad_s**2)
    assert np.allclose(wrench * scale, (0.3, 0.05, -0.02, 0.01), atol=1e-12)
    assert not alloc.saturated and alloc.unallocated == pytest.approx((0, 0, 0), abs=1e-12)


def test_allocation_yaw_headroom_then_thrust_reduced_as_px4(paper_quad):
    """MC_AIRMODE 0, mixYaw: thrust 0.9 + yaw 0.3 puts motors 1, 3 at 1.2. Yaw is reduced to
    fit the range widened by 15 % (1.15: yaw 0.25), then thrust takes the rest (0.15): thrust
    0.75, yaw 0.25. simbridge's allocator before issue 11 kept thrust 0.9 and cut yaw to 0.1."""
    alloc = Allocator(paper_quad)
    t = alloc.allocate(0.9, 0.0, 0.0, 0.3)
    assert t == pytest.approx([1.0, 0.5, 1.0, 0.5], abs=1e-12)
    assert sum(t) / 4 == pytest.approx(0.75) and (t[0] - t[1]) / 2 == pytest.approx(0.25)
    assert alloc.saturated and alloc.unallocated == pytest.approx((0.0, 0.0, 0.05), abs=1e-12)


def test_allocation_roll_pitch_first_thrust_never_raised_unless_airmode(paper_quad):
    """Thrust 0.1 with roll 0.3 puts motor 2 at -0.2. Airmode 0 never raises thrust: roll is
    cut to 0.1. MC_AIRMODE 1 raises thrust to 0.3 and keeps the roll; yaw then comes last
    (mixYaw) in both; MC_AIRMODE 2 mixes yaw with the rest and reduces it last."""
    alloc = Allocator(paper_quad)
    assert alloc.allocate(0.1, 0.3, 0.0, 0.0) == pytest.approx([0.1, 0.0, 0.1, 0.2], abs=1e-12)
    alloc.set_airmode(1)
    assert alloc.allocate(0.1, 0.3, 0.0, 0.0) == pytest.approx([0.3, 0.0, 0.3, 0.6], abs=1e-12)
    # roll kept, yaw cut: 0.1 + roll 0.3 + yaw 0.2 at airmode 1: thrust raised, then yaw fit
    t = alloc.allocate(0.1, 0.3, 0.0, 0.2)
    assert (t[3] - t[1]) / 2 == pytest.approx(0.3, abs=1e-12) and min(t) >= 0.0
    alloc.set_airmode(2)
    t = alloc.allocate(0.1, 0.0, 0.0, 0.3)  # yaw as airmode: thrust raised to keep the yaw
    assert (t[0] - t[1]) / 2 == pytest.approx(0.3, abs=1e-12) and sum(t) / 4 > 0.1
    with pytest.raises(ValueError, match="MC_AIRMODE must be one of"):
        alloc.set_airmode(3)


def test_rate_loop_holds_rates_with_pxs_defaults_on_the_iris():
    p = load_vehicle("iris_x")
    plant = Plant(p, 1e-3)
    x = plant.hover_state((0, 0, -10.0))
    rc = RateController(p)
    assert rc.gains == RateGains.from_params({})  # no airframe overrides: PX4's defaults
    sp = (0.5, -0.3, 0.2)
    for k in range(3000):
        if k % 2 == 0:
            cmd = rc.update(2e-3, sp, p.hover_thrust_normalized, x)
        x = plant.step(x, cmd)
    assert np.allclose(x[10:13], sp, atol=0.02)


def test_params_round_trip_over_the_core_and_change_the_loop_at_run_time():
    core = make_core("paper_quad")
    cl = Client(core)
    out = cl.send(M.MAVLink_param_request_list_message(1, 1))
    pv = {m.param_id: m for m in of_type(out, "PARAM_VALUE")}
    for name in PARAM_NAMES + ("MC_AIRMODE",):
        assert name in pv, name
    assert pv["MC_ROLLRATE_P"].param_value == pytest.approx(0.15)
    assert pv["MC_ROLLRATE_D"].param_value == 0.0  # paper_quad's airframe default
    assert make_core("iris_x").params["MC_ROLLRATE_D"] == pytest.approx(0.003)
    assert pv["MC_AIRMODE"].param_type == M.MAV_PARAM_TYPE_INT32
    # set: echoed, and the rate loop uses it from its next tick (parameter_update)
    out = cl.set_param("MC_ROLLRATE_P", 0.1)
    assert of_type(out, "PARAM_VALUE")[0].param_value == pytest.approx(0.1)
    out = cl.send(M.MAVLink_param_request_read_message(1, 1, b"MC_ROLLRATE_P", -1))
    assert of_type(out, "PARAM_VALUE")[0].param_value == pytest.approx(0.1)
    cl.set_param("MC_ROLLRATE_K", 2.0)
    cl.set_param("MC_AIRMODE", 1, M.MAV_PARAM_TYPE_INT32)
    core.advance(2)
    rate = core.control.cascade.rate
    assert rate.gains.p[0] == pytest.approx(0.2) and rate.allocator.airmode == 1
    # out of PX4's range: stored, as PX4's param_set (issue 13); the read-only loop rate refused
    out = cl.set_param("MC_ROLLRATE_P", 0.9)
    assert core.params["MC_ROLLRATE_P"] == pytest.approx(0.9)
    assert of_type(out, "PARAM_VALUE")[0].param_value == pytest.approx(0.9)
    cl.set_param("IMU_GYRO_RATEMAX", 1000, M.MAV_PARAM_TYPE_INT32)
    assert core.params["IMU_GYRO_RATEMAX"] == 500


def test_airframe_params_of_a_vehicle_config_are_checked(tmp_path):
    from simbridge.model.config import Reader

    base = {
        "name": "x",
        "mass_kg": 1.0,
        "inertia_kg_m2": [0.01, 0.01, 0.02],
        "arm_length_m": 0.2,
        "motor": {"k_f_N_s2": 1e-5, "k_m_N_m_s2": 1e-7, "omega_max_rad_s": 1000.0},
        "rotors": [
            {"position_frd_m": [0.2, 0, 0], "spin": -1},
            {"position_frd_m": [0, 0.2, 0], "spin": 1},
            {"position_frd_m": [-0.2, 0, 0], "spin": -1},
            {"position_frd_m": [0, -0.2, 0], "spin": 1},
        ],
    }
    p = parse_vehicle(Reader(dict(base, airframe_params={"MC_YAWRATE_P": 0.3}), "v.yaml"))
    assert p.airframe_params == (("MC_YAWRATE_P", 0.3),)
    with pytest.raises(ConfigError, match=r"^v\.yaml: airframe_params\.MC_FOO: not a rate-loop"):
        parse_vehicle(Reader(dict(base, airframe_params={"MC_FOO": 1}), "v.yaml"))
    with pytest.raises(ConfigError, match=r"airframe_params\.MC_AIRMODE: must be 0, 1 or 2"):
        parse_vehicle(Reader(dict(base, airframe_params={"MC_AIRMODE": 5}), "v.yaml"))


def test_client_rate_model_from_read_params_and_pxs_defaults_without(paper_quad):
    """The tracking MPC's model comes from the parameters (PX4's defaults for any missing)."""
    mpc = make_controller("tracking", paper_quad, "rates")
    assert mpc.rate_model.missing == PARAM_NAMES  # nothing read yet: PX4's defaults
    assert mpc.rate_model.gains == RateGains.from_params({}) and mpc.rate_model.ticks == 4
    params = {"MC_ROLLRATE_P": 0.1, "MC_ROLLRATE_D": 0.0, "IMU_GYRO_RATEMAX": 500.0}
    mpc.set_rate_params(params)
    m = mpc.rate_model
    assert m.gains.p[0] == 0.1 and m.gains.d[0] == 0.0 and m.ticks == 5 and m.h_s == 0.002
    assert "MC_ROLLRATE_P" not in m.missing and "MC_PITCHRATE_P" in m.missing


def test_client_period_map_matches_the_vehicle_rate_loop(paper_quad):
    """One 10 ms period of the model equals the vehicle's own loop (5 ticks at 500 Hz, the
    first at the period's start) on the truth plant, for a rate step, to the plant's
    second-order terms (gyroscopic coupling and the integrator aside: yaw 0, I = 0)."""
    params = dict(PX4_DEFAULTS, IMU_GYRO_RATEMAX=500.0)
    params.update(MC_ROLLRATE_I=0.0, MC_PITCHRATE_I=0.0, MC_YAWRATE_I=0.0)
    params.update(MC_ROLLRATE_D=0.0, MC_PITCHRATE_D=0.0)  # paper_quad's airframe values
    model = RateLoopModel.from_params(paper_quad, params, 0.01)
    rc = RateController(paper_quad, gains=RateGains.from_params(params))
    plant = Plant(paper_quad, 1e-3)
    x = plant.hover_state((0, 0, -10.0))
    u = np.array([0.8, -0.5, 0.0])
    w0 = x[10:13].copy()
    for k in range(10):
        if k % 2 == 0:
            cmd = rc.update(2e-3, u, paper_quad.hover_thrust_normalized, x)
        x = plant.step(x, cmd)
    predicted = model.advance(w0, u, np.zeros(3))
    assert predicted[:2] == pytest.approx(x[10:12], rel=2e-3)
    # the continuous first-order model of before misses the 500 Hz hold by far more
    cont = u * model.ku / model.kw * (1.0 - np.exp(-model.kw * 0.01))
    assert abs(cont[0] - x[10]) > 10 * abs(predicted[0] - x[10])


def test_in_memory_flight_models_the_loop_from_the_params_it_read(hover_mission):
    """Client and vehicle joined in memory: the MPC's rate-loop model is the vehicle's
    parameters as read over the PARAM protocol (paper_quad's airframe D = 0, 500 Hz). The
    client reads them before it arms: the 3 s hover (conftest.py; was the 51 s step) flies
    the same model."""
    from offboard.flight.sequence import FlightSequence
    from offboard.missions import load_mission
    from tests.memjoin import join, vehicle_endpoint

    v = load_vehicle("paper_quad")
    v = v.with_changes(airframe_params=v.airframe_params + (("MC_YAWRATE_P", 0.3),))
    mpc = make_controller("tracking", v, "rates")
    seq = FlightSequence(load_mission(hover_mission), mpc, v, lockstep=True, seed=0)
    flight, code = join(seq, vehicle_endpoint(v, seed=0, disturbance="none"))
    assert code == 0 and flight.report["completed"]
    m = mpc.rate_model
    assert m.missing == () and m.ticks == 5 and m.h_s == pytest.approx(0.002)
    want = RateGains.from_params(dict(v.airframe_params))  # float32 over MAVLink
    for got, exp in zip(dataclasses.astuple(m.gains), dataclasses.astuple(want)):
        assert got == pytest.approx(exp, rel=1e-7)
    assert m.gains.p[2] == pytest.approx(0.3) and m.gains.d[:2] == (0.0, 0.0)
    assert mpc.describe()["rate_loop"] == {"loop_hz": 500.0, "params_missing": []}


def test_client_knows_when_the_vehicle_allocator_must_change_the_demand(paper_quad):
    """The take-off's first setpoints (thrust 0.84, a pitch-rate demand of -12 rad/s: -1.8 of
    normalized torque at P 0.15) saturate PX4's allocator, which then gives up thrust; the
    observer must not learn a thrust-gain error from that interval. A hover command fits."""
    m = RateLoopModel.from_params(paper_quad, {"MC_PITCHRATE_D": 0.0}, 0.01)
    assert m.saturates(0.84, np.array([0.0, -12.0, 0.0]), np.zeros(3))
    assert not m.saturates(0.14, np.array([0.1, -0.2, 0.05]), np.zeros(3))
    mpc = make_controller("tracking", paper_quad, "rates")
    x0 = np.zeros(13)
    x0[6] = 1.0
    x0[2] = -1.0
    mpc._x_seen_prev = x0.copy()
    mpc._cmds.append(np.array([0.84, 0.0, -12.0, 0.0]))
    x1 = x0.copy()
    x1[5] = -0.05  # it climbed less than 0.84 of thrust would make it: the allocator cut it
    mpc._observe(x1)
    assert mpc.thrust_gain == 1.0 and not mpc.d_force.any() and not mpc.d_torque.any()
