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
from offboard.controllers.tracking.adapt import MotorLag, drag_columns, drag_force_batch
from offboard.controllers.tracking.observer import DisturbanceObserver, mean_thrust_axis
from offboard.flight.inprocess import fly_inprocess, make_disturbance
from offboard.missions import load_mission
from simbridge.disturbances import Disturbance
from simbridge.model import quat
from simbridge.model.config import ConfigError
from simbridge.model.vehicle import load_vehicle
from simbridge.physics import Plant, State

V = load_vehicle("paper_quad")


def _cfg(adapt: bool, **kw):
    cfg = load_controller_config("tracking")
    return dataclasses.replace(
        cfg, adaptation=dataclasses.replace(cfg.adaptation, enabled=adapt, **kw)
    )


def _fly(mission, plant, adapt, control="motors", disturbance=None, **kw):
    c = build_controller(_cfg(adapt), V, control)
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
    """Plant without linear drag (the model has 0.1 N s/m in x, y): the body-axis estimates
    reach the true correction -0.1 within 0.02 in one circle_fast, and the tracking error
    is less than half of the non-adaptive one."""
    plant = V.with_changes(drag_translational_N_s_m=(0.0, 0.0, 0.0))
    r_on, seen = _fly("circle_fast", plant, adapt=True)
    dk = np.array(seen[-1]["drag_body_N_s_m"]) + seen[-1]["rotor_drag_N_s_m"] * np.array([1, 1, 0])
    assert r_on["completed"]
    assert abs(dk[0] + 0.1) < 0.02 and abs(dk[1] + 0.1) < 0.02
    assert r_on["rmse_m"]["norm"] < 2.5e-3  # non-adaptive: 5.9 mm


def test_motor_lag_estimate_converges():
    """A 30 ms motor lag (the model has none): the estimate is within 3 ms of it by the end
    of circle_fast."""
    plant = V.with_changes(motor_time_constant_s=0.03)
    r, seen = _fly("circle_fast", plant, adapt=True)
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
