"""The RK4 step of ``physics.Plant`` on plain floats, written out stage by stage.

Why a module of its own: the vehicle spends most of its lockstep tick in ten physics steps a
quantum (docs/benchmarks.md "Profile"), and in CPython the cost of a step is its bookkeeping,
not its arithmetic: building the stage state lists (``[a + h * b for a, b in zip(...)]``),
one closure made per step, reading the parameters off the dataclass. ``make_rk4`` binds the
constants once per plant and the step below keeps every number in a local variable.

Bit for bit the step of ``Plant.step`` as it was (``tests/test_physics_fast.py`` holds it
against a copy of that code on random states, commands, wrenches, lags and rotor drag): every
expression is the same IEEE operations in the same order. The stage positions are never
computed: the derivative does not depend on position, so RK4 needs only the stage
velocities for the position update.
"""

from __future__ import annotations

from collections.abc import Callable

from .model.vehicle import VehicleParams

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
    Ix, Iy, Iz = p.inertia_kg_m2
    Jr = p.rotor_inertia_kg_m2
    ktx, kty, ktz = p.drag_translational_N_s_m
    krx, kry, krz = p.drag_rotational_N_m_s
    c_rd = k_rd * inv_m
    lo, hi = p.omega_min_rad_s, p.omega_max_rad_s
    h2 = 0.5 * dt
    h6 = dt / 6.0

    def f(vx, vy, vz, qw, qx, qy, qz, wp, wq, wr_, W0, W1, W2, W3, fx, fy, fz, ex, ey, ez):
        """(acceleration, quaternion rate, angular acceleration): ``Plant``'s eqs. at rotor
        speeds W (the wrench of ``Plant.wrench``, the same sums in the same order)."""
        a0, a1, a2, a3 = W0 * W0, W1 * W1, W2 * W2, W3 * W3
        T = g00 * a0 + g01 * a1 + g02 * a2 + g03 * a3
        tx = g10 * a0 + g11 * a1 + g12 * a2 + g13 * a3
        ty = g20 * a0 + g21 * a1 + g22 * a2 + g23 * a3
        tz = g30 * a0 + g31 * a1 + g32 * a2 + g33 * a3
        omr = s0 * W0 + s1 * W1 + s2 * W2 + s3 * W3
        r02 = 2.0 * (qx * qz + qw * qy)
        r12 = 2.0 * (qy * qz - qw * qx)
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        ax = (-T * r02 - ktx * vx + fx) * inv_m
        ay = (-T * r12 - kty * vy + fy) * inv_m
        az = g + (-T * r22 - ktz * vz + fz) * inv_m
        if c_rd:
            r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
            r10 = 2.0 * (qx * qy + qw * qz)
            r20 = 2.0 * (qx * qz - qw * qy)
            r01 = 2.0 * (qx * qy - qw * qz)
            r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
            r21 = 2.0 * (qy * qz + qw * qx)
            k = -c_rd * (0 + W0 + W1 + W2 + W3)  # sum(W): starts from int 0
            bx = k * (r00 * vx + r10 * vy + r20 * vz)
            by = k * (r01 * vx + r11 * vy + r21 * vz)
            ax += r00 * bx + r01 * by
            ay += r10 * bx + r11 * by
            az += r20 * bx + r21 * by
        hr = Jr * omr
        dp = ((Iy - Iz) * wq * wr_ - wq * hr + tx - krx * wp + ex) / Ix
        dq = ((Iz - Ix) * wp * wr_ + wp * hr + ty - kry * wq + ey) / Iy
        dr = ((Ix - Iy) * wp * wq + tz - krz * wr_ + ez) / Iz
        return (
            ax,
            ay,
            az,
            0.5 * (-qx * wp - qy * wq - qz * wr_),
            0.5 * (qw * wp + qy * wr_ - qz * wq),
            0.5 * (qw * wq + qz * wp - qx * wr_),
            0.5 * (qw * wr_ + qx * wq - qy * wp),
            dp,
            dq,
            dr,
        )

    def step(s, cmd, fx, fy, fz, ex, ey, ez):
        px, py, pz, vx, vy, vz, qw, qx, qy, qz, wp, wq, wr_, W0, W1, W2, W3 = s
        c0, c1, c2, c3 = cmd
        if lag > 0.0:
            U0, U1, U2, U3 = W0, W1, W2, W3
        else:  # rotor speeds are the command, constant over the step
            U0, U1, U2, U3 = c0, c1, c2, c3
        # stage 1
        a1x, a1y, a1z, d1w, d1x, d1y, d1z, e1p, e1q, e1r = f(
            vx, vy, vz, qw, qx, qy, qz, wp, wq, wr_, U0, U1, U2, U3, fx, fy, fz, ex, ey, ez
        )
        if lag > 0.0:
            l10, l11, l12, l13 = (c0 - U0) / lag, (c1 - U1) / lag, (c2 - U2) / lag, (c3 - U3) / lag
            U0, U1, U2, U3 = W0 + h2 * l10, W1 + h2 * l11, W2 + h2 * l12, W3 + h2 * l13
        # stage 2
        v2x, v2y, v2z = vx + h2 * a1x, vy + h2 * a1y, vz + h2 * a1z
        a2x, a2y, a2z, d2w, d2x, d2y, d2z, e2p, e2q, e2r = f(
            v2x,
            v2y,
            v2z,
            qw + h2 * d1w,
            qx + h2 * d1x,
            qy + h2 * d1y,
            qz + h2 * d1z,
            wp + h2 * e1p,
            wq + h2 * e1q,
            wr_ + h2 * e1r,
            U0,
            U1,
            U2,
            U3,
            fx,
            fy,
            fz,
            ex,
            ey,
            ez,
        )
        if lag > 0.0:
            l20, l21, l22, l23 = (c0 - U0) / lag, (c1 - U1) / lag, (c2 - U2) / lag, (c3 - U3) / lag
            U0, U1, U2, U3 = W0 + h2 * l20, W1 + h2 * l21, W2 + h2 * l22, W3 + h2 * l23
        # stage 3
        v3x, v3y, v3z = vx + h2 * a2x, vy + h2 * a2y, vz + h2 * a2z
        a3x, a3y, a3z, d3w, d3x, d3y, d3z, e3p, e3q, e3r = f(
            v3x,
            v3y,
            v3z,
            qw + h2 * d2w,
            qx + h2 * d2x,
            qy + h2 * d2y,
            qz + h2 * d2z,
            wp + h2 * e2p,
            wq + h2 * e2q,
            wr_ + h2 * e2r,
            U0,
            U1,
            U2,
            U3,
            fx,
            fy,
            fz,
            ex,
            ey,
            ez,
        )
        if lag > 0.0:
            l30, l31, l32, l33 = (c0 - U0) / lag, (c1 - U1) / lag, (c2 - U2) / lag, (c3 - U3) / lag
            U0, U1, U2, U3 = W0 + dt * l30, W1 + dt * l31, W2 + dt * l32, W3 + dt * l33
        # stage 4
        v4x, v4y, v4z = vx + dt * a3x, vy + dt * a3y, vz + dt * a3z
        a4x, a4y, a4z, d4w, d4x, d4y, d4z, e4p, e4q, e4r = f(
            v4x,
            v4y,
            v4z,
            qw + dt * d3w,
            qx + dt * d3x,
            qy + dt * d3y,
            qz + dt * d3z,
            wp + dt * e3p,
            wq + dt * e3q,
            wr_ + dt * e3r,
            U0,
            U1,
            U2,
            U3,
            fx,
            fy,
            fz,
            ex,
            ey,
            ez,
        )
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
