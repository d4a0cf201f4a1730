"""The plain-float RK4 (``simbridge.model.rk4``) against the step it replaced, to the bit.

``Reference`` below is ``Plant.step`` as it was before the fast path (list comprehensions over
the 13 stage states, one closure a step), kept verbatim: the golden reports depend on the
step's every bit, so the fast path is held to ``==`` on every element, over random states,
commands (with out-of-range and non-finite values), external wrenches, motor lags (none, a
lag too short to resolve, a real one) and rotor drag.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from simbridge.model.vehicle import load_vehicle
from simbridge.physics import Plant


class Reference(Plant):
    """The step before ``model.rk4`` (verbatim), on the same plant."""

    def clip_cmd(self, omega_cmd) -> list[float]:
        lo, hi = self.params.omega_min_rad_s, self.params.omega_max_rad_s
        out = []
        for w in omega_cmd:
            w = float(w)
            if not math.isfinite(w):
                w = lo  # a non-finite command never reaches the physics: rotor idles
            out.append(hi if w > hi else lo if w < lo else w)
        return out

    def _wrench_rd(self, rotor_rad_s) -> tuple[float, ...]:
        return (*self.wrench(rotor_rad_s), sum(rotor_rad_s))

    def step(
        self,
        x: np.ndarray,
        omega_cmd,
        f_ext_ned=(0.0, 0.0, 0.0),
        tau_ext_frd=(0.0, 0.0, 0.0),
    ) -> np.ndarray:
        """One RK4 step of dt_s with the rotor command and external wrench held constant."""
        p = self.params
        dt = self.dt_s
        m = p.mass_kg
        inv_m = 1.0 / m
        g = p.gravity_m_s2
        Ix, Iy, Iz = p.inertia_kg_m2
        Jr = p.rotor_inertia_kg_m2
        ktx, kty, ktz = p.drag_translational_N_s_m
        krx, kry, krz = p.drag_rotational_N_m_s
        fx, fy, fz = (float(v) for v in f_ext_ned)
        ex, ey, ez = (float(v) for v in tau_ext_frd)
        if not all(map(math.isfinite, (fx, fy, fz, ex, ey, ez))):
            fx = fy = fz = ex = ey = ez = 0.0  # a broken disturbance never poisons the state
        cmd = self.clip_cmd(omega_cmd)
        lag = self._lag
        s = x.tolist()

        def f(s, wrench):
            _, _, _, vx, vy, vz, qw, qx, qy, qz, wp, wq, wr_ = s[:13]
            T, tx, ty, tz, omr = wrench
            # third column of R(q): body -z thrust direction in NED is -(R e3)
            r02 = 2.0 * (qx * qz + qw * qy)
            r12 = 2.0 * (qy * qz - qw * qx)
            r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
            ax = (-T * r02 - ktx * vx + fx) * inv_m
            ay = (-T * r12 - kty * vy + fy) * inv_m
            az = g + (-T * r22 - ktz * vz + fz) * inv_m
            hr = Jr * omr
            # -w x I w - w x (0,0,hr)
            dp = ((Iy - Iz) * wq * wr_ - wq * hr + tx - krx * wp + ex) / Ix
            dq = ((Iz - Ix) * wp * wr_ + wp * hr + ty - kry * wq + ey) / Iy
            dr = ((Ix - Iy) * wp * wq + tz - krz * wr_ + ez) / Iz
            dqw = 0.5 * (-qx * wp - qy * wq - qz * wr_)
            dqx = 0.5 * (qw * wp + qy * wr_ - qz * wq)
            dqy = 0.5 * (qw * wq + qz * wp - qx * wr_)
            dqz = 0.5 * (qw * wr_ + qx * wq - qy * wp)
            return [vx, vy, vz, ax, ay, az, dqw, dqx, dqy, dqz, dp, dq, dr]

        wrench = self.wrench
        k_rd = self._k_rd
        if k_rd:
            f, wrench = self._with_rotor_drag(f, k_rd * inv_m), self._wrench_rd
        if lag > 0.0:
            W0 = s[13:17]

            def fw(W):
                return [(c - w) / lag for c, w in zip(cmd, W)]

            k1 = f(s, wrench(W0))
            l1 = fw(W0)
            s2 = [a + 0.5 * dt * b for a, b in zip(s, k1)]
            W2 = [a + 0.5 * dt * b for a, b in zip(W0, l1)]
            k2 = f(s2, wrench(W2))
            l2 = fw(W2)
            s3 = [a + 0.5 * dt * b for a, b in zip(s, k2)]
            W3 = [a + 0.5 * dt * b for a, b in zip(W0, l2)]
            k3 = f(s3, wrench(W3))
            l3 = fw(W3)
            s4 = [a + dt * b for a, b in zip(s, k3)]
            W4 = [a + dt * b for a, b in zip(W0, l3)]
            k4 = f(s4, wrench(W4))
            l4 = fw(W4)
            W_new = [
                a + dt / 6.0 * (b1 + 2 * b2 + 2 * b3 + b4)
                for a, b1, b2, b3, b4 in zip(W0, l1, l2, l3, l4)
            ]
            lo, hi = p.omega_min_rad_s, p.omega_max_rad_s
            W_new = [hi if w > hi else lo if w < lo else w for w in W_new]
        else:
            W_new = cmd
            wr = wrench(cmd)  # rotor speeds, hence the wrench, are constant over the step
            h2 = 0.5 * dt
            k1 = f(s, wr)
            k2 = f([a + h2 * b for a, b in zip(s, k1)], wr)
            k3 = f([a + h2 * b for a, b in zip(s, k2)], wr)
            k4 = f([a + dt * b for a, b in zip(s, k3)], wr)
        h6 = dt / 6.0
        n = [
            a + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            for a, b1, b2, b3, b4 in zip(s[:13], k1, k2, k3, k4)
        ]
        qn = math.sqrt(n[6] * n[6] + n[7] * n[7] + n[8] * n[8] + n[9] * n[9])
        n[6] /= qn
        n[7] /= qn
        n[8] /= qn
        n[9] /= qn
        n.extend(W_new)
        if n[2] >= 0.0:
            self._ground_contact(n, W_new, fz)
        return np.array(n)

    @staticmethod
    def _with_rotor_drag(f, c: float):
        """``f`` plus the rotor drag's acceleration; ``c`` = k_rd / m. The wrench passed in
        carries sum(W_i) last (``_wrench_rd``)."""

        def f_rd(s, wrench):
            d = f(s, wrench[:5])
            vx, vy, vz, qw, qx, qy, qz = s[3:10]
            # R(q) columns 0 and 1 (same unnormalized form as the thrust column in f)
            r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
            r10 = 2.0 * (qx * qy + qw * qz)
            r20 = 2.0 * (qx * qz - qw * qy)
            r01 = 2.0 * (qx * qy - qw * qz)
            r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
            r21 = 2.0 * (qy * qz + qw * qx)
            k = -c * wrench[5]
            bx = k * (r00 * vx + r10 * vy + r20 * vz)  # body-frame acceleration, x and y
            by = k * (r01 * vx + r11 * vy + r21 * vz)
            d[3] += r00 * bx + r01 * by
            d[4] += r10 * bx + r11 * by
            d[5] += r20 * bx + r21 * by
            return d

        return f_rd


def random_state(rng: np.random.Generator, plant: Plant) -> np.ndarray:
    p = plant.params
    q = rng.normal(size=4)
    x = np.concatenate(
        [
            rng.uniform(-20, 0.5, 3),
            rng.normal(0, 3, 3),
            q / np.linalg.norm(q),
            rng.normal(0, 2, 3),
            rng.uniform(p.omega_min_rad_s, p.omega_max_rad_s, 4),
        ]
    )
    if rng.random() < 0.2:
        x[2] = rng.uniform(-1e-3, 1e-3)  # at the ground: the contact branch
    return x


def random_cmd(rng: np.random.Generator, plant: Plant) -> list:
    p = plant.params
    cmd = list(rng.uniform(p.omega_min_rad_s * 0.5, p.omega_max_rad_s * 1.2, 4))
    if rng.random() < 0.1:
        cmd[rng.integers(4)] = rng.choice([math.nan, math.inf, -math.inf])
    return cmd


def random_wrench(rng: np.random.Generator) -> tuple[list, list]:
    f, t = list(rng.normal(0, 2, 3)), list(rng.normal(0, 0.05, 3))
    r = rng.random()
    if r < 0.2:
        return [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    if r < 0.25:
        f[0] = math.nan  # a broken disturbance: both take it as none
    return f, t


VARIANTS = [
    ("paper_quad", None, 0.0),
    ("paper_quad", 0.03, 0.0),
    ("paper_quad", 1e-4, 0.0),  # shorter than half a step: treated as none
    ("iris_x", None, 0.0),
    ("iris_x", 0.02, 2e-5),
    ("paper_quad", 0.0, 5e-5),
]


@pytest.mark.parametrize(("vehicle", "lag", "k_rd"), VARIANTS)
def test_fast_step_is_the_old_step_to_the_bit(vehicle: str, lag, k_rd: float) -> None:
    p = load_vehicle(vehicle)
    changes = {"rotor_drag_N_s2_m": k_rd}
    if lag is not None:
        changes["motor_time_constant_s"] = lag
    p = dataclasses.replace(p, **changes)
    fast, ref = Plant(p), Reference(p)
    rng = np.random.default_rng(hash((vehicle, lag, k_rd)) % 2**32)
    for _ in range(400):
        x, cmd = random_state(rng, fast), random_cmd(rng, fast)
        f, t = random_wrench(rng)
        a = fast.step(x, cmd, f, t)
        b = ref.step(x, cmd, f, t)
        assert a.tobytes() == b.tobytes(), (x, cmd, f, t, a - b)
        if f == [0.0, 0.0, 0.0] and t == [0.0, 0.0, 0.0]:  # the default: no wrench read
            assert fast.step(x, cmd).tobytes() == b.tobytes()


def test_clip_cmd_is_the_old_clip() -> None:
    p = load_vehicle("paper_quad")
    fast, ref = Plant(p), Reference(p)
    lo, hi = p.omega_min_rad_s, p.omega_max_rad_s
    for cmd in (
        [lo - 1, hi + 1, 0.5 * (lo + hi), lo],
        [math.nan, math.inf, -math.inf, hi],
        np.array([hi, lo, hi, lo]),
        [lo, hi, 0.5 * hi],  # not four rotors: the general rule
    ):
        assert fast.clip_cmd(cmd) == ref.clip_cmd(cmd)
        assert all(type(w) is float for w in fast.clip_cmd(cmd))


def test_fast_step_flies_the_same_trajectory() -> None:
    """2000 chained steps (hover, then a rotor command step): the same state, bit for bit."""
    p = dataclasses.replace(load_vehicle("paper_quad"), motor_time_constant_s=0.03)
    fast, ref = Plant(p), Reference(p)
    xa = xb = fast.hover_state()
    w = p.hover_omega_rad_s
    for k in range(2000):
        cmd = [w * 1.05, w * 0.97, w, w * 1.01] if k > 100 else [w] * 4
        xa, xb = fast.step(xa, cmd), ref.step(xb, cmd)
    assert xa.tobytes() == xb.tobytes()
    assert not np.allclose(xa[:3], fast.hover_state()[:3])  # it moved
