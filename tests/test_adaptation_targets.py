"""Issue 12's targets on plants that are not the model: the tracking MPC's offset-free steady
target (``tracking/target.py``). Without it a steady estimated force or torque left a steady
position error (the input and attitude it needs were penalized); with it the error goes."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from offboard.controllers import build_controller
from offboard.controllers.config import load_controller_config
from offboard.controllers.tracking.target import attitude_target, axial_force, shift_states
from offboard.flight.inprocess import fly_inprocess, make_disturbance
from offboard.missions import load_mission
from simbridge.model import quat
from simbridge.model.config import ConfigError
from simbridge.model.plant import load_plant
from simbridge.model.vehicle import load_vehicle

V = load_vehicle("paper_quad")
SHORT_HELIX = (
    "name: short_helix\ndescription: the helix's first 12 s\nduration_s: 12.0\nyaw_deg: 0\n"
    "trajectory:\n  type: harmonic\n  ramp_in_s: 4.0\n"
    "  x: {terms: [{amplitude_m: 2.0, frequency_hz: 0.05, phase_deg: 90}]}\n"
    "  y: {terms: [{amplitude_m: 2.0, frequency_hz: 0.05, phase_deg: 0}]}\n"
    "  z: {offset_m: -1.0, rate_m_s: -0.05}\n"
)


def _cfg(target: str, adapt: bool = False):
    cfg = load_controller_config("tracking")
    return dataclasses.replace(
        cfg,
        observer=dataclasses.replace(cfg.observer, steady_target=target),
        adaptation=dataclasses.replace(cfg.adaptation, enabled=adapt),
    )


def _fly(tmp_path: Path, plant_name: str, target: str, control: str = "motors") -> dict:
    m = tmp_path / "short_helix.yaml"
    m.write_text(SHORT_HELIX)
    plant = load_plant(plant_name).apply(V)
    c = build_controller(_cfg(target), V, control)
    fl = fly_inprocess(load_mission(str(m)), c, plant, make_disturbance("none", plant, 0), seed=0)
    assert fl.report["completed"]
    return fl.report["rmse_m"]


# -- the parts ---------------------------------------------------------------------------
def test_attitude_target_tilts_the_thrust_against_the_force_across_it():
    """At a tilted attitude, a force across the thrust axis: the target's attitude offset
    makes the error model's velocity row (T / m) R [e3]x d_theta cancel it."""
    R = quat.to_dcm(quat.from_euler(0.3, -0.2, 1.0))
    b3 = R[:, 2]
    f = np.array([0.4, -0.3, 0.2])
    f_perp = f - (f @ b3) * b3
    T = 7.0
    th = attitude_target(R[None], f_perp[None], np.array([T]), 0.5)[0]
    e3x = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(T * R @ e3x @ th + f_perp, 0.0, atol=1e-12)
    assert th[2] == 0.0
    assert axial_force(R[None], f)[0] == pytest.approx(f @ b3)


def test_attitude_target_is_bounded():
    th = attitude_target(np.eye(3)[None], np.array([[50.0, 0.0, 0.0]]), np.array([1.0]), 0.5)
    assert float(np.abs(th).max()) == pytest.approx(0.3)


def test_shifted_states_fly_the_same_trajectory():
    """The change of variables is exact: for any inputs the shifted recursion plus the
    target is the original recursion (only the cost's zero moves)."""
    rng = np.random.default_rng(1)
    N = 6
    Ad = np.eye(12) + 0.05 * rng.standard_normal((N, 12, 12))
    Bd = rng.standard_normal((N, 12, 4))
    c = rng.standard_normal((N, 12))
    x0 = rng.standard_normal(12)
    xt = rng.standard_normal((N + 1, 12))
    u = rng.standard_normal((N, 4))
    y0, c2 = shift_states(Ad, c, x0, xt)
    x, y = x0, y0
    for k in range(N):
        x = Ad[k] @ x + Bd[k] @ u[k] + c[k]
        y = Ad[k] @ y + Bd[k] @ u[k] + c2[k]
        np.testing.assert_allclose(y + xt[k + 1], x, atol=1e-10)


def test_steady_target_key_is_checked(tmp_path):
    src = tmp_path / "t.yaml"
    text = (Path(__file__).parents[1] / "configs/controllers/tracking.yaml").read_text()
    src.write_text(text.replace("steady_target: full", "steady_target: fuII"))
    with pytest.raises(ConfigError, match="observer.steady_target"):
        load_controller_config(str(src))


def test_shipped_config_has_the_steady_target():
    assert load_controller_config("tracking").observer.steady_target == "full"


# -- in flight ---------------------------------------------------------------------------
def test_mass_error_leaves_no_steady_height_error(tmp_path):
    """mass +20 %, inertia -20 % (the `mass_inertia` plant), the helix's first 12 s, motors:
    the vertical error was a steady 1.25 mm with the force estimate converged (the thrust it
    needed was penalized); with the target it is below 0.1 mm, and below a tenth of before."""
    before = _fly(tmp_path, "mass_inertia", "none")
    after = _fly(tmp_path, "mass_inertia", "full")
    assert before["z"] > 1.0e-3
    assert after["z"] < 0.1e-3
    assert after["norm"] < 0.25 * before["norm"]


def test_torque_bias_leaves_no_steady_error(tmp_path):
    """Centre of mass 10 mm / -8 mm off (a steady torque, `com_offset` plant), motors: the
    torque estimate in the feedforward takes the steady attitude error away (1.95 mm RMSE on
    the whole helix before)."""
    before = _fly(tmp_path, "com_offset", "none")
    after = _fly(tmp_path, "com_offset", "full")
    assert after["norm"] < 0.2e-3
    assert after["norm"] < 0.1 * before["norm"]
