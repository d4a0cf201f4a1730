"""Differential flatness of the quadrotor: from position (and yaw) and its derivatives to the
feedforward attitude, body rates, angular acceleration, collective thrust and torques.

Thrust direction from eq. (7): ``T R e3 = m (g e3 - a) - k_t v`` (NED, thrust along -z_FRD),
so ``b3 = R e3 = t / |t|`` and ``T = |t|``. Heading: the body x axis is kept in the plane of
b3 and the heading vector ``x_c = (cos psi, sin psi, 0)`` ("x construction") or the body y
axis in the plane of b3 and ``y_c = (-sin psi, cos psi, 0)`` ("y construction"). Each is
singular when b3 is parallel to its vector (the classic case: pitch 90 deg with the x
construction). For each chunk of reference we take the construction whose worst-case
conditioning is better, so a loop in the x-z plane (b3 sweeps through +-x) uses the y
construction and stays well defined through 90 and 180 degrees of pitch.

Rates and angular accelerations come from R(t) by central differences with h = 1 ms on the
analytic reference (error ~ h^2), and torques from eq. (8):
``tau = I alpha + w x I w + k_r w`` (the rotor gyroscopic term is left to feedback).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from offboard.missions import Reference
from simbridge.model import quat
from simbridge.model.vehicle import VehicleParams

H_FD = 1e-3
E3 = np.array([0.0, 0.0, 1.0])


@dataclass
class FlatRef:
    t: np.ndarray  # (n,)
    pos: np.ndarray  # (n, 3)
    vel: np.ndarray
    acc: np.ndarray
    R: np.ndarray  # (n, 3, 3)
    q: np.ndarray  # (n, 4) wxyz, sign-continuous
    omega: np.ndarray  # (n, 3) body rates FRD
    alpha: np.ndarray  # (n, 3)
    thrust_N: np.ndarray  # (n,)
    torque_Nm: np.ndarray  # (n, 3)


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def thrust_vectors(p: VehicleParams, acc: np.ndarray, vel: np.ndarray) -> np.ndarray:
    kt = np.asarray(p.drag_translational_N_s_m)
    return p.mass_kg * (p.gravity_m_s2 * E3 - acc) - kt * vel


def frames(b3: np.ndarray, yaw: np.ndarray, construction: str) -> np.ndarray:
    """R = [b1 b2 b3] (columns) for unit thrust axes b3 (n, 3) and headings yaw (n,)."""
    c, s = np.cos(yaw), np.sin(yaw)
    if construction == "x":
        xc = np.stack([c, s, np.zeros_like(c)], axis=-1)
        b2 = _normalize(np.cross(b3, xc))
        b1 = np.cross(b2, b3)
    else:
        yc = np.stack([-s, c, np.zeros_like(c)], axis=-1)
        b1 = _normalize(np.cross(yc, b3))
        b2 = np.cross(b3, b1)
    return np.stack([b1, b2, b3], axis=-1)


def choose_construction(b3: np.ndarray, yaw: np.ndarray) -> str:
    c, s = np.cos(yaw), np.sin(yaw)
    xc = np.stack([c, s, np.zeros_like(c)], axis=-1)
    yc = np.stack([-s, c, np.zeros_like(c)], axis=-1)
    kx = np.linalg.norm(np.cross(b3, xc), axis=-1).min()
    ky = np.linalg.norm(np.cross(b3, yc), axis=-1).min()
    return "x" if kx >= ky else "y"


def _vee_rate(Ra: np.ndarray, Rm: np.ndarray, Rp: np.ndarray, h: float) -> np.ndarray:
    """Body rate at the middle sample from R at -h, 0, +h: vee(R^T R')."""
    W = np.einsum("nji,njk->nik", Ra, (Rp - Rm) / (2 * h))
    return 0.5 * np.stack(
        [W[:, 2, 1] - W[:, 1, 2], W[:, 0, 2] - W[:, 2, 0], W[:, 1, 0] - W[:, 0, 1]], axis=1
    )


def flat_reference(
    ref: Reference, ts: np.ndarray, p: VehicleParams, construction: str | None = None
) -> tuple[FlatRef, str]:
    ts = np.asarray(ts, dtype=float)
    n = len(ts)
    offs = np.array([-2, -1, 0, 1, 2]) * H_FD
    allt = (ts[None, :] + offs[:, None]).ravel()
    D, yaw = ref.derivs_many(allt)
    tv = thrust_vectors(p, D[2], D[1])
    T = np.linalg.norm(tv, axis=1)
    b3 = tv / np.maximum(T, 1e-9)[:, None]
    if construction is None:
        construction = choose_construction(b3, yaw)
    R5 = frames(b3, yaw, construction).reshape(5, n, 3, 3)
    w_m1 = _vee_rate(R5[1], R5[0], R5[2], H_FD)
    w_0 = _vee_rate(R5[2], R5[1], R5[3], H_FD)
    w_p1 = _vee_rate(R5[3], R5[2], R5[4], H_FD)
    alpha = (w_p1 - w_m1) / (2 * H_FD)
    I = np.asarray(p.inertia_kg_m2)
    kr = np.asarray(p.drag_rotational_N_m_s)
    torque = I * alpha + np.cross(w_0, I * w_0) + kr * w_0
    R = R5[2]
    q = quat.from_dcm_many(R)
    # sign continuity along the sequence (q and -q are the same attitude)
    flips = np.einsum("ni,ni->n", q[1:], q[:-1]) < 0
    sign = np.concatenate([[1.0], np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0)])
    q = q * sign[:, None]
    mid = slice(2 * n, 3 * n)
    fr = FlatRef(ts, D[0][mid], D[1][mid], D[2][mid], R, q, w_0, alpha, T[mid], torque)
    return fr, construction
