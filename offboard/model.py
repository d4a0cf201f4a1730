"""The paper's linear model: eqs. (7), (8), (2) linearized at hover, discretized with a ZOH.

States (12): position NED, velocity NED, attitude error eta, body rates. At hover with yaw 0,
``eta`` is the vector part of the attitude quaternion; in the controller it is computed as
``eta = -vec(q_err)`` with ``q_err = q_ref (x) conj(q)`` (Sec. 3.2), i.e. the vector part of
``q (x) conj(q_ref)``, so that eta = q_vec when q_ref = 1.

Inputs (4): the paper's u = (u1, u2, u3, u4) as deviations from the trim u_T = (m g, 0, 0, 0):
u1 thrust (N), u2 and u3 roll and pitch torque divided by the arm length l (N), u4 yaw torque
(N m); eq. (8) applies ``(l u2, l u3, u4)``.

Linearization at hover (q = 1, w = 0, omega_r = 0 since all rotors turn equally):
  x'' = -2 g eta_y - (k_tx/m) x',   y'' = 2 g eta_x - (k_ty/m) y',   z'' = -u1/m - (k_tz/m) z'
  eta' = w / 2,   I w' = (l u2, l u3, u4) - k_r w
The continuous poles are then 0 x3 (position), -k_t/m (velocity), 0 x3 (attitude),
-k_r/I (rates): the paper's list in Sec. 4.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from simbridge.model.vehicle import VehicleParams

NX, NU = 12, 4


@dataclass(frozen=True)
class LinearModel:
    A: np.ndarray  # continuous 12 x 12
    B: np.ndarray  # continuous 12 x 4
    Ad: np.ndarray
    Bd: np.ndarray
    Ts: float
    u_trim: np.ndarray  # (m g, 0, 0, 0)


def hover_model(p: VehicleParams, Ts: float) -> LinearModel:
    m, g, l = p.mass_kg, p.gravity_m_s2, p.arm_length_m
    Ix, Iy, Iz = p.inertia_kg_m2
    kt, kr = p.drag_translational_N_s_m, p.drag_rotational_N_m_s
    A = np.zeros((NX, NX))
    B = np.zeros((NX, NU))
    A[0:3, 3:6] = np.eye(3)
    A[3, 3], A[4, 4], A[5, 5] = -kt[0] / m, -kt[1] / m, -kt[2] / m
    A[3, 7] = -2.0 * g  # x'' from eta_y: R e3 ~ (2 eta_y, -2 eta_x, 1), thrust along -z
    A[4, 6] = 2.0 * g
    B[5, 0] = -1.0 / m
    A[6:9, 9:12] = 0.5 * np.eye(3)
    A[9, 9], A[10, 10], A[11, 11] = -kr[0] / Ix, -kr[1] / Iy, -kr[2] / Iz
    B[9, 1], B[10, 2], B[11, 3] = l / Ix, l / Iy, 1.0 / Iz
    Ad, Bd = zoh(A, B, Ts)
    return LinearModel(A, B, Ad, Bd, Ts, np.array([m * g, 0.0, 0.0, 0.0]))


def zoh(A: np.ndarray, B: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization via the augmented matrix exponential."""
    n, k = B.shape
    M = np.zeros((n + k, n + k))
    M[:n, :n], M[:n, n:] = A, B
    E = expm(M * Ts)
    return E[:n, :n], E[:n, n:]


def paper_to_wrench(p: VehicleParams, u: np.ndarray) -> np.ndarray:
    """(u1, u2, u3, u4) -> (T, tau_x, tau_y, tau_z)."""
    l = p.arm_length_m
    return np.array([u[0], l * u[1], l * u[2], u[3]])


def wrench_to_paper(p: VehicleParams, w: np.ndarray) -> np.ndarray:
    l = p.arm_length_m
    return np.array([w[0], w[1] / l, w[2] / l, w[3]])
