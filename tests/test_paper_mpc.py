"""The paper's controller: model, poles, bounds, constraints, fallback."""

import numpy as np
import pytest

from offboard.controllers import make_controller
from offboard.controllers.config import parse_paper
from offboard.controllers.paper import PaperMPC
from offboard.flight.plan import MinJerk
from offboard.model import hover_model, paper_to_wrench, zoh
from simbridge.model import quat
from simbridge.model.config import Reader
from simbridge.physics import State, derivative

PAPER_POLES = [0, 0, 0, -0.1538, -0.1538, -0.2308, 0, 0, 0, -13.3333, -13.3333, -11.5385]


def test_continuous_poles_match_paper(paper_quad):
    m = hover_model(paper_quad, 0.25)
    poles = np.sort(np.linalg.eigvals(m.A).real)
    assert np.allclose(poles, np.sort(PAPER_POLES), atol=5e-5)
    assert np.allclose(np.linalg.eigvals(m.A).imag, 0.0)


def _truth_reduced(p, z, u):
    """Truth derivative in the linear model's coordinates (pos, vel, q_vec, rates)."""
    qv = z[6:9]
    q = np.array([np.sqrt(1.0 - qv @ qv), *qv])
    w2 = np.linalg.solve(p.mixer, paper_to_wrench(p, u))
    x = State.make(z[0:3], z[3:6], q, z[9:12], np.sqrt(w2))
    d = derivative(p, x, np.sqrt(w2))
    # q_vec' from the full quaternion derivative
    return np.concatenate([d[0:3], d[3:6], d[7:10], d[10:13]])


def test_linear_model_matches_finite_difference_jacobians(paper_quad):
    p = paper_quad
    m = hover_model(p, 0.25)
    z0 = np.zeros(12)
    z0[2] = -1.0  # hover at 1 m
    u0 = m.u_trim
    f0 = _truth_reduced(p, z0, u0)
    assert np.allclose(f0, 0.0, atol=1e-12), "trim is an equilibrium of the truth model"
    h = 1e-6
    A = np.column_stack(
        [
            (_truth_reduced(p, z0 + h * e, u0) - _truth_reduced(p, z0 - h * e, u0)) / (2 * h)
            for e in np.eye(12)
        ]
    )
    B = np.column_stack(
        [
            (_truth_reduced(p, z0, u0 + h * e) - _truth_reduced(p, z0, u0 - h * e)) / (2 * h)
            for e in np.eye(4)
        ]
    )
    assert np.allclose(A, m.A, atol=1e-5)
    assert np.allclose(B, m.B, atol=1e-5)


def test_zoh_discretization_is_exact(paper_quad):
    m = hover_model(paper_quad, 0.25)
    # integrate x' = A x + B u with fine RK4 from x0 under constant u and compare
    rng = np.random.default_rng(1)
    x0, u = rng.normal(size=12) * 0.1, rng.normal(size=4) * 0.1
    x, n = x0.copy(), 2500
    dt = 0.25 / n
    f = lambda x: m.A @ x + m.B @ u  # noqa: E731
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)  # noqa: E702
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert np.allclose(m.Ad @ x0 + m.Bd @ u, x, atol=1e-10)
    Ad, Bd = zoh(m.A, m.B, 0.25)
    assert np.allclose(Ad, m.Ad)


def test_input_bounds_come_from_the_motor_limit(paper_quad):
    c = make_controller("paper", paper_quad)
    assert np.allclose(c.u_lb, [0.0, -11.268, -11.268, -0.54], atol=1e-9)
    assert np.allclose(c.u_ub, [45.072, 11.268, 11.268, 0.54], atol=1e-9)
    # and they move with the limit: 500 rad/s gives (500/600)^2 of each bound
    slow = paper_quad.with_changes(omega_max_rad_s=500.0)
    c2 = make_controller("paper", slow)
    assert np.allclose(c2.u_ub, np.array([45.072, 11.268, 11.268, 0.54]) * (500 / 600) ** 2)


def test_horizons_from_config(paper_quad):
    c = make_controller("paper", paper_quad)
    assert (c.N, c.Nc, c.period_s) == (20, 2, 0.25)
    assert c._Gam.shape == (20 * 12, 2 * 4)
    # blocked moves: the second input acts on every step after the first
    assert np.allclose(c._Gam[:12, 4:], 0.0)
    assert not np.allclose(c._Gam[-12:, 4:], 0.0)


def _hover_x(p, pos=(0.0, 0.0, -1.0)):
    x = State.make(pos_ned_m=pos)
    return x[:13]


def test_constraints_hold_on_an_aggressive_request(paper_quad):
    """A 1 km jump saturates the box: every command stays inside (22)-(24)."""
    c = make_controller("paper", paper_quad)
    ref = MinJerk(np.array([0.0, 0, -1]), np.array([300.0, -300.0, -1000.0]), 0.1, 0.0)
    x = _hover_x(paper_quad)
    active = 0
    for k in range(20):
        cmd = c.update(k * 0.25, x, ref)
        assert cmd.status == "ok"
        assert np.all(cmd.u >= c.u_lb - 1e-6) and np.all(cmd.u <= c.u_ub + 1e-6)
        active += int(
            np.any(np.isclose(cmd.u, c.u_lb, atol=1e-4) | np.isclose(cmd.u, c.u_ub, atol=1e-4))
        )
        assert np.all(np.isfinite(cmd.omega_cmd_rad_s))
        assert np.all((cmd.omega_cmd_rad_s >= 0) & (cmd.omega_cmd_rad_s <= 600.0))
    assert active > 0, "the request must push the QP onto its bounds"


def test_solver_failure_falls_back_explicitly(paper_quad):
    cfg = Reader(
        {
            "name": "paper",
            "weights": {
                "position": [1] * 3,
                "velocity": [0.3] * 3,
                "attitude": [0, 0, 1],
                "rates": [0] * 3,
                "input": [0.1, 0.3, 0.3, 1],
            },
            "osqp": {"max_iter": 1},
        },
        "test.yaml",
    )
    c = PaperMPC(paper_quad, parse_paper(cfg))
    target = np.array([3.0, 0.0, -1.0])
    cmd = c.update(0.0, _hover_x(paper_quad), MinJerk(target, target, 1.0, 0.0))
    assert cmd.status.startswith("osqp:")
    assert c.fallbacks == 1
    # no plan yet -> trim: hover thrust, no torque
    assert np.allclose(cmd.u, [paper_quad.weight_N, 0, 0, 0])


def test_non_finite_state_never_reaches_the_motors(paper_quad):
    c = make_controller("paper", paper_quad)
    ref = MinJerk(np.array([0.0, 0, -1]), np.array([0.0, 0, -1]), 1.0, 0.0)
    good = c.update(0.0, _hover_x(paper_quad), ref)
    assert good.status == "ok"
    x = _hover_x(paper_quad)
    x[0] = np.nan
    bad = c.update(0.25, x, ref)
    assert bad.status != "ok"
    assert np.all(np.isfinite(bad.omega_cmd_rad_s))


def test_attitude_error_state_sign(paper_quad):
    """eta = -vec(q_ref (x) conj(q)) equals q_vec at q_ref = 1 (the model's state)."""
    c = make_controller("paper", paper_quad)
    q = quat.from_euler(0.1, -0.05, 0.2)
    x = State.make(quat_wxyz=q)[:13]
    z = c.error_state(x, quat.IDENTITY)
    assert np.allclose(z[6:9], q[1:4])


@pytest.mark.parametrize("axis", [0, 1])
def test_lateral_step_moves_the_right_way(paper_quad, axis):
    c = make_controller("paper", paper_quad)
    target = np.array([0.0, 0.0, -1.0])
    target[axis] = 1.0
    cmd = c.update(0.0, _hover_x(paper_quad), MinJerk(target, target, 1.0, 0.0))
    # +x needs nose down (negative pitch torque, u3 < 0); +y needs right roll (u2 > 0)
    if axis == 0:
        assert cmd.u[2] < 0
    else:
        assert cmd.u[1] > 0
