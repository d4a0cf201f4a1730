"""The observer that invents no force (#15 item 1) and the online adaptation (#12 item 3):
no phantom force without disturbance, estimates that converge to the plant's drag and motor
lag, nothing that drifts in hover, bounded under wind."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from offboard.controllers import build_controller
from offboard.controllers.config import ObserverConfig, load_controller_config
from offboard.controllers.tracking.adapt import MotorLag, TorqueKF, drag_columns, drag_force_batch
from offboard.controllers.tracking.observer import DisturbanceObserver, mean_thrust_axis
from offboard.flight.inprocess import fly_inprocess, make_disturbance
from offboard.missions import load_mission
from simbridge.disturbances import Disturbance
from simbridge.model import quat
from simbridge.model.config import ConfigError
from simbridge.model.plant import load_plant
from simbridge.model.vehicle import load_vehicle
from simbridge.physics import Plant, State

V = load_vehicle("paper_quad")


def _cfg(adapt: bool, **kw):
    cfg = load_controller_config("tracking")
    return dataclasses.replace(
        cfg, adaptation=dataclasses.replace(cfg.adaptation, enabled=adapt, **kw)
    )


# the first rounds' fast estimator (drag in 0.3 s behind one velocity gate, the lag estimate
# on): what the estimators can find; the shipped settings are slower (section 5)
FAST = dict(
    drag_time_constant_s=0.3,
    drag_excitation_m_s=0.5,
    drag_gate="velocity",
    drag_use_min_N_s_m=0.0,
    motor_lag_max_s=0.1,
)


def _fly(mission, plant, adapt, control="motors", disturbance=None, adapt_kw=None, **kw):
    c = build_controller(_cfg(adapt, **(adapt_kw or {})), V, control)
    seen = []

    def hook(t, x, ref, cmd):
        if t > 1.0:
            seen.append(c.estimates())

    d = disturbance if disturbance is not None else make_disturbance("none", plant, 0)
    fl = fly_inprocess(load_mission(mission), c, plant, d, seed=0, on_step=hook, **kw)
    return fl.report, seen


# -- the observer on exact plant states ----------------------------------------------------
def test_observer_equation_error_is_zero_on_a_manoeuvre_without_disturbance():
    """The plant's own states, a fast tumble (rates from 8 rad/s, the axis turning up to
    0.08 rad per period) under changing motor commands, no disturbance: the force
    equation error the observer forms is below 0.5 mN every interval (the start-of-interval
    thrust axis and velocity give 50x more)."""
    dt = 0.01
    plant = Plant(V, 1e-3)
    obs = DisturbanceObserver(V, dt, ObserverConfig(thrust_gain_time_constant_s=0.0))
    x = State.make(
        pos_ned_m=(0, 0, -5), vel_ned_m_s=(2.0, -1.0, 0.5), rates_frd_rad_s=(8.0, -5.0, 1.0)
    )
    x[13:17] = V.hover_omega_rad_s
    max_rate = 0.0
    w2h = V.hover_omega_rad_s**2
    worst = worst_start = 0.0
    for k in range(150):
        t = k * dt
        w2 = w2h * (1.0 + 0.3 * np.array([np.sin(3 * t), -np.sin(3 * t), np.cos(2 * t), 0.0]))
        x0 = x.copy()
        for _ in range(10):
            x = plant.step(x, np.sqrt(w2))
        T = float(V.mixer[0] @ w2)
        a_meas = (x[3:6] - x0[3:6]) / dt
        b3, _ = mean_thrust_axis(x0[:13], x[:13], dt)
        v_avg = (x[0:3] - x0[0:3]) / dt
        model = -T * b3 - np.asarray(V.drag_translational_N_s_m) * v_avg
        model[2] += V.weight_N
        worst = max(worst, float(np.abs(V.mass_kg * a_meas - model).max()))
        start = -T * quat.to_dcm(x0[6:10])[:, 2] - np.asarray(V.drag_translational_N_s_m) * x0[3:6]
        start[2] += V.weight_N
        worst_start = max(worst_start, float(np.abs(V.mass_kg * a_meas - start).max()))
        obs.update(x0[:13], x[:13], T, np.zeros(3))
        max_rate = max(max_rate, float(np.abs(x[10:13]).max()))
    assert max_rate > 7.0  # it did manoeuvre
    assert worst < 5e-4
    assert worst_start > 50 * worst  # the start-of-interval axis and velocity
    assert float(np.abs(obs.d_force).max()) < 5e-4


@pytest.mark.parametrize(
    "mission, control",
    [(m, "motors") for m in ("helix", "lissajous", "circle_fast", "figure8", "loop", "step")]
    + [("circle_fast", "rates")],
)
def test_no_phantom_force_in_flight(mission, control):
    """Every mission without disturbance: the force estimate stays below 1 mN after the first
    second (circle_fast was 47 mN; measured 2026-12-15: 0.0001-0.56 mN in motors, the step's
    the largest). In rates the loop reaches 2.5 mN where PX4's allocator saturates at the top
    (docs/known-issues.md): not asserted there."""
    r, seen = _fly(mission, V, adapt=False, control=control)
    f = np.array([s["force_ned_N"] for s in seen])
    assert r["completed"] and len(f) > 100
    assert float(np.abs(f).max()) < 1e-3


# -- the adaptation's parts --------------------------------------------------------------
def test_motor_lag_input_map_matches_the_recursion():
    lag = MotorLag(0.03, 0.01)
    rng = np.random.default_rng(0)
    u = rng.uniform(0, 1, (8, 4))
    z = rng.uniform(0, 1, 4)
    L, ell = lag.input_map(8)
    avg = []
    zz, s = z.copy(), np.zeros(4)
    for k in range(8):
        a, _, zz, s = lag.interval(zz, s, u[k])
        avg.append(a)
    np.testing.assert_allclose(L @ u + np.outer(ell, z), np.array(avg), atol=1e-12)
    np.testing.assert_allclose(L.sum(axis=1) + ell, 1.0)


def test_drag_columns_agree_with_the_batch_form():
    R = quat.to_dcm(quat.from_euler(0.3, -0.2, 1.0))
    v = np.array([1.0, -2.0, 0.5])
    theta = np.array([0.1, -0.05, 0.2, 0.3])
    f, J = drag_force_batch(R[None], v[None], np.array([1.1]), theta)
    np.testing.assert_allclose(drag_columns(R, v, 1.1) @ theta, f[0], atol=1e-12)
    np.testing.assert_allclose(J[0] @ v, f[0], atol=1e-12)


def test_adaptation_config_errors_name_the_key(tmp_path):
    src = tmp_path / "t.yaml"
    text = (Path(__file__).parents[1] / "configs/controllers/tracking.yaml").read_text()
    src.write_text(text.replace("drag_max_N_s_m: 1.0", "drag_max_N_s_m: -1.0"))
    with pytest.raises(ConfigError, match="adaptation.drag_max_N_s_m"):
        load_controller_config(str(src))


# -- in flight -----------------------------------------------------------------------------
def test_drag_estimate_converges_on_a_drag_free_plant():
    """Plant without linear drag (the model has 0.1 N s/m in x, y), the fast estimator: the
    body-axis estimates reach the true correction -0.1 within 0.02 in one circle_fast, and
    the tracking error is less than half of the non-adaptive one."""
    plant = V.with_changes(drag_translational_N_s_m=(0.0, 0.0, 0.0))
    r_on, seen = _fly("circle_fast", plant, adapt=True, adapt_kw=FAST)
    dk = np.array(seen[-1]["drag_body_N_s_m"]) + seen[-1]["rotor_drag_N_s_m"] * np.array([1, 1, 0])
    assert r_on["completed"]
    assert abs(dk[0] + 0.1) < 0.02 and abs(dk[1] + 0.1) < 0.02
    assert r_on["rmse_m"]["norm"] < 2.5e-3  # non-adaptive: 5.9 mm


def test_motor_lag_estimate_converges():
    """A 30 ms motor lag (the model has none), the fast estimator with the lag estimate on:
    the estimate is within 3 ms of it by the end of circle_fast."""
    plant = V.with_changes(motor_time_constant_s=0.03)
    r, seen = _fly("circle_fast", plant, adapt=True, adapt_kw=FAST)
    assert r["completed"]
    assert abs(seen[-1]["motor_time_constant_s"] - 0.03) < 3e-3


class _Push(Disturbance):
    """A constant force in hover: nothing is excited, nothing but the force may move."""

    name = "push"

    def update(self, t_s, x):
        return (0.3, -0.2, 0.1), (0.0, 0.0, 0.0)


def test_no_drift_in_hover(tmp_path):
    """Hover (a steps mission without steps) under a steady push, adaptation on: the drag and
    lag estimates stay where they started (velocity and commands barely change)."""
    m = tmp_path / "hover.yaml"
    m.write_text(
        "name: hover\ndescription: hover\nduration_s: 15.0\nyaw_deg: 0\n"
        "trajectory:\n  type: steps\n  start_ned_m: [0.0, 0.0, -1.0]\n  steps: []\n"
    )
    c = build_controller(_cfg(True), V, "motors")
    fl = fly_inprocess(load_mission(str(m)), c, V, _Push(), seed=0)
    e = c.estimates()
    assert fl.report["completed"]
    assert float(np.abs(e["drag_body_N_s_m"]).max()) < 0.005
    assert abs(e["rotor_drag_N_s_m"]) < 0.005
    assert e["motor_time_constant_s"] < 2e-3
    np.testing.assert_allclose(e["force_ned_N"], [0.3, -0.2, 0.1], atol=0.01)


def test_bounded_under_wind():
    """Wind (a force, not a drag): the adaptation must not turn it into drag; the tracking
    error stays within 20 % of the non-adaptive one and the estimates within their bounds."""
    r_off, _ = _fly("circle_fast", V, adapt=False, disturbance=make_disturbance("wind", V, 0))
    r_on, seen = _fly("circle_fast", V, adapt=True, disturbance=make_disturbance("wind", V, 0))
    assert r_on["completed"]
    assert r_on["rmse_m"]["norm"] < 1.2 * r_off["rmse_m"]["norm"]
    dk = np.array([s["drag_body_N_s_m"] for s in seen])
    assert float(np.abs(dk).max()) < 0.1


# -- the fourth round's gates (docs/adaptation.md section 5) -----------------------------
def _observer(**kw) -> DisturbanceObserver:
    cfg = _cfg(True, **kw)
    return DisturbanceObserver(V, 0.01, cfg.observer, cfg.adaptation)


def _level(v) -> np.ndarray:
    x = State.make(pos_ned_m=(0.0, 0.0, -1.0), vel_ned_m_s=tuple(v))
    return x[:13]


def test_drag_gate_per_column_opens_only_the_excited_states():
    """``drag_gate: columns``: level flight whose velocity swings in x only opens dk_x and
    the rotor drag (their regressors change) and leaves dk_y, dk_z shut (their variances stay
    0); the single velocity gate (``velocity``) opens all four."""
    var = {}
    for mode in ("columns", "velocity"):
        obs = _observer(drag_gate=mode, drag_excitation_m_s=0.15)
        x0 = _level((0.0, 0.0, 0.0))
        for k in range(300):
            v = (1.0 * np.sin(2.0 * np.pi * 0.5 * (k + 1) * 0.01), 0.0, 0.0)
            x1 = _level(v)
            x1[0] = x0[0] + 0.01 * 0.5 * (x0[3] + v[0])
            obs.update(x0, x1, V.weight_N, np.zeros(3))
            x0 = x1
        var[mode] = np.diag(obs._kf_P)[4:8]
    assert var["columns"][0] > 0 and var["columns"][3] > 0
    assert var["columns"][1] == 0.0 and var["columns"][2] == 0.0
    assert np.all(var["velocity"] > 0)


def test_a_small_drag_estimate_is_held_as_a_force():
    """``drag_use_min_N_s_m``: an estimate below it is not used along the horizon, one at
    twice it fully, between in proportion; the part not used is returned as the force it
    makes now, so the total force the MPC sees is the filter's."""
    obs = _observer(drag_use_min_N_s_m=0.03)
    x0 = _level((1.0, -0.5, 0.2))
    x1 = x0.copy()
    x1[0:3] += 0.01 * x0[3:6]
    obs.update(x0, x1, V.weight_N, np.zeros(3))
    obs.drag = np.array([0.01, -0.045, 0.1, 0.0])
    used, rest = obs.drag_split()
    np.testing.assert_allclose(used, [0.0, -0.045 * 0.5, 0.1, 0.0], atol=1e-12)
    H = obs._drag_cols
    np.testing.assert_allclose(H @ used + rest, H @ obs.drag, atol=1e-12)
    assert float(np.linalg.norm(rest)) > 0.0
    obs0 = _observer(drag_use_min_N_s_m=0.0)
    assert obs0.drag_split()[1] is None  # the bound off: everything used, no rest


def test_without_the_lag_estimate_the_torque_is_the_plain_low_pass():
    """``motor_lag_max_s: 0``: the torque filter's lag state never moves from the model's
    time constant and its bias is the observer's first-order low-pass to the last bit of
    float noise, whatever the regressor does (the lag state took up the centre-of-mass
    torque, which grows with the thrust, on the loop: 1.61 -> 3.90 mm)."""
    kf = TorqueKF(0.01, 1.0, 0.3, 1.0, 0.02, 0.0)
    rng = np.random.default_rng(1)
    k = 0.01 / 1.01
    d = np.zeros(3)
    for _ in range(500):
        r, J = rng.normal(size=3), 10.0 * rng.normal(size=3)
        kf.update(r, J)
        d += k * (r - d)
    assert kf.tau == 0.02
    np.testing.assert_allclose(kf.torque, d, atol=1e-9)


def _hover_mission(tmp_path: Path, seconds: float = 6.0) -> str:
    m = tmp_path / "hover.yaml"
    m.write_text(
        f"name: hover\ndescription: hover\nduration_s: {seconds}\nyaw_deg: 0\n"
        "trajectory:\n  type: steps\n  start_ned_m: [0.0, 0.0, -1.0]\n  steps: []\n"
    )
    return str(m)


class _VerticalGusts(Disturbance):
    """A vertical force switching between +-0.2 N (3 % of the weight) every 0.5 s."""

    name = "vertical gusts"

    def update(self, t_s, x):
        return (0.0, 0.0, 0.2 if int(t_s / 0.5) % 2 else -0.2), (0.0, 0.0, 0.0)


def test_the_thrust_gain_does_not_take_up_vertical_gusts(tmp_path):
    """Hover under vertical gusts: with the shipped gate (0.2 x weight of thrust-vector
    change) the thrust gain stays within 1.5 % of 1 (measured 0.8 %: the gusts stay in the
    force estimate); with the gate at 0.05 x weight (the second round's lead, which lost on
    helix and lissajous under turbulence) it moves by more than 4 % (measured 6.3 %;
    ungated 12 %), so this test sees a gate that lets gusts in."""
    moved = {}
    for exc in (None, 0.05):
        cfg = _cfg(True)
        if exc is not None:
            cfg = dataclasses.replace(
                cfg, observer=dataclasses.replace(cfg.observer, thrust_gain_excitation=exc)
            )
        c = build_controller(cfg, V, "motors")
        gains: list[float] = []

        def hook(t, x, ref, cmd, c=c, gains=gains):
            if t > 1.0:
                gains.append(c.thrust_gain)

        m = load_mission(_hover_mission(tmp_path))
        fl = fly_inprocess(m, c, V, _VerticalGusts(), seed=0, on_step=hook)
        assert fl.report["completed"]
        moved[exc] = float(np.max(np.abs(np.array(gains) - 1.0)))
    assert moved[None] < 0.015
    assert moved[0.05] > 0.04


def test_loop_with_a_centre_of_mass_offset_is_not_worse_with_the_adaptation():
    """The loop on the `com_offset` plant, motors: the centre-of-mass torque grows with the
    thrust, and the lag estimate took it up (tau 57 ms for a plant without lag: 1.61 ->
    3.90 mm in the second round). With the shipped adaptation the lag stays at the model's
    and the flight is within 2 % of the one without adaptation."""
    plant = load_plant("com_offset").apply(V)
    r_off, _ = _fly("loop", plant, adapt=False)
    r_on, seen = _fly("loop", plant, adapt=True)
    assert r_on["completed"] and r_off["completed"]
    assert r_on["rmse_m"]["norm"] <= 1.02 * r_off["rmse_m"]["norm"]
    assert seen[-1]["motor_time_constant_s"] == V.motor_time_constant_s


def test_mass_error_thrust_gain_converges_with_the_adaptation():
    """circle_fast on the `mass_inertia` plant (mass +20 %), motors, shipped adaptation: the
    thrust gain reaches 1 / 1.2 within 1 % by the end and the drag estimates stay small (the
    faster drag of the first rounds absorbed the mass error: 5.28 -> 6.00 mm); RMSE within
    2 % of the adaptation off (measured 5.268 against 5.281 mm)."""
    plant = load_plant("mass_inertia").apply(V)
    r_off, _ = _fly("circle_fast", plant, adapt=False)
    r_on, seen = _fly("circle_fast", plant, adapt=True)
    assert r_on["completed"]
    assert abs(seen[-1]["thrust_gain"] - 1.0 / 1.2) < 0.01
    assert float(np.abs(seen[-1]["drag_body_N_s_m"]).max()) < 0.02
    assert r_on["rmse_m"]["norm"] <= 1.02 * r_off["rmse_m"]["norm"]
