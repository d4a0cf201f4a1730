"""The vehicle's fast paths around the physics against the code they replaced.

* ``Allocator.allocate``: the desaturation's weak-entry test done once per column and zero
  gains skipped (``simbridge.autopilot.allocation``) against the loop it was (kept verbatim
  below as ``Reference``), on random and saturating demands in every MC_AIRMODE: the same
  motor thrusts, unallocated torque and saturation flag, to the bit (a zero's sign aside,
  which ``==`` ignores and nothing downstream can see).
* ``ThrustRecord.sample``: the sum of squares written out, against sum() over a generator.
* ``ThrustCurve.outputs``: the rate loop's motor commands and rotor speeds in one loop,
  against the curve's methods.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from simbridge.autopilot.allocation import (
    ACHIEVED_SQ,
    WEAK,
    YAW_HEADROOM,
    Allocator,
)
from simbridge.autopilot.thrust_record import ThrustRecord
from simbridge.model.thrust_curve import ThrustCurve
from simbridge.model.vehicle import load_vehicle


class Reference(Allocator):
    """``allocate`` before the fast path (verbatim)."""

    def allocate(self, thrust: float, roll: float, pitch: float, yaw: float) -> list[float]:
        cT, cR, cP, cY = self._cols
        n, lo, hi = self._n, self.t_min, 1.0
        if self.airmode == 2:  # mixAirmodeRPY
            sp = [cT[i] * thrust + cR[i] * roll + cP[i] * pitch + cY[i] * yaw for i in range(n)]
            _desaturate_ref(sp, cT, lo, hi)
            _desaturate_ref(sp, cY, lo, hi)
        else:
            sp = [cT[i] * thrust + cR[i] * roll + cP[i] * pitch for i in range(n)]
            if self.airmode == 1:  # mixAirmodeRP
                _desaturate_ref(sp, cT, lo, hi)
            else:  # mixAirmodeDisabled: never increase thrust to unsaturate
                _desaturate_ref(sp, cT, lo, hi, reduce_only=True)
                _desaturate_ref(sp, cR, lo, hi)
                _desaturate_ref(sp, cP, lo, hi)
            # mixYaw: yaw within the range widened by 15 %, then thrust reduced to fit
            for i in range(n):
                sp[i] += cY[i] * yaw
            _desaturate_ref(sp, cY, lo, hi + (hi - lo) * YAW_HEADROOM)
            _desaturate_ref(sp, cT, lo, hi, reduce_only=True)
        t = [lo if v < lo else min(v, hi) for v in sp]
        e = self._eff
        got = [sum(e[j][i] * t[i] for i in range(n)) for j in (1, 2, 3)]
        un = (roll - got[0], pitch - got[1], yaw - got[2])
        self.unallocated = un
        un_t = thrust - sum(e[0][i] * t[i] for i in range(n))
        self.saturated = un[0] * un[0] + un[1] * un[1] + un[2] * un[2] + un_t * un_t >= ACHIEVED_SQ
        return t


def _gain_ref(d: list[float], sp: list[float], lo: float, hi: float) -> float:
    """``computeDesaturationGain``: the move along d that best removes the saturation."""
    k_min = k_max = 0.0
    for di, si in zip(d, sp):
        if abs(di) < WEAK:
            continue
        if si < lo:
            k = (lo - si) / di
            k_min, k_max = min(k_min, k), max(k_max, k)
        if si > hi:
            k = (hi - si) / di
            k_min, k_max = min(k_min, k), max(k_max, k)
    return k_min + k_max


def _desaturate_ref(
    sp: list[float], d: list[float], lo: float, hi: float, reduce_only=False
) -> None:
    """``desaturateActuators``: move sp along d; ``reduce_only`` (PX4's ``increase_only``, on
    PX4's negative thrust-z column) gives up when the first move would raise the thrust."""
    k = _gain_ref(d, sp, lo, hi)
    if reduce_only and k > 0.0:
        return
    for i in range(len(sp)):
        sp[i] += k * d[i]
    k = 0.5 * _gain_ref(d, sp, lo, hi)
    for i in range(len(sp)):
        sp[i] += k * d[i]


@pytest.mark.parametrize("vehicle", ["paper_quad", "iris_x"])
@pytest.mark.parametrize("airmode", [0, 1, 2])
def test_allocate_is_the_old_allocate(vehicle: str, airmode: int) -> None:
    p = load_vehicle(vehicle)
    fast, ref = Allocator(p, airmode), Reference(p, airmode)
    rng = np.random.default_rng(airmode + 7 * len(vehicle))
    saturated = 0
    for k in range(3000):
        scale = (0.05, 0.5, 3.0)[k % 3]  # inside the range, at its edges, far beyond it
        thrust = float(rng.uniform(-0.2, 1.2))
        roll, pitch, yaw = (float(v) for v in rng.normal(0, scale, 3))
        if k % 50 == 0:
            roll = 0.0  # exact zeros: the zero-gain path
        a = fast.allocate(thrust, roll, pitch, yaw)
        b = ref.allocate(thrust, roll, pitch, yaw)
        assert a == b, (thrust, roll, pitch, yaw)
        assert fast.unallocated == ref.unallocated
        assert fast.saturated == ref.saturated
        saturated += ref.saturated
    assert 300 < saturated < 2700  # both paths were exercised


def test_thrust_record_is_the_old_sum() -> None:
    p = load_vehicle("paper_quad")
    rec = ThrustRecord(p.k_f_N_s2, p.weight_N)
    rng = np.random.default_rng(3)
    prev_min = float("inf")
    for k in range(500):
        cmd = [float(v) for v in rng.uniform(0, p.omega_max_rad_s * 0.6, 4)]
        rec.sample(k, -5.0, cmd, lambda: "offboard")
        old = p.k_f_N_s2 * sum(float(w) * float(w) for w in cmd) / p.weight_N
        assert rec.min_fraction == min(prev_min, old)
        prev_min = rec.min_fraction
    assert rec.steps > 0  # low-thrust steps seen


@pytest.mark.parametrize("fac", [0.0, 1e-10, 0.3, 1.0])
def test_thrust_curve_outputs_are_the_methods(fac: float) -> None:
    """``ThrustCurve.outputs`` (the rate loop's motor outputs in one loop) against
    ``command`` and ``rotor_speed``, to the bit, edges and non-finite thrusts included."""
    curve = ThrustCurve.for_vehicle(load_vehicle("paper_quad"), fac)
    rng = np.random.default_rng(5)
    ts = [*rng.uniform(-0.2, 1.2, 2000), 0.0, -0.0, 1.0, 1e-12, math.nan, math.inf, -math.inf]
    ts = [float(t) for t in ts]
    us, ws = curve.outputs(ts)
    assert us == [curve.command(t) for t in ts]
    assert ws == [curve.rotor_speed(curve.command(t)) for t in ts]
