"""Hamilton quaternions (w, x, y, z), body FRD -> world NED, as MAVLink and PX4 use them.

``rotate(q, v_body)`` gives the world-frame vector; ``to_dcm(q)`` is the matrix R with
``v_ned = R @ v_frd``. Note that the paper's eq. (1) prints the transpose of this matrix
(see docs/paper-typos.md); its component equations (9) and (11) use R as here.
"""

from __future__ import annotations

import math

import numpy as np

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a (x) b."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def normalize(q: np.ndarray) -> np.ndarray:
    n = math.sqrt(float(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2))
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError("quaternion has no direction (norm ~ 0 or non-finite)")
    return np.asarray(q, dtype=float) / n


def canonical(q: np.ndarray) -> np.ndarray:
    """Same rotation with w >= 0 (q and -q are the same attitude)."""
    return -q if q[0] < 0.0 else q


def to_dcm(q: np.ndarray) -> np.ndarray:
    """R(q): v_ned = R @ v_frd."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    return to_dcm(q) @ v


def from_axis_angle(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    s = math.sin(angle_rad / 2.0)
    return np.array([math.cos(angle_rad / 2.0), *(axis * s)])


def from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """ZYX (yaw, pitch, roll) Euler angles in radians, PX4's convention."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def to_euler(q: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in radians, ZYX."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    sp = max(-1.0, min(1.0, 2 * (w * y - x * z)))
    pitch = math.asin(sp)
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def from_dcm(R: np.ndarray) -> np.ndarray:
    """Quaternion (w >= 0) of a rotation matrix (Shepperd's method, well defined everywhere)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    return canonical(normalize(np.array(q)))


def tilt_deg(q: np.ndarray) -> float:
    """Angle between body z and world z, degrees (0 level, 180 inverted)."""
    w, x, y, z = q
    c = 1 - 2 * (x * x + y * y)
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


# --------------------------------------------------------------------------------------
# scalar variants on tuples (w, x, y, z): the 1 kHz onboard loops and the telemetry builders
# call these on 3- and 4-tuples, where plain floats are ~10x faster than numpy. Same
# conventions as above; the arithmetic is written once here (bit-for-bit what the control
# cascade and the vehicle core computed inline before).
# --------------------------------------------------------------------------------------
def qmul(a, b):
    """Hamilton product a (x) b on tuples."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def qconj(q):
    return (q[0], -q[1], -q[2], -q[3])


def qnormalize(q):
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def dcm_z(q):
    """Third column of R(q): the body z axis expressed in NED."""
    w, x, y, z = q
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


def yaw_of(q) -> float:
    """Heading (rad) of q, ZYX."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quat_between(src, dst):
    """Shortest rotation taking unit vector src onto unit vector dst (PX4 ``Quatf(src, dst)``)."""
    cx = src[1] * dst[2] - src[2] * dst[1]
    cy = src[2] * dst[0] - src[0] * dst[2]
    cz = src[0] * dst[1] - src[1] * dst[0]
    d = src[0] * dst[0] + src[1] * dst[1] + src[2] * dst[2]
    if d < -1.0 + 1e-6 and cx * cx + cy * cy + cz * cz < 1e-10:
        # opposite vectors: half turn about any axis orthogonal to src
        ax, ay, az = (0.0, -src[2], src[1]) if abs(src[0]) < 0.9 else (-src[1], src[0], 0.0)
        n = math.sqrt(ax * ax + ay * ay + az * az)
        return (0.0, ax / n, ay / n, az / n)
    return qnormalize((1.0 + d, cx, cy, cz))


def bodyz_to_attitude(body_z, yaw_sp: float):
    """Attitude with body z axis ``body_z`` (NED, pointing down through the vehicle) and
    heading ``yaw_sp`` (PX4 ``ControlMath::bodyzToAttitude``)."""
    bx, by, bz = body_z
    n = math.sqrt(bx * bx + by * by + bz * bz)
    if n < 1e-9:
        bx, by, bz, n = 0.0, 0.0, 1.0, 1.0
    bx, by, bz = bx / n, by / n, bz / n
    yc = (-math.sin(yaw_sp), math.cos(yaw_sp), 0.0)
    # body_x = y_C x body_z
    xx = yc[1] * bz - yc[2] * by
    xy = yc[2] * bx - yc[0] * bz
    xz = yc[0] * by - yc[1] * bx
    if bz < 0.0:
        xx, xy, xz = -xx, -xy, -xz
    if abs(bz) < 1e-6:
        xx, xy, xz = 0.0, 0.0, 1.0
    m = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / m, xy / m, xz / m
    # body_y = body_z x body_x
    yx = by * xz - bz * xy
    yy = bz * xx - bx * xz
    yz = bx * xy - by * xx
    return quat_from_columns((xx, xy, xz), (yx, yy, yz), (bx, by, bz))


def quat_from_columns(c0, c1, c2):
    """Quaternion (w >= 0) of the rotation matrix with columns c0, c1, c2 (Shepperd)."""
    r00, r10, r20 = c0
    r01, r11, r21 = c1
    r02, r12, r22 = c2
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2.0
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2.0
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2.0
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    q = qnormalize(q)
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def to_body(q, v):
    """R(q)^T v: a NED vector expressed in body FRD (specific force, magnetic field,
    ODOMETRY's body velocity)."""
    w, x, y, z = q
    vx, vy, vz = v
    return (
        (1 - 2 * (y * y + z * z)) * vx + 2 * (x * y + w * z) * vy + 2 * (x * z - w * y) * vz,
        2 * (x * y - w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z + w * x) * vz,
        2 * (x * z + w * y) * vx + 2 * (y * z - w * x) * vy + (1 - 2 * (x * x + y * y)) * vz,
    )


def from_dcm_many(R: np.ndarray) -> np.ndarray:
    """``from_dcm`` for a stack (n, 3, 3) -> (n, 4), vectorized; unit norm, sign as it comes
    out of Shepperd's method (w >= 0 where the trace is the largest pivot). Callers that
    need sign continuity along a sequence make it themselves (offboard.flatness)."""
    n = R.shape[0]
    q = np.empty((n, 4))
    tr = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    d = np.stack([tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    k = np.argmax(d, axis=1)
    for case in range(4):
        m = k == case
        if not m.any():
            continue
        Rm = R[m]
        if case == 0:
            s = np.sqrt(1.0 + tr[m]) * 2
            q[m] = np.stack(
                [
                    0.25 * s,
                    (Rm[:, 2, 1] - Rm[:, 1, 2]) / s,
                    (Rm[:, 0, 2] - Rm[:, 2, 0]) / s,
                    (Rm[:, 1, 0] - Rm[:, 0, 1]) / s,
                ],
                axis=1,
            )
        elif case == 1:
            s = np.sqrt(1.0 + Rm[:, 0, 0] - Rm[:, 1, 1] - Rm[:, 2, 2]) * 2
            q[m] = np.stack(
                [
                    (Rm[:, 2, 1] - Rm[:, 1, 2]) / s,
                    0.25 * s,
                    (Rm[:, 0, 1] + Rm[:, 1, 0]) / s,
                    (Rm[:, 0, 2] + Rm[:, 2, 0]) / s,
                ],
                axis=1,
            )
        elif case == 2:
            s = np.sqrt(1.0 + Rm[:, 1, 1] - Rm[:, 0, 0] - Rm[:, 2, 2]) * 2
            q[m] = np.stack(
                [
                    (Rm[:, 0, 2] - Rm[:, 2, 0]) / s,
                    (Rm[:, 0, 1] + Rm[:, 1, 0]) / s,
                    0.25 * s,
                    (Rm[:, 1, 2] + Rm[:, 2, 1]) / s,
                ],
                axis=1,
            )
        else:
            s = np.sqrt(1.0 + Rm[:, 2, 2] - Rm[:, 0, 0] - Rm[:, 1, 1]) * 2
            q[m] = np.stack(
                [
                    (Rm[:, 1, 0] - Rm[:, 0, 1]) / s,
                    (Rm[:, 0, 2] + Rm[:, 2, 0]) / s,
                    (Rm[:, 1, 2] + Rm[:, 2, 1]) / s,
                    0.25 * s,
                ],
                axis=1,
            )
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q
