"""The reference's one-period residual (offboard/controllers/tracking/refresidual.py) and what
it buys on circle_fast (issue 15: ``tracking`` <= 0.7 mm, motors, no disturbance)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from offboard.controllers import make_controller
from offboard.controllers.config import load_controller_config
from offboard.controllers.tracking.ratemodel import RateLoopModel
from offboard.controllers.tracking.refresidual import ReferenceResidual
from offboard.flatness import flat_reference
from offboard.flight.inprocess import fly_inprocess, make_disturbance
from offboard.missions import load_mission
from simbridge.model import quat
from simbridge.model.config import ConfigError
from simbridge.model.rate_control import PX4_DEFAULTS
from simbridge.physics import Plant

ROOT = Path(__file__).resolve().parents[1]
DT = 0.01


def _circle_ref(vehicle, t0: float = 4.0, n: int = 30):
    ts = t0 + DT * np.arange(n)
    fr, _ = flat_reference(load_mission("circle_fast"), ts, vehicle, None)
    ff_w2 = np.einsum(
        "ij,nj->ni", np.linalg.inv(vehicle.mixer), np.column_stack([fr.thrust_N, fr.torque_Nm])
    )
    return fr, ff_w2


def test_the_motors_residual_is_the_plant_flown_from_the_reference(paper_quad):
    """Each row is what the truth physics (1 ms RK4, the feedforward's rotor speeds held)
    makes of reference point k after one period, against point k + 1, in the MPC's error
    (the residual's own RK4 steps are 5 ms)."""
    fr, ff_w2 = _circle_ref(paper_quad)
    c = ReferenceResidual(paper_quad).motors(fr, ff_w2, DT).c
    plant = Plant(paper_quad, 1e-3)
    for k in (0, 7, 28):
        x = np.concatenate([fr.pos[k], fr.vel[k], fr.q[k], fr.omega[k], np.sqrt(ff_w2[k])])
        for _ in range(10):
            x = plant.step(x, np.sqrt(ff_w2[k]))
        dq = quat.canonical(quat.multiply(quat.conj(fr.q[k + 1]), x[6:10]))
        want = np.concatenate(
            [
                x[0:3] - fr.pos[k + 1],
                x[3:6] - fr.vel[k + 1],
                2.0 * dq[1:4],
                x[10:13] - fr.omega[k + 1],
            ]
        )
        np.testing.assert_allclose(c[k], want, rtol=0, atol=1e-7)  # RK4 at 5 ms vs 1 ms
    assert np.all(c[-1] == 0.0)
    # what it is about: the flatness torque has no rotor term, and the rotors' momentum
    # (J_r omega_r, omega_r ~ 470 rad/s for circle_fast's yaw torque) leaves the rates up to
    # ~0.04 rad/s off per period
    assert 1e-2 < np.abs(c[:-1, 9:12]).max() < 0.1


def test_the_rotor_momentum_term_is_the_gyroscopic_torque_of_the_speeds_flown(paper_quad):
    """Eq. (8)'s ``-w x (0, 0, J_r omega_r)`` (simbridge.physics: ``dp -= q hr / I_x``,
    ``dq += p hr / I_y``) for the momentum flown minus the feedforward's, over one period,
    on the residual's rows; the feedforward's own speeds, or no command yet, add none."""
    fr, ff_w2 = _circle_ref(paper_quad, n=12)
    rr = ReferenceResidual(paper_quad)
    res = rr.motors(fr, ff_w2, DT)
    j, N = 3, 5
    flown = ff_w2[j - 1] * np.array([1.3, 0.8, 0.9, 1.1])
    got = np.zeros((N, 12))
    rr.add_terms(res, got, j, flown)
    Jr, spins = paper_quad.rotor_inertia_kg_m2, np.asarray(paper_quad.spins)
    dh = Jr * float(spins @ (np.sqrt(flown) - np.sqrt(ff_w2[j - 1])))
    inertia = np.asarray(paper_quad.inertia_kg_m2)
    w = fr.omega[j : j + N]
    want = res.c[j : j + N].copy()
    want[:, 9] += -DT * w[:, 1] * dh / inertia[0]
    want[:, 10] += DT * w[:, 0] * dh / inertia[1]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    assert abs(got - res.c[j : j + N]).max() > 1e-4
    for last in (ff_w2[j - 1], None):
        only = np.zeros((N, 12))
        rr.add_terms(res, only, j, last)
        np.testing.assert_allclose(only, res.c[j : j + N], rtol=0, atol=1e-15)


def test_the_inputs_take_up_what_they_can_reach_of_the_residual(paper_quad):
    """``absorb``: the feedforward moves so that the rates and the velocity along the thrust
    axis have no residual left; the rest of the row is what the QP's input map says."""
    fr, ff_w2 = _circle_ref(paper_quad)
    c = make_controller("tracking", paper_quad, "motors")
    _, Bd = c._linearize(fr)
    rr = ReferenceResidual(paper_quad)
    res = rr.motors(fr, ff_w2, DT)
    ff2, res2 = rr.absorb(res, ff_w2, Bd, c.u_scale, fr.R[:, :, 2])
    assert np.abs(res2.c[:, 9:12]).max() < 1e-15
    along = np.einsum("ni,ni->n", fr.R[:, :, 2], res2.c[:, 3:6])
    assert np.abs(along).max() < 1e-15
    du = (ff2 - ff_w2) / c.u_scale
    np.testing.assert_allclose(res2.c, res.c + np.einsum("nij,nj->ni", Bd, du), atol=1e-15)
    # the rotors' gyroscopic torque it stands for: ~1 % of the motors' range
    assert 1e-3 < np.abs(du).max() < 0.05
    assert res2.momentum is res.momentum


def test_a_hover_reference_has_no_residual(paper_quad):
    fr, ff_w2 = _circle_ref(paper_quad)
    n = len(fr.t)
    hover = fr.__class__(
        t=fr.t,
        pos=np.tile([0.0, 0.0, -2.0], (n, 1)),
        vel=np.zeros((n, 3)),
        acc=np.zeros((n, 3)),
        R=np.tile(np.eye(3), (n, 1, 1)),
        q=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
        omega=np.zeros((n, 3)),
        alpha=np.zeros((n, 3)),
        thrust_N=np.full(n, paper_quad.weight_N),
        torque_Nm=np.zeros((n, 3)),
    )
    w2 = np.linalg.inv(paper_quad.mixer) @ np.array([paper_quad.weight_N, 0.0, 0.0, 0.0])
    c = ReferenceResidual(paper_quad).motors(hover, np.tile(w2, (n, 1)), DT).c
    assert np.abs(c).max() < 1e-14


def test_the_rates_residual_follows_the_modelled_rate_loop(paper_quad):
    """A roll-rate setpoint from rest at hover thrust: one axis, no gyroscopic term, so the
    rate after one period is the linear rate-loop model's (``RateLoopModel.advance``)."""
    params = dict(PX4_DEFAULTS) | dict(paper_quad.airframe_params)  # D = 0: see the vehicle
    model = RateLoopModel.from_params(paper_quad, params | {"IMU_GYRO_RATEMAX": 400.0}, DT)
    fr, _ = _circle_ref(paper_quad, n=3)
    n = len(fr.t)
    rest = fr.__class__(
        t=fr.t,
        pos=np.zeros((n, 3)),
        vel=np.zeros((n, 3)),
        acc=np.zeros((n, 3)),
        R=np.tile(np.eye(3), (n, 1, 1)),
        q=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
        omega=np.zeros((n, 3)),
        alpha=np.zeros((n, 3)),
        thrust_N=np.full(n, paper_quad.weight_N),
        torque_Nm=np.zeros((n, 3)),
    )
    T_max = paper_quad.max_thrust_N
    u = np.array([1.5, 0.0, 0.0])
    ff = np.tile([paper_quad.weight_N / T_max, *u], (n, 1))
    c = ReferenceResidual(paper_quad).rates(rest, ff, DT, model, T_max).c
    want = model.advance(np.zeros(3), u, np.zeros(3))
    np.testing.assert_allclose(c[0, 9:12], want, rtol=1e-8, atol=1e-12)
    assert 0.0 < c[0, 9] < 1.5 and 0.0 < c[0, 6] < 1.5 * DT  # towards the setpoint, rolled


def test_circle_fast_meets_the_issue_15_target(paper_quad):
    """Motors, in-process, no disturbance, seed 0: 0.74 mm without the residual (the
    feedforward without the rotors' gyroscopic torque), 0.015 mm with it; the target is
    0.7 mm."""
    assert load_controller_config("tracking").reference_residual == "motors"
    flight = fly_inprocess(
        load_mission("circle_fast"),
        make_controller("tracking", paper_quad, "motors"),
        paper_quad,
        make_disturbance("none", paper_quad, 0),
        seed=0,
    )
    assert flight.report["completed"]
    assert flight.report["rmse_m"]["norm"] < 0.05e-3


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        (
            "reference_residual: motors",
            "reference_residual: rates",
            r"reference_residual: must be one of none, motors, all, got 'rates'",
        ),
        ("type: tracking", "type: euler", r"reference_residual: needs type: tracking"),
    ],
)
def test_a_bad_reference_residual_names_the_key(tmp_path, old, new, message):
    text = (ROOT / "configs/controllers/tracking.yaml").read_text()
    assert old in text
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace(old, new))
    with pytest.raises(ConfigError, match=rf"^bad\.yaml: {message}"):
        load_controller_config(str(bad))
