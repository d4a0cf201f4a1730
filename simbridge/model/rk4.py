"""The RK4 step of ``physics.Plant`` on plain floats, its four stages written out inline.

Why a module of its own (in ``model``: pure arithmetic on the vehicle parameters, which the
import contract lets ``physics`` use): the vehicle spends most of its lockstep tick in ten
physics steps a quantum (docs/benchmarks.md "Profile"), and in CPython the cost of a step is
its bookkeeping,
not its arithmetic: building the stage state lists (``[a + h * b for a, b in zip(...)]``),
one closure made per step, reading the parameters off the dataclass, a call per stage.
``make_rk4`` binds the constants once per plant and the step below keeps every number in a
local variable, the derivative written out in each stage (12.0 -> 7.9 µs a step).

Bit for bit the step of ``Plant.step`` as it was (``tests/test_physics_fast.py`` holds it
against a copy of that code on random states, commands, wrenches, lags and rotor drag): every
expression is the same IEEE operations in the same order. The stage positions are never
computed: the derivative does not depend on position, so RK4 needs only the stage
velocities for the position update.
"""

from __future__ import annotations

from collections.abc import Callable

from .vehicle import VehicleParams

# (x17 as a list, clipped command, fx, fy, fz, ex, ey, ez) -> (13 new values, rotor speeds);
# the quaternion is not yet renormalized and the ground not applied (``Plant.step`` does both)
Rk4 = Callable[..., tuple[list, list]]


def make_rk4(p: VehicleParams, dt: float, lag: float, k_rd: float) -> Rk4:
    """The step for one plant: ``lag`` the rotor time constant (0: none), ``k_rd`` the rotor
    drag coefficient (0: none)."""
    G = [[float(v) for v in row] for row in p.mixer]
    g00, g01, g02, g03 = G[0]
    g10, g11, g12, g13 = G[1]
    g20, g21, g22, g23 = G[2]
    g30, g31, g32, g33 = G[3]
    s0, s1, s2, s3 = (float(s) for s in p.spins)
    inv_m = 1.0 / p.mass_kg
    g = p.gravity_m_s2
    Ix, Iy, Iz = (float(v) for v in p.inertia_kg_m2)
    Iyz, Izx, Ixy = Iy - Iz, Iz - Ix, Ix - Iy
    Jr = float(p.rotor_inertia_kg_m2)
    ktx, kty, ktz = (float(v) for v in p.drag_translational_N_s_m)
    krx, kry, krz = (float(v) for v in p.drag_rotational_N_m_s)
    c_rd = k_rd * inv_m
    lo, hi = p.omega_min_rad_s, p.omega_max_rad_s
    h2 = 0.5 * dt
    h6 = dt / 6.0

    def step(s, cmd, fx, fy, fz, ex, ey, ez):
        px, py, pz, vx, vy, vz, qw, qx, qy, qz, wp, wq, wr_, W0, W1, W2, W3 = s
        c0, c1, c2, c3 = cmd
        if lag > 0.0:
            U0, U1, U2, U3 = W0, W1, W2, W3
        else:  # rotor speeds are the command, constant over the step
            U0, U1, U2, U3 = c0, c1, c2, c3
        # stage 1: the derivative at (vx, ..., wr_)
        a0, a1, a2, a3 = U0 * U0, U1 * U1, U2 * U2, U3 * U3
        T = g00 * a0 + g01 * a1 + g02 * a2 + g03 * a3
        hr = Jr * (s0 * U0 + s1 * U1 + s2 * U2 + s3 * U3)
        a1x = (-T * (2.0 * (qx * qz + qw * qy)) - ktx * vx + fx) * inv_m
        a1y = (-T * (2.0 * (qy * qz - qw * qx)) - kty * vy + fy) * inv_m
        a1z = g + (-T * (1.0 - 2.0 * (qx * qx + qy * qy)) - ktz * vz + fz) * inv_m
        if c_rd:
            a1x, a1y, a1z = _rotor_drag(
                a1x, a1y, a1z, vx, vy, vz, qw, qx, qy, qz, c_rd, 0 + U0 + U1 + U2 + U3
            )
        d1w = 0.5 * (-qx * wp - qy * wq - qz * wr_)
        d1x = 0.5 * (qw * wp + qy * wr_ - qz * wq)
        d1y = 0.5 * (qw * wq + qz * wp - qx * wr_)
        d1z = 0.5 * (qw * wr_ + qx * wq - qy * wp)
        e1p = (
            Iyz * wq * wr_ - wq * hr + (g10 * a0 + g11 * a1 + g12 * a2 + g13 * a3) - krx * wp + ex
        ) / Ix
        e1q = (
            Izx * wp * wr_ + wp * hr + (g20 * a0 + g21 * a1 + g22 * a2 + g23 * a3) - kry * wq + ey
        ) / Iy
        e1r = (Ixy * wp * wq + (g30 * a0 + g31 * a1 + g32 * a2 + g33 * a3) - krz * wr_ + ez) / Iz
        if lag > 0.0:
            l10, l11, l12, l13 = (c0 - U0) / lag, (c1 - U1) / lag, (c2 - U2) / lag, (c3 - U3) / lag
            U0, U1, U2, U3 = W0 + h2 * l10, W1 + h2 * l11, W2 + h2 * l12, W3 + h2 * l13
        v2x, v2y, v2z = vx + h2 * a1x, vy + h2 * a1y, vz + h2 * a1z
        q2w, q2x, q2y, q2z = qw + h2 * d1w, qx + h2 * d1x, qy + h2 * d1y, qz + h2 * d1z
        w2p, w2q, w2r = wp + h2 * e1p, wq + h2 * e1q, wr_ + h2 * e1r
        # stage 2: the derivative at (v2x, ..., w2r)
        a0, a1, a2, a3 = U0 * U0, U1 * U1, U2 * U2, U3 * U3
        T = g00 * a0 + g01 * a1 + g02 * a2 + g03 * a3
        hr = Jr * (s0 * U0 + s1 * U1 + s2 * U2 + s3 * U3)
        a2x = (-T * (2.0 * (q2x * q2z + q2w * q2y)) - ktx * v2x + fx) * inv_m
        a2y = (-T * (2.0 * (q2y * q2z - q2w * q2x)) - kty * v2y + fy) * inv_m
        a2z = g + (-T * (1.0 - 2.0 * (q2x * q2x + q2y * q2y)) - ktz * v2z + fz) * inv_m
        if c_rd:
            a2x, a2y, a2z = _rotor_drag(
                a2x, a2y, a2z, v2x, v2y, v2z, q2w, q2x, q2y, q2z, c_rd, 0 + U0 + U1 + U2 + U3
            )
        d2w = 0.5 * (-q2x * w2p - q2y * w2q - q2z * w2r)
        d2x = 0.5 * (q2w * w2p + q2y * w2r - q2z * w2q)
        d2y = 0.5 * (q2w * w2q + q2z * w2p - q2x * w2r)
        d2z = 0.5 * (q2w * w2r + q2x * w2q - q2y * w2p)
        e2p = (
            Iyz * w2q * w2r
            - w2q * hr
            + (g10 * a0 + g11 * a1 + g12 * a2 + g13 * a3)
            - krx * w2p
            + ex
        ) / Ix
        e2q = (
            Izx * w2p * w2r
            + w2p * hr
            + (g20 * a0 + g21 * a1 + g22 * a2 + g23 * a3)
            - kry * w2q
            + ey
        ) / Iy
        e2r = (Ixy * w2p * w2q + (g30 * a0 + g31 * a1 + g32 * a2 + g33 * a3) - krz * w2r + ez) / Iz
        if lag > 0.0:
            l20, l21, l22, l23 = (c0 - U0) / lag, (c1 - U1) / lag, (c2 - U2) / lag, (c3 - U3) / lag
            U0, U1, U2, U3 = W0 + h2 * l20, W1 + h2 * l21, W2 + h2 * l22, W3 + h2 * l23
        v3x, v3y, v3z = vx + h2 * a2x, vy + h2 * a2y, vz + h2 * a2z
        q3w, q3x, q3y, q3z = qw + h2 * d2w, qx + h2 * d2x, qy + h2 * d2y, qz + h2 * d2z
        w3p, w3q, w3r = wp + h2 * e2p, wq + h2 * e2q, wr_ + h2 * e2r
        # stage 3: the derivative at (v3x, ..., w3r)
        a0, a1, a2, a3 = U0 * U0, U1 * U1, U2 * U2, U3 * U3
        T = g00 * a0 + g01 * a1 + g02 * a2 + g03 * a3
        hr = Jr * (s0 * U0 + s1 * U1 + s2 * U2 + s3 * U3)
        a3x = (-T * (2.0 * (q3x * q3z + q3w * q3y)) - ktx * v3x + fx) * inv_m
        a3y = (-T * (2.0 * (q3y * q3z - q3w * q3x)) - kty * v3y + fy) * inv_m
        a3z = g + (-T * (1.0 - 2.0 * (q3x * q3x + q3y * q3y)) - ktz * v3z + fz) * inv_m
        if c_rd:
            a3x, a3y, a3z = _rotor_drag(
                a3x, a3y, a3z, v3x, v3y, v3z, q3w, q3x, q3y, q3z, c_rd, 0 + U0 + U1 + U2 + U3
            )
        d3w = 0.5 * (-q3x * w3p - q3y * w3q - q3z * w3r)
        d3x = 0.5 * (q3w * w3p + q3y * w3r - q3z * w3q)
        d3y = 0.5 * (q3w * w3q + q3z * w3p - q3x * w3r)
        d3z = 0.5 * (q3w * w3r + q3x * w3q - q3y * w3p)
        e3p = (
            Iyz * w3q * w3r
            - w3q * hr
            + (g10 * a0 + g11 * a1 + g12 * a2 + g13 * a3)
            - krx * w3p
            + ex
        ) / Ix
        e3q = (
            Izx * w3p * w3r
            + w3p * hr
            + (g20 * a0 + g21 * a1 + g22 * a2 + g23 * a3)
            - kry * w3q
            + ey
        ) / Iy
        e3r = (Ixy * w3p * w3q + (g30 * a0 + g31 * a1 + g32 * a2 + g33 * a3) - krz * w3r + ez) / Iz
        if lag > 0.0:
            l30, l31, l32, l33 = (c0 - U0) / lag, (c1 - U1) / lag, (c2 - U2) / lag, (c3 - U3) / lag
            U0, U1, U2, U3 = W0 + dt * l30, W1 + dt * l31, W2 + dt * l32, W3 + dt * l33
        v4x, v4y, v4z = vx + dt * a3x, vy + dt * a3y, vz + dt * a3z
        q4w, q4x, q4y, q4z = qw + dt * d3w, qx + dt * d3x, qy + dt * d3y, qz + dt * d3z
        w4p, w4q, w4r = wp + dt * e3p, wq + dt * e3q, wr_ + dt * e3r
        # stage 4: the derivative at (v4x, ..., w4r)
        a0, a1, a2, a3 = U0 * U0, U1 * U1, U2 * U2, U3 * U3
        T = g00 * a0 + g01 * a1 + g02 * a2 + g03 * a3
        hr = Jr * (s0 * U0 + s1 * U1 + s2 * U2 + s3 * U3)
        a4x = (-T * (2.0 * (q4x * q4z + q4w * q4y)) - ktx * v4x + fx) * inv_m
        a4y = (-T * (2.0 * (q4y * q4z - q4w * q4x)) - kty * v4y + fy) * inv_m
        a4z = g + (-T * (1.0 - 2.0 * (q4x * q4x + q4y * q4y)) - ktz * v4z + fz) * inv_m
        if c_rd:
            a4x, a4y, a4z = _rotor_drag(
                a4x, a4y, a4z, v4x, v4y, v4z, q4w, q4x, q4y, q4z, c_rd, 0 + U0 + U1 + U2 + U3
            )
        d4w = 0.5 * (-q4x * w4p - q4y * w4q - q4z * w4r)
        d4x = 0.5 * (q4w * w4p + q4y * w4r - q4z * w4q)
        d4y = 0.5 * (q4w * w4q + q4z * w4p - q4x * w4r)
        d4z = 0.5 * (q4w * w4r + q4x * w4q - q4y * w4p)
        e4p = (
            Iyz * w4q * w4r
            - w4q * hr
            + (g10 * a0 + g11 * a1 + g12 * a2 + g13 * a3)
            - krx * w4p
            + ex
        ) / Ix
        e4q = (
            Izx * w4p * w4r
            + w4p * hr
            + (g20 * a0 + g21 * a1 + g22 * a2 + g23 * a3)
            - kry * w4q
            + ey
        ) / Iy
        e4r = (Ixy * w4p * w4q + (g30 * a0 + g31 * a1 + g32 * a2 + g33 * a3) - krz * w4r + ez) / Iz
        n = [
            px + h6 * (vx + 2.0 * v2x + 2.0 * v3x + v4x),
            py + h6 * (vy + 2.0 * v2y + 2.0 * v3y + v4y),
            pz + h6 * (vz + 2.0 * v2z + 2.0 * v3z + v4z),
            vx + h6 * (a1x + 2.0 * a2x + 2.0 * a3x + a4x),
            vy + h6 * (a1y + 2.0 * a2y + 2.0 * a3y + a4y),
            vz + h6 * (a1z + 2.0 * a2z + 2.0 * a3z + a4z),
            qw + h6 * (d1w + 2.0 * d2w + 2.0 * d3w + d4w),
            qx + h6 * (d1x + 2.0 * d2x + 2.0 * d3x + d4x),
            qy + h6 * (d1y + 2.0 * d2y + 2.0 * d3y + d4y),
            qz + h6 * (d1z + 2.0 * d2z + 2.0 * d3z + d4z),
            wp + h6 * (e1p + 2.0 * e2p + 2.0 * e3p + e4p),
            wq + h6 * (e1q + 2.0 * e2q + 2.0 * e3q + e4q),
            wr_ + h6 * (e1r + 2.0 * e2r + 2.0 * e3r + e4r),
        ]
        if lag > 0.0:
            l40, l41, l42, l43 = (c0 - U0) / lag, (c1 - U1) / lag, (c2 - U2) / lag, (c3 - U3) / lag
            Wn = [
                W0 + h6 * (l10 + 2 * l20 + 2 * l30 + l40),
                W1 + h6 * (l11 + 2 * l21 + 2 * l31 + l41),
                W2 + h6 * (l12 + 2 * l22 + 2 * l32 + l42),
                W3 + h6 * (l13 + 2 * l23 + 2 * l33 + l43),
            ]
            Wn = [hi if w > hi else lo if w < lo else w for w in Wn]
        else:
            Wn = [c0, c1, c2, c3]
        return n, Wn

    return step


def _rotor_drag(ax, ay, az, vx, vy, vz, qw, qx, qy, qz, c, sum_w):
    """The acceleration plus the rotor drag's, ``c`` = k_rd / m, ``sum_w`` = sum(W_i):
    ``R(q) (-c sum_w (v_b,x, v_b,y, 0))`` with ``v_b = R(q)^T v``, R's columns 0 and 1 in the
    same unnormalized form as the thrust column."""
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r10 = 2.0 * (qx * qy + qw * qz)
    r20 = 2.0 * (qx * qz - qw * qy)
    r01 = 2.0 * (qx * qy - qw * qz)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r21 = 2.0 * (qy * qz + qw * qx)
    k = -c * sum_w
    bx = k * (r00 * vx + r10 * vy + r20 * vz)  # body-frame acceleration, x and y
    by = k * (r01 * vx + r11 * vy + r21 * vz)
    return ax + (r00 * bx + r01 * by), ay + (r10 * bx + r11 * by), az + (r20 * bx + r21 * by)
