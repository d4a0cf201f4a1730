"""Truth physics (simbridge.physics, simbridge.model.vehicle) against numbers derived by hand.

References are the paper's equations (shared/paper/quaternion-mpc-quadrotor.md): the mixer
(3)-(6), the vector forms (2), (7), (8) and the component forms (9)-(18) with their typos
corrected (docs/paper-typos.md). Frames as everywhere in the project: world NED (z down,
ground at z = 0), body FRD, Hamilton quaternions (w, x, y, z) body -> world.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from simbridge.model.quat import from_euler, tilt_deg, to_dcm, to_euler
from simbridge.model.vehicle import VehicleParams, load_vehicle
from simbridge.physics import QUAT, RATES, ROTORS, VEL, Plant, State, derivative

DT_S = 1e-3
VEHICLES = ("paper_quad", "iris_x")
ZERO3 = np.zeros(3)

# The machine is shared; a fixed example budget keeps the file well under its time limit,
# and no deadline because wall-clock jitter from other processes is not a failure.
FAST = settings(max_examples=60, deadline=None)


@cache
def vehicle(name: str) -> VehicleParams:
    return load_vehicle(name)


def finite(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def vectors(n: int, lo: float, hi: float) -> st.SearchStrategy[np.ndarray]:
    return st.lists(finite(lo, hi), min_size=n, max_size=n).map(np.array)


@st.composite
def unit_quats(draw: st.DrawFn) -> np.ndarray:
    q = draw(vectors(4, -1.0, 1.0))
    n = float(np.linalg.norm(q))
    assume(n > 0.1)  # direction of a near-zero vector is dominated by rounding
    return q / n


@st.composite
def airborne_states(draw: st.DrawFn, vp: VehicleParams) -> np.ndarray:
    """A state well clear of the ground (the reference RK4 below has no ground contact)."""
    return State.make(
        pos_ned_m=(draw(finite(-50, 50)), draw(finite(-50, 50)), draw(finite(-100, -1))),
        vel_ned_m_s=draw(vectors(3, -10, 10)),
        quat_wxyz=draw(unit_quats()),
        rates_frd_rad_s=draw(vectors(3, -10, 10)),
        rotor_rad_s=draw(vectors(4, vp.omega_min_rad_s, vp.omega_max_rad_s)),
    )


def rk4_reference(
    vp: VehicleParams,
    x: np.ndarray,
    omega_cmd: np.ndarray,
    dt: float,
    f_ext: np.ndarray = ZERO3,
    tau_ext: np.ndarray = ZERO3,
) -> np.ndarray:
    """Classic RK4 on the vector-form ``derivative``, with the same post-step rules as Plant.

    Plant renormalizes q after the step; without motor lag the rotors *are* the clipped
    command (``derivative`` then ignores x[ROTORS] and returns W_dot = 0).
    """
    cmd = np.asarray(omega_cmd, dtype=float)

    def f(s: np.ndarray) -> np.ndarray:
        return derivative(vp, s, cmd, f_ext, tau_ext)

    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    n = x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    n[QUAT] /= np.linalg.norm(n[QUAT])
    lo, hi = vp.omega_min_rad_s, vp.omega_max_rad_s
    n[ROTORS] = np.clip(n[ROTORS] if vp.motor_time_constant_s > 0 else cmd, lo, hi)
    return n


def run(plant: Plant, x: np.ndarray, cmd, steps: int) -> list[np.ndarray]:
    out = []
    for _ in range(steps):
        x = plant.step(x, cmd)
        out.append(x)
    return out


def tumble_params(vp: VehicleParams) -> tuple[VehicleParams, np.ndarray]:
    """Torque-free gyrostat: rotors at unequal speeds (omega_r != 0) but zero body torque.

    Speeds are chosen with the real mixer for a yaw torque of 2 k_m W_h^2 (so the CW and
    CCW pairs differ by a factor ~1.7); with k_m = 0 and no rotational drag the same speeds
    give no torque.
    """
    wh2 = vp.hover_omega_rad_s**2
    W2 = np.linalg.solve(vp.mixer, [vp.weight_N, 0.0, 0.0, 2.0 * vp.k_m_N_m_s2 * wh2])
    assert np.all(W2 > 0)
    free = vp.with_changes(k_m_N_m_s2=0.0, drag_rotational_N_m_s=(0.0, 0.0, 0.0))
    return free, np.sqrt(W2)


# -- attitude kinematics -----------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "cmd"),
    [("paper_quad", (600.0, 200.0, 400.0, 50.0)), ("iris_x", (900.0, 500.0, 800.0, 300.0))],
)
def test_quaternion_stays_unit_while_tumbling(name: str, cmd: tuple[float, ...]) -> None:
    vp = vehicle(name)
    plant = Plant(vp, DT_S)
    # High enough that 5 s of full thrust in any direction cannot reach the ground.
    x = State.make(pos_ned_m=(0.0, 0.0, -1e5), rotor_rad_s=cmd)
    states = run(plant, x, cmd, 5000)
    norm_err = max(abs(float(np.linalg.norm(s[QUAT])) - 1.0) for s in states)
    assert norm_err < 1e-12
    # Not vacuous: the vehicle really went through large attitudes at large rates.
    assert max(tilt_deg(s[QUAT]) for s in states) > 90.0
    assert max(float(np.linalg.norm(s[RATES])) for s in states) > 1.0
    assert all(np.all(np.isfinite(s)) for s in states)


@pytest.mark.parametrize("name", VEHICLES)
def test_torque_free_tumble_conserves_world_angular_momentum(name: str) -> None:
    """With no torque, L_ned = R(q) (I w + (0, 0, J_r omega_r)) is constant (eq. 8).

    This checks the frame of q' = 1/2 q (x) (0, w) (eq. 2) against R(q) (eq. 1), and the
    gyroscopic sign: with -w x h flipped, dL/dt = 2 R (w x h) != 0 (|h| is 20-50% of |I w| here).
    """
    vp, W = tumble_params(vehicle(name))
    plant = Plant(vp, DT_S)
    inertia = np.array(vp.inertia_kg_m2)
    h_rotor = np.array([0.0, 0.0, vp.rotor_inertia_kg_m2 * float(vp.spins @ W)])

    def momentum(s: np.ndarray) -> np.ndarray:
        return to_dcm(s[QUAT]) @ (inertia * s[RATES] + h_rotor)

    def energy(s: np.ndarray) -> float:
        return 0.5 * float(s[RATES] @ (inertia * s[RATES]))

    x0 = State.make(pos_ned_m=(0, 0, -1e4), rates_frd_rad_s=(3.0, -2.0, 1.0), rotor_rad_s=W)
    states = run(plant, x0, W, 2000)
    L0 = momentum(x0)
    assert float(np.linalg.norm(h_rotor)) > 0.1 * float(np.linalg.norm(inertia * x0[RATES]))
    drift = max(float(np.linalg.norm(momentum(s) - L0)) for s in states)
    assert drift < 1e-9 * float(np.linalg.norm(L0))
    # w . (w x h) = 0: the rotor momentum does no work, so body kinetic energy is constant.
    assert abs(energy(states[-1]) - energy(x0)) < 1e-9 * energy(x0)
    # Body rates did change (otherwise conservation would be trivial).
    assert float(np.linalg.norm(states[-1][RATES] - x0[RATES])) > 0.1


# -- translational dynamics ----------------------------------------------------------------


@pytest.mark.parametrize("name", VEHICLES)
def test_hover_at_trim_holds(name: str) -> None:
    vp = vehicle(name)
    plant = Plant(vp, DT_S)
    x0 = plant.hover_state((0.0, 0.0, -1.0))
    cmd = [vp.hover_omega_rad_s] * 4
    # iris_x has motor lag: hover_state starts the rotors at hover speed, so W_dot = 0.
    assert np.all(x0[ROTORS] == vp.hover_omega_rad_s)
    states = run(plant, x0, cmd, 10_000)
    drift = max(float(np.linalg.norm(s[:3] - x0[:3])) for s in states)
    assert drift < 1e-3
    assert max(float(np.linalg.norm(s[RATES])) for s in states) < 1e-9
    assert max(tilt_deg(s[QUAT]) for s in states) < 1e-6


@pytest.mark.parametrize("name", VEHICLES)
def test_free_fall_accelerates_at_g(name: str) -> None:
    vp = vehicle(name).with_changes(drag_translational_N_s_m=(0.0, 0.0, 0.0))
    g = vp.gravity_m_s2
    plant = Plant(vp, DT_S)
    x0 = State.make(pos_ned_m=(0.0, 0.0, -100.0))
    states = run(plant, x0, [0.0] * 4, 1000)
    a_first = (states[0][5] - x0[5]) / DT_S
    assert a_first == pytest.approx(g, rel=1e-9)
    t = 1000 * DT_S
    assert states[-1][5] == pytest.approx(g * t, rel=1e-9)
    assert states[-1][2] == pytest.approx(-100.0 + 0.5 * g * t * t, rel=1e-9)
    assert np.all(states[-1][[0, 1, 3, 4]] == 0.0)


# -- rotational dynamics -------------------------------------------------------------------


def rate_after_step(alpha: float, c: float, dt: float) -> float:
    """Exact w(dt) for w' = alpha - c w, w(0) = 0 (torque step against linear drag).

    The naive w(dt)/dt = alpha is off by ~c dt / 2 (0.7% for paper_quad's roll), which
    would force a loose tolerance; the exact solution lets RK4's ~1e-12 error show.
    """
    return alpha * -math.expm1(-c * dt) / c


@pytest.mark.parametrize("name", VEHICLES)
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_torque_step_gives_mixer_torque_over_inertia(name: str, axis: int) -> None:
    vp = vehicle(name)
    wh2 = vp.hover_omega_rad_s**2
    # 30% of what one rotor pair at hover speed gives: reachable, every W^2 stays > 0.
    scale = (vp.arm_length_m * vp.k_f_N_s2 * wh2,) * 2 + (vp.k_m_N_m_s2 * wh2,)
    tau = np.zeros(3)
    tau[axis] = 0.3 * scale[axis]
    W2 = np.linalg.solve(vp.mixer, [vp.weight_N, *tau])
    assert np.all(W2 > 0)
    W = np.sqrt(W2)
    # Rotors already at the new speeds, so the torque acts from t = 0 even with motor lag.
    x0 = State.make(pos_ned_m=(0.0, 0.0, -10.0), rotor_rad_s=W)
    x1 = Plant(vp, DT_S).step(x0, W)
    inertia = vp.inertia_kg_m2[axis]
    expected = rate_after_step(tau[axis] / inertia, vp.drag_rotational_N_m_s[axis] / inertia, DT_S)
    assert x1[RATES][axis] == pytest.approx(expected, rel=1e-6)
    # Off-axis rates only through the gyroscopic term, second order in dt.
    off = np.delete(x1[RATES], axis)
    assert float(np.max(np.abs(off))) < 1e-3 * abs(x1[RATES][axis])


@pytest.mark.parametrize(
    ("axis", "delta"),
    [
        (0, (0.0, -1.0, 0.0, 1.0)),  # left rotor (4) faster: right side down, roll p > 0
        (1, (1.0, 0.0, -1.0, 0.0)),  # front rotor (1) faster: nose up, pitch q > 0
        (2, (1.0, -1.0, 1.0, -1.0)),  # CCW rotors faster: reaction CW from above, r > 0
    ],
)
def test_paper_quad_differential_speeds_match_eqs_4_to_6(
    axis: int, delta: tuple[float, ...]
) -> None:
    vp = vehicle("paper_quad")
    W = vp.hover_omega_rad_s + 20.0 * np.array(delta)
    W1, W2, W3, W4 = W
    kf, km, arm = vp.k_f_N_s2, vp.k_m_N_m_s2, vp.arm_length_m
    torque = (
        arm * kf * (W4**2 - W2**2),
        arm * kf * (W1**2 - W3**2),
        km * (W1**2 - W2**2 + W3**2 - W4**2),
    )
    assert torque[axis] > 0
    x0 = State.make(pos_ned_m=(0.0, 0.0, -10.0), rotor_rad_s=W)
    x1 = Plant(vp, DT_S).step(x0, W)
    inertia = vp.inertia_kg_m2[axis]
    expected = rate_after_step(
        torque[axis] / inertia, vp.drag_rotational_N_m_s[axis] / inertia, DT_S
    )
    assert x1[RATES][axis] > 0
    assert x1[RATES][axis] == pytest.approx(expected, rel=1e-6)


def test_gyroscopic_term_is_minus_w_cross_rotor_momentum() -> None:
    vp = vehicle("paper_quad")
    no_jr = vp.with_changes(rotor_inertia_kg_m2=0.0)
    W = np.array([200.0, 300.0, 250.0, 280.0])
    omega_r = -W[0] + W[1] - W[2] + W[3]  # the paper's definition, below eq. (8)
    assert omega_r == 130.0
    p, q, r = 2.0, -1.5, 0.7
    x = State.make(pos_ned_m=(0, 0, -10), rates_frd_rad_s=(p, q, r), rotor_rad_s=W)
    Ix, Iy, Iz = vp.inertia_kg_m2
    h = vp.rotor_inertia_kg_m2 * omega_r
    # -w x (0, 0, h) = -(q h - 0, 0 - p h, 0) = (-q h, p h, 0), then divided by I.
    expected = np.array([-q * h / Ix, p * h / Iy, 0.0])
    assert expected[0] > 0 and expected[1] > 0
    np.testing.assert_allclose(expected, -np.cross([p, q, r], [0, 0, h]) / [Ix, Iy, Iz])

    gyro = derivative(vp, x, W)[RATES] - derivative(no_jr, x, W)[RATES]
    np.testing.assert_allclose(gyro, expected, rtol=1e-9, atol=1e-12)

    # The fast path: the same difference over one step, to O(dt) as the rates move.
    fast = (Plant(vp, DT_S).step(x, W) - Plant(no_jr, DT_S).step(x, W))[RATES] / DT_S
    np.testing.assert_allclose(fast, expected, rtol=1e-2, atol=1e-2 * float(np.max(expected)))


# -- ground contact ------------------------------------------------------------------------


@pytest.mark.parametrize("name", VEHICLES)
def test_resting_on_ground_with_rotors_off_stays_put(name: str) -> None:
    plant = Plant(vehicle(name), DT_S)
    x0 = State.make(pos_ned_m=(1.0, 2.0, 0.0))
    for s in run(plant, x0, [0.0] * 4, 1000):
        assert s[2] == 0.0
        assert np.all(s[VEL] == 0.0)
        assert np.all(s[RATES] == 0.0)
    assert np.all(s[:2] == (1.0, 2.0))


@pytest.mark.parametrize("name", VEHICLES)
def test_dropped_from_one_metre_never_goes_below_ground(name: str) -> None:
    plant = Plant(vehicle(name), DT_S)
    x0 = State.make(pos_ned_m=(0.0, 0.0, -1.0))
    states = run(plant, x0, [0.0] * 4, 2000)
    assert max(s[2] for s in states) == 0.0  # z down: below ground would be z > 0
    assert states[-1][2] == 0.0 and np.all(states[-1][VEL] == 0.0)


def test_landing_tilted_levels_to_heading() -> None:
    plant = Plant(vehicle("paper_quad"), DT_S)
    x0 = State.make(pos_ned_m=(0.0, 0.0, 0.0), quat_wxyz=from_euler(0.3, -0.2, 1.0))
    x1 = plant.step(x0, [0.0] * 4)
    roll, pitch, yaw = to_euler(x1[QUAT])
    assert abs(roll) < 1e-12 and abs(pitch) < 1e-12
    assert yaw == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("name", VEHICLES)
def test_enough_thrust_lifts_off(name: str) -> None:
    vp = vehicle(name)
    plant = Plant(vp, DT_S)
    # 1.2x hover speed is 1.44x the weight; iris_x's rotors spin up from rest through its lag.
    cmd = [1.2 * vp.hover_omega_rad_s] * 4
    states = run(plant, State.make(), cmd, 500)
    assert states[-1][2] < -0.1
    assert states[-1][5] < 0.0


# -- mixer ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", VEHICLES)
@FAST
@given(data=st.data())
def test_mixer_round_trip_over_reachable_wrenches(name: str, data: st.DataObject) -> None:
    vp = vehicle(name)
    G = vp.mixer
    W = data.draw(vectors(4, vp.omega_min_rad_s, vp.omega_max_rad_s))
    u = G @ W**2  # any u made this way is reachable
    W2 = np.linalg.solve(G, u)
    scale = vp.omega_max_rad_s**2
    np.testing.assert_allclose(W2, W**2, rtol=1e-9, atol=1e-12 * scale)
    np.testing.assert_allclose(G @ W2, u, rtol=1e-12, atol=1e-15 * float(np.abs(G).max()) * scale)


def test_paper_quad_mixer_is_eqs_3_to_6_exactly() -> None:
    vp = vehicle("paper_quad")
    kf, km, arm = vp.k_f_N_s2, vp.k_m_N_m_s2, vp.arm_length_m
    lkf = arm * kf
    # Rows: u1 (3); l u2 = l kf (W4^2 - W2^2) (4); l u3 = l kf (W1^2 - W3^2) (5);
    # u4 = kM (W1^2 - W2^2 + W3^2 - W4^2) (6). Bitwise, not approximately.
    paper_G = np.array(
        [
            [kf, kf, kf, kf],
            [0.0, -lkf, 0.0, lkf],
            [lkf, 0.0, -lkf, 0.0],
            [km, -km, km, -km],
        ]
    )
    assert np.array_equal(vp.mixer, paper_G)
    assert np.array_equal(vp.spins, [-1.0, 1.0, -1.0, 1.0])  # omega_r = -W1 + W2 - W3 + W4


@FAST
@given(W=vectors(4, 0.0, 600.0))
def test_paper_quad_wrench_matches_eqs_3_to_6(W: np.ndarray) -> None:
    vp = vehicle("paper_quad")
    kf, km, arm = vp.k_f_N_s2, vp.k_m_N_m_s2, vp.arm_length_m
    W1, W2, W3, W4 = W
    u1 = kf * (W1**2 + W2**2 + W3**2 + W4**2)
    u2 = kf * (W4**2 - W2**2)
    u3 = kf * (-(W3**2) + W1**2)
    u4 = km * (W1**2 - W2**2 + W3**2 - W4**2)
    T, tx, ty, tz, omega_r = Plant(vp).wrench(list(W))
    atol = 1e-15 * kf * 600.0**2
    np.testing.assert_allclose([T, tx / arm, ty / arm, tz], [u1, u2, u3, u4], rtol=1e-12, atol=atol)
    assert omega_r == pytest.approx(-W1 + W2 - W3 + W4, abs=1e-12)


def test_paper_quad_wrench_bounds_are_section_4() -> None:
    vp = vehicle("paper_quad")
    lower, upper = vp.wrench_bounds()
    arm = vp.arm_length_m
    # Sec. 4: 0 < u1 < 45.072, |u2|, |u3| < 11.268 (forces; torque = l u), |u4| < 0.54.
    assert lower[0] == 0.0
    assert upper[0] == pytest.approx(45.072, rel=1e-12)
    for i in (1, 2):
        assert upper[i] / arm == pytest.approx(11.268, rel=1e-12)
        assert lower[i] / arm == pytest.approx(-11.268, rel=1e-12)
    assert upper[3] == pytest.approx(0.54, rel=1e-12)
    assert lower[3] == pytest.approx(-0.54, rel=1e-12)


# -- fast path vs vector form --------------------------------------------------------------

EQUIVALENCE_CASES = {
    "paper_quad": lambda: vehicle("paper_quad"),
    "paper_quad+lag": lambda: vehicle("paper_quad").with_changes(motor_time_constant_s=0.02),
    "iris_x": lambda: vehicle("iris_x"),
    "iris_x-no-lag": lambda: vehicle("iris_x").with_changes(motor_time_constant_s=0.0),
}


@pytest.mark.parametrize("case", EQUIVALENCE_CASES)
@FAST
@given(data=st.data())
def test_fast_step_matches_rk4_on_vector_form(case: str, data: st.DataObject) -> None:
    vp = EQUIVALENCE_CASES[case]()
    x = data.draw(airborne_states(vp))
    # Commands reach past both limits so the clipping is part of what is compared.
    cmd = data.draw(vectors(4, vp.omega_min_rad_s - 100.0, vp.omega_max_rad_s + 100.0))
    f_ext = data.draw(vectors(3, -5.0, 5.0))
    tau_ext = data.draw(vectors(3, -0.5, 0.5))
    fast = Plant(vp, DT_S).step(x, cmd, f_ext, tau_ext)
    ref = rk4_reference(vp, x, cmd, DT_S, f_ext, tau_ext)
    np.testing.assert_allclose(fast, ref, rtol=1e-12, atol=1e-12)


# -- the paper's component form, corrected -------------------------------------------------


def paper_component_rhs(vp: VehicleParams, x: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Eqs. (9)-(18) with the typos fixed (docs/paper-typos.md), one scalar equation each.

    Returns (x', y', z', x'', y'', z'', q0'..q3', p', q', r'), the first 13 entries of
    ``derivative``. u2, u3 are the paper's forces (torque = l u2, eq. 8).
    """
    m, g = vp.mass_kg, vp.gravity_m_s2
    Ix, Iy, Iz = vp.inertia_kg_m2
    Ir = vp.rotor_inertia_kg_m2
    arm = vp.arm_length_m
    ktx, kty, ktz = vp.drag_translational_N_s_m
    krx, kry, krz = vp.drag_rotational_N_m_s
    kf, kM = vp.k_f_N_s2, vp.k_m_N_m_s2
    W1, W2, W3, W4 = W
    xd, yd, zd = x[VEL]
    q0, q1, q2, q3 = x[QUAT]
    p, q, r = x[RATES]

    u1 = kf * (W1**2 + W2**2 + W3**2 + W4**2)  # (3)
    u2 = kf * (W4**2 - W2**2)  # (4)
    u3 = kf * (-(W3**2) + W1**2)  # (5)
    u4 = kM * (W1**2 - W2**2 + W3**2 - W4**2)  # (6)
    omega_r = -W1 + W2 - W3 + W4

    xdd = -1 / m * (ktx * xd + u1 * (2 * q0 * q2 + 2 * q1 * q3))  # (9) as printed
    ydd = -1 / m * (kty * yd + u1 * (2 * q2 * q3 - 2 * q0 * q1))  # (10) fixed
    zdd = -1 / m * (ktz * zd - m * g + u1 * (2 * q0**2 + 2 * q3**2 - 1))  # (11) as printed
    q0d = 0.5 * (-p * q1 - q * q2 - r * q3)  # (12) as printed
    q1d = 0.5 * (p * q0 - q * q3 + r * q2)  # (13) as printed
    q2d = 0.5 * (p * q3 + q * q0 - r * q1)  # (14) fixed: -r q1, not -r q0
    q3d = 0.5 * (-p * q2 + q * q1 + r * q0)  # (15) as printed
    pd = -1 / Ix * (krx * p - arm * u2 - Iy * q * r + Iz * q * r + Ir * q * omega_r)  # (16)
    qd = -1 / Iy * (kry * q - arm * u3 + Ix * p * r - Iz * p * r - Ir * p * omega_r)  # (17) fixed
    rd = -1 / Iz * (krz * r - u4 - Ix * p * q + Iy * p * q)  # (18) fixed
    return np.array([xd, yd, zd, xdd, ydd, zdd, q0d, q1d, q2d, q3d, pd, qd, rd])


@FAST
@given(data=st.data())
def test_corrected_component_form_matches_vector_form(data: st.DataObject) -> None:
    vp = vehicle("paper_quad")
    x = data.draw(airborne_states(vp))
    W = data.draw(vectors(4, 0.0, vp.omega_max_rad_s))
    np.testing.assert_allclose(
        paper_component_rhs(vp, x, W), derivative(vp, x, W)[:13], rtol=1e-12, atol=1e-12
    )


def test_printed_component_forms_are_wrong() -> None:
    """The printed (10), (14), (17), (18) and eq. (1) disagree with the vector forms.

    Evidence for docs/paper-typos.md: each printed right-hand side, evaluated at one
    generic state, misses ``derivative`` by far more than rounding.
    """
    vp = vehicle("paper_quad")
    m = vp.mass_kg
    Ix, Iy, Iz = vp.inertia_kg_m2
    Ir, arm = vp.rotor_inertia_kg_m2, vp.arm_length_m
    kty = vp.drag_translational_N_s_m[1]
    kry, krz = vp.drag_rotational_N_m_s[1:]
    kf, kM = vp.k_f_N_s2, vp.k_m_N_m_s2
    W = np.array([260.0, 200.0, 230.0, 250.0])
    W1, W2, W3, W4 = W
    q0, q1, q2, q3 = from_euler(0.4, -0.3, 0.8)
    p, q, r = 1.5, -0.8, 0.6
    x = State.make(
        pos_ned_m=(0, 0, -10),
        vel_ned_m_s=(0.5, -0.3, 0.2),
        quat_wxyz=(q0, q1, q2, q3),
        rates_frd_rad_s=(p, q, r),
    )
    yd = x[4]
    u1 = kf * (W1**2 + W2**2 + W3**2 + W4**2)
    u3 = kf * (W1**2 - W3**2)
    u4 = kM * (W1**2 - W2**2 + W3**2 - W4**2)
    omega_r = -W1 + W2 - W3 + W4
    truth = derivative(vp, x, W)
    printed = {
        4: -1 / m * (kty * yd - u1 * (2 * q0 * q2 - 2 * q1 * q3)),  # (10)
        8: 0.5 * (p * q3 + q * q0 - r * q0),  # (14)
        11: -1 / Iy * (-kry * q + arm * u3 - Ix * p * r + Iz * p * r + Ir * p * omega_r),  # (17)
        12: -1 / Iz * (u4 - krz * r + Ix * p * q - Iy * p * p * q),  # (18)
    }
    for i, value in printed.items():
        assert abs(value - truth[i]) > 1e-3 * max(1.0, abs(truth[i])), i
    assert abs(paper_component_rhs(vp, x, W) - truth[:13]).max() < 1e-12

    # Eq. (1) as printed is the transpose of R(q) = to_dcm(q), which (7)/(9)/(11) need.
    eq1 = np.array(
        [
            [1 - 2 * (q2**2 + q3**2), 2 * (q1 * q2 + q0 * q3), 2 * (q1 * q3 - q0 * q2)],
            [2 * (q1 * q2 - q0 * q3), 1 - 2 * (q1**2 + q3**2), 2 * (q2 * q3 + q0 * q1)],
            [2 * (q1 * q3 + q0 * q2), 2 * (q2 * q3 - q0 * q1), 1 - 2 * (q1**2 + q2**2)],
        ]
    )
    R = to_dcm(x[QUAT])
    np.testing.assert_allclose(eq1, R.T, atol=1e-15)
    assert np.abs(eq1 - R).max() > 0.1
    # (9) uses R, not the printed matrix: its thrust direction is R[0, 2].
    assert 2 * q0 * q2 + 2 * q1 * q3 == pytest.approx(R[0, 2], abs=1e-15)


# -- purity and robustness -----------------------------------------------------------------


@pytest.mark.parametrize("name", VEHICLES)
def test_step_is_deterministic_and_pure(name: str) -> None:
    vp = vehicle(name)
    x0 = State.make(
        pos_ned_m=(1.0, -2.0, -30.0),
        vel_ned_m_s=(0.3, 0.1, -0.2),
        quat_wxyz=from_euler(0.2, -0.1, 0.5),
        rates_frd_rad_s=(0.4, -0.3, 0.2),
        rotor_rad_s=[vp.hover_omega_rad_s] * 4,
    )
    cmd = np.array([1.1, 0.9, 1.05, 0.95]) * vp.hover_omega_rad_s
    f_ext, tau_ext = np.array([0.2, -0.1, 0.3]), np.array([0.01, 0.0, -0.02])
    saved = [a.copy() for a in (x0, cmd, f_ext, tau_ext)]

    def trajectory(plant: Plant) -> bytes:
        x = x0
        for _ in range(200):
            x = plant.step(x, cmd, f_ext, tau_ext)
        return x.tobytes()

    assert trajectory(Plant(vp, DT_S)) == trajectory(Plant(vp, DT_S))
    for before, after in zip(saved, (x0, cmd, f_ext, tau_ext)):
        assert before.tobytes() == after.tobytes()
    x1 = Plant(vp, DT_S).step(x0, cmd)
    assert x1 is not x0
    x1[:] = 0.0
    assert saved[0].tobytes() == x0.tobytes()


@pytest.mark.parametrize("name", VEHICLES)
@FAST
@given(cmd=st.lists(st.floats(), min_size=4, max_size=4))
def test_non_finite_commands_never_reach_the_state(name: str, cmd: list[float]) -> None:
    vp = vehicle(name)
    plant = Plant(vp, DT_S)
    x = plant.hover_state((0.0, 0.0, -5.0))
    for _ in range(10):
        x = plant.step(x, cmd)
    assert np.all(np.isfinite(x))
    assert np.all((x[ROTORS] >= vp.omega_min_rad_s) & (x[ROTORS] <= vp.omega_max_rad_s))


@pytest.mark.parametrize("name", VEHICLES)
@pytest.mark.parametrize(
    "cmd", [[math.nan] * 4, [math.inf] * 4, [-math.inf, math.nan, 1e308, -1e308]]
)
def test_named_non_finite_commands_idle_the_rotors(name: str, cmd: list[float]) -> None:
    vp = vehicle(name).with_changes(motor_time_constant_s=0.0)
    x = Plant(vp, DT_S).step(Plant(vp).hover_state(), cmd)
    assert np.all(np.isfinite(x))
    expected = [
        vp.omega_max_rad_s if c == 1e308 else vp.omega_min_rad_s for c in cmd
    ]  # non-finite -> idle (lower limit); huge finite values clip to the limits
    assert np.array_equal(x[ROTORS], expected)
