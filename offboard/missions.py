"""Missions: analytic references with position and its derivatives (configs/missions/*.yaml).

Contract: ``mission.sample(t_s) -> RefPoint`` for any t_s >= 0 (mission time, 0 = the start
point), with position, velocity, acceleration, jerk and snap in world NED and yaw (FRD
heading, radians) with its rate. Two trajectory types:

- ``harmonic``: per axis ``p(t) = offset + rate t + sum(amplitude sin(2 pi f t + phase))``;
  every derivative is analytic. Helix and Lissajous are of this type.
- ``steps``: piecewise-constant set points (the paper's Table 2 experiment); derivatives 0.

Missions start and end in the air; the runner takes off and flies to ``start_ned_m`` first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from simbridge.model.config import ConfigError, Reader, open_config

AXES = ("x", "y", "z")


@dataclass(frozen=True)
class RefPoint:
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    jerk: np.ndarray
    snap: np.ndarray
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    yaw_acc_rad_s2: float = 0.0


def hold(pos, yaw_rad: float = 0.0) -> RefPoint:
    z = np.zeros(3)
    return RefPoint(np.asarray(pos, dtype=float), z, z, z, z, yaw_rad)


class Reference:
    """A reference trajectory: ``sample(t)`` one point; ``pos_vel(ts)`` many at once.

    References are values: ``a == b`` must mean the same trajectory (frozen dataclasses such
    as ``Mission`` and ``Shifted`` compare by content, other classes by identity), because
    controllers keep what they computed for a reference while they are handed an equal one.

    Controllers preview the reference over their horizon every step, so ``pos_vel`` is
    vectorized where the trajectory allows it (the hot path of the paper MPC).
    """

    def sample(self, t_s: float) -> RefPoint:
        raise NotImplementedError

    def pos_vel(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pts = [self.sample(float(t)) for t in ts]
        return np.array([p.pos for p in pts]), np.array([p.vel for p in pts])

    def derivs_many(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(D, yaw): D[k] = k-th derivative of position at ts, shape (5, n, 3); yaw (n,)."""
        pts = [self.sample(float(t)) for t in ts]
        D = np.array([[p.pos, p.vel, p.acc, p.jerk, p.snap] for p in pts]).transpose(1, 0, 2)
        return D, np.array([p.yaw_rad for p in pts])

    def shifted(self, t0_s: float) -> "Reference":
        return Shifted(self, t0_s)


@dataclass(frozen=True)
class Shifted(Reference):
    """``base`` with its time origin at ``t0`` (mission time = t - t0). A value: two shifts of
    equal references by the same time are equal (controllers key their caches by ``==``)."""

    base: Reference
    t0: float

    def sample(self, t_s: float) -> RefPoint:
        return self.base.sample(t_s - self.t0)

    def pos_vel(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.base.pos_vel(np.asarray(ts) - self.t0)

    def derivs_many(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.base.derivs_many(np.asarray(ts) - self.t0)


@dataclass(frozen=True)
class Harmonic:
    amplitude_m: float
    frequency_hz: float
    phase_rad: float


@dataclass(frozen=True)
class Axis:
    offset_m: float
    rate_m_s: float
    terms: tuple[Harmonic, ...]

    def derivs(self, t: float) -> list[float]:
        """[p, p', p'', p''', p''''] at t."""
        out = [self.offset_m + self.rate_m_s * t, self.rate_m_s, 0.0, 0.0, 0.0]
        for h in self.terms:
            w = 2 * math.pi * h.frequency_hz
            arg = w * t + h.phase_rad
            s, c = math.sin(arg), math.cos(arg)
            a = h.amplitude_m
            # d^n/dt^n sin(arg) cycles sin, cos, -sin, -cos with a factor w^n
            out[0] += a * s
            out[1] += a * w * c
            out[2] -= a * w * w * s
            out[3] -= a * w**3 * c
            out[4] += a * w**4 * s
        return out


@dataclass(frozen=True)
class Step:
    time_s: float
    axis: int
    delta_m: float


@dataclass(frozen=True)
class Mission(Reference):
    name: str
    description: str
    duration_s: float
    yaw_rad: float
    kind: str  # "harmonic" | "steps"
    axes: tuple[Axis, ...] = ()
    start_ned_m_: tuple[float, float, float] = (0.0, 0.0, -1.0)
    steps: tuple[Step, ...] = ()
    abort_error_m: float = 5.0
    ramp_in_s: float = 0.0
    source: str = field(default="", compare=False)

    @property
    def start_ned_m(self) -> np.ndarray:
        return self.sample(0.0).pos

    def sample(self, t_s: float) -> RefPoint:
        if self.kind == "steps":
            p = np.array(self.start_ned_m_, dtype=float)
            for s in self.steps:
                if t_s >= s.time_s:
                    p[s.axis] += s.delta_m
            return hold(p, self.yaw_rad)
        # scalar path (cheaper than numpy for one point): path time and its derivatives
        T = self.ramp_in_s
        if T > 0 and t_s < T:
            u = max(t_s, 0.0) / T
            sv = [
                T * (2.5 * u**4 - 3 * u**5 + u**6),
                10 * u**3 - 15 * u**4 + 6 * u**5,
                (30 * u**2 - 60 * u**3 + 30 * u**4) / T,
                (60 * u - 180 * u**2 + 120 * u**3) / T**2,
                (60 - 360 * u + 360 * u**2) / T**3,
            ]
        else:
            sv = [t_s - T / 2, 1.0, 0.0, 0.0, 0.0]
        out = np.empty((5, 3))
        for i, a in enumerate(self.axes):
            f0, f1, f2, f3, f4 = a.derivs(sv[0])
            _, s1, s2, s3, s4 = sv
            out[:, i] = (
                f0,
                f1 * s1,
                f2 * s1**2 + f1 * s2,
                f3 * s1**3 + 3 * f2 * s1 * s2 + f1 * s3,
                f4 * s1**4 + 6 * f3 * s1**2 * s2 + f2 * (3 * s2**2 + 4 * s1 * s3) + f1 * s4,
            )
        return RefPoint(out[0], out[1], out[2], out[3], out[4], self.yaw_rad)

    def pos_vel(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.kind == "steps":
            return super().pos_vel(ts)
        D, _ = self.derivs_many(ts, order=1)
        return D[0], D[1]

    def _warp(self, ts: np.ndarray) -> np.ndarray:
        """Smooth ramp-in: mission time t -> path time s(t), with ds/dt rising 0 -> 1 as a
        quintic smoothstep over ramp_in_s, so the reference starts at rest. Rows: s and its
        first four derivatives."""
        T = self.ramp_in_s
        S = np.zeros((5, len(ts)))
        S[0], S[1] = ts, 1.0
        if T <= 0:
            return S
        u = np.clip(ts / T, 0.0, 1.0)
        r = ts < T
        S[0] = np.where(r, T * (2.5 * u**4 - 3 * u**5 + u**6), ts - T / 2)
        S[1] = np.where(r, 10 * u**3 - 15 * u**4 + 6 * u**5, 1.0)
        S[2] = np.where(r, (30 * u**2 - 60 * u**3 + 30 * u**4) / T, 0.0)
        S[3] = np.where(r, (60 * u - 180 * u**2 + 120 * u**3) / T**2, 0.0)
        S[4] = np.where(r, (60 - 360 * u + 360 * u**2) / T**3, 0.0)
        return S

    def derivs_many(self, ts: np.ndarray, order: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """As Reference.derivs_many; rows above ``order`` are left zero (cheaper previews)."""
        ts = np.asarray(ts, dtype=float)
        if self.kind == "steps":
            return super().derivs_many(ts)
        S = self._warp(ts)
        ss = S[0]
        D = np.zeros((5, len(ts), 3))
        for i, a in enumerate(self.axes):
            D[0, :, i] = a.offset_m + a.rate_m_s * ss
            D[1, :, i] = a.rate_m_s
            for h in a.terms:
                w = 2 * math.pi * h.frequency_hz
                arg = w * ss + h.phase_rad
                s, c = np.sin(arg), np.cos(arg)
                A = h.amplitude_m
                D[0, :, i] += A * s
                D[1, :, i] += A * w * c
                if order > 1:
                    D[2, :, i] -= A * w**2 * s
                    D[3, :, i] -= A * w**3 * c
                    D[4, :, i] += A * w**4 * s
        if self.ramp_in_s > 0:  # chain rule (Faa di Bruno) through s(t)
            f1, f2, f3, f4 = D[1].copy(), D[2].copy(), D[3].copy(), D[4].copy()
            s1, s2, s3, s4 = (S[k][:, None] for k in range(1, 5))
            D[1] = f1 * s1
            D[2] = f2 * s1**2 + f1 * s2
            D[3] = f3 * s1**3 + 3 * f2 * s1 * s2 + f1 * s3
            D[4] = f4 * s1**4 + 6 * f3 * s1**2 * s2 + f2 * (3 * s2**2 + 4 * s1 * s3) + f1 * s4
        return D, np.full(len(ts), self.yaw_rad)

    def extent_m(self, t0: float = 0.0, t1: float | None = None, n: int = 2001) -> float:
        """Largest extent (max - min) of the reference over all axes on [t0, t1]."""
        t1 = self.duration_s if t1 is None else t1
        P = np.array([self.sample(t).pos for t in np.linspace(t0, t1, n)])
        return float((P.max(axis=0) - P.min(axis=0)).max())


def _axis(r: Reader) -> Axis:
    terms = []
    if r.has("terms"):
        for tr in r.items("terms"):
            terms.append(
                Harmonic(
                    amplitude_m=tr.number("amplitude_m"),
                    frequency_hz=tr.number("frequency_hz", ge=0.0),
                    phase_rad=math.radians(tr.number("phase_deg", 0.0)),
                )
            )
    return Axis(r.number("offset_m", 0.0), r.number("rate_m_s", 0.0), tuple(terms))


def parse_mission(r: Reader) -> Mission:
    tr = r.sub("trajectory")
    kind = tr.string("type", choices=("harmonic", "steps"))
    common = dict(
        name=r.string("name"),
        description=r.string("description", ""),
        duration_s=r.number("duration_s", gt=0.0),
        yaw_rad=math.radians(r.number("yaw_deg", 0.0)),
        abort_error_m=r.number("abort_error_m", 5.0, gt=0.0),
        source=r.source,
        kind=kind,
    )
    if kind == "harmonic":
        m = Mission(
            **common,
            axes=tuple(_axis(tr.sub(a, {})) for a in AXES),
            ramp_in_s=tr.number("ramp_in_s", 0.0, ge=0.0),
        )
    else:
        steps = []
        for sr in tr.items("steps"):
            ax = sr.string("axis", choices=AXES)
            steps.append(Step(sr.number("time_s", ge=0.0), AXES.index(ax), sr.number("delta_m")))
        m = Mission(**common, start_ned_m_=tr.vector("start_ned_m", 3), steps=tuple(steps))
    if m.start_ned_m[2] > -0.3:
        raise tr.fail("", "the mission must start at least 0.3 m above the ground (z <= -0.3 NED)")
    return m


def load_mission(name_or_path: str) -> Mission:
    return parse_mission(open_config("missions", name_or_path))


__all__ = ["ConfigError", "Mission", "RefPoint", "hold", "load_mission"]
