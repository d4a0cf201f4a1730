"""PX4's multicopter control allocation: normalized thrust and torque -> per-motor thrust.

PX4 (>= 1.13, ``src/modules/control_allocator``) maps the rate controller's normalized
torque setpoint (roll, pitch, yaw in [-1, 1]) and the normalized collective thrust to the
motors through the pseudo-inverse of the vehicle's effectiveness matrix (built there from the
``CA_ROTOR*`` geometry; here from the vehicle config's rotors, the same geometry), normalized so
that the numbers mean the same on every airframe:

* ``ControlAllocationPseudoInverse`` (``simbridge.model.rate_control.normalized_mix``, shared
  with the client's model): the pseudo-inverse normalized per axis, so that full collective
  thrust is every motor at 1 and one unit of roll torque means the same on any frame.
* ``ControlAllocationSequentialDesaturation::allocate`` with ``MC_AIRMODE``: 0 (PX4's default,
  ``mixAirmodeDisabled``) mixes thrust, roll and pitch, only *reduces* thrust to unsaturate,
  then reduces roll and pitch, then ``mixYaw`` adds yaw and reduces it to fit the motor range
  widened by 15 % (yaw headroom at full thrust) and reduces thrust to take the rest; 1
  (``mixAirmodeRP``) lets thrust move both ways before yaw; 2 (``mixAirmodeRPY``) mixes yaw with
  the rest, moves thrust both ways, then reduces yaw. ``desaturateActuators``: two moves along
  one axis' column, the second by half the remaining gain; motors whose column entry is below
  0.2 are not used to compute the gain (``computeDesaturationGain``).
* ``ControlAllocator::publish_control_allocator_status``: the torque not achieved after
  clipping, whose sign stops the rate integrator on that axis (``RateControl::updateIntegral``).

Actuators are per-motor thrust fractions ``t = W^2 / W_max^2`` in ``[t_min, 1]`` (PX4's
``actuator_motors``; the thrust curve ``THR_MDL_FAC`` is applied after, as PX4's output module
does). Scalar Python: faster than numpy for four motors at 500 Hz.
"""

from __future__ import annotations

from ..model.rate_control import normalized_mix
from ..model.vehicle import VehicleParams

AIRMODES = (0, 1, 2)  # MC_AIRMODE: disabled, roll/pitch, roll/pitch/yaw
YAW_HEADROOM = 0.15  # mixYaw: the motor range widened by 15 % for the yaw desaturation
WEAK = 0.2  # computeDesaturationGain: entries below are not used
ACHIEVED_SQ = 1e-6  # publish_control_allocator_status: |unallocated|^2 below = achieved
FLT_EPSILON = 1.1920929e-07


class Allocator:
    """``allocate(thrust, roll, pitch, yaw) -> t`` (normalized in, motor thrust fractions out).
    After a call: ``saturated`` (the motors could not give the demand) and
    ``unallocated`` (normalized roll, pitch, yaw torque demanded minus achieved)."""

    def __init__(self, params: VehicleParams, airmode: int = 0):
        mix, scale = normalized_mix(params)
        self.scale = tuple(float(s) for s in scale)
        self._cols = [[float(mix[i, j]) for i in range(mix.shape[0])] for j in range(4)]
        self._n = mix.shape[0]
        # per column, the (motor, entry) pairs computeDesaturationGain uses: the columns are
        # fixed, so the |entry| < WEAK test is done once, not on every call
        self._strong = [
            [(i, di) for i, di in enumerate(c) if not abs(di) < WEAK] for c in self._cols
        ]
        # achieved normalized wrench = scale * (B @ t): the rows of scale * B
        B = params.mixer * params.omega_max_rad_s**2
        self._eff = [[float(scale[j] * B[j, i]) for i in range(self._n)] for j in range(4)]
        self.t_min = (params.omega_min_rad_s / params.omega_max_rad_s) ** 2
        self.airmode = airmode
        self.saturated = False
        self.unallocated = (0.0, 0.0, 0.0)

    def set_airmode(self, airmode: int) -> None:
        if airmode not in AIRMODES:
            raise ValueError(f"MC_AIRMODE must be one of {AIRMODES}, got {airmode}")
        self.airmode = airmode

    def allocate(self, thrust: float, roll: float, pitch: float, yaw: float) -> list[float]:
        cT, cR, cP, cY = self._cols
        sT, sR, sP, sY = self._strong
        n, lo, hi = self._n, self.t_min, 1.0
        if self.airmode == 2:  # mixAirmodeRPY
            sp = [cT[i] * thrust + cR[i] * roll + cP[i] * pitch + cY[i] * yaw for i in range(n)]
            _desaturate(sp, cT, sT, lo, hi)
            _desaturate(sp, cY, sY, lo, hi)
        else:
            sp = [cT[i] * thrust + cR[i] * roll + cP[i] * pitch for i in range(n)]
            if self.airmode == 1:  # mixAirmodeRP
                _desaturate(sp, cT, sT, lo, hi)
            else:  # mixAirmodeDisabled: never increase thrust to unsaturate
                _desaturate(sp, cT, sT, lo, hi, reduce_only=True)
                _desaturate(sp, cR, sR, lo, hi)
                _desaturate(sp, cP, sP, lo, hi)
            # mixYaw: yaw within the range widened by 15 %, then thrust reduced to fit
            for i in range(n):
                sp[i] += cY[i] * yaw
            _desaturate(sp, cY, sY, lo, hi + (hi - lo) * YAW_HEADROOM)
            _desaturate(sp, cT, sT, lo, hi, reduce_only=True)
        t = [lo if v < lo else min(v, hi) for v in sp]
        e = self._eff
        if n == 4:  # the sums below written out, as sum() adds them (from int 0, in order)
            t0, t1, t2, t3 = t
            e0, e1, e2, e3 = e
            un = (
                roll - (0 + e1[0] * t0 + e1[1] * t1 + e1[2] * t2 + e1[3] * t3),
                pitch - (0 + e2[0] * t0 + e2[1] * t1 + e2[2] * t2 + e2[3] * t3),
                yaw - (0 + e3[0] * t0 + e3[1] * t1 + e3[2] * t2 + e3[3] * t3),
            )
            un_t = thrust - (0 + e0[0] * t0 + e0[1] * t1 + e0[2] * t2 + e0[3] * t3)
        else:
            got = [sum(e[j][i] * t[i] for i in range(n)) for j in (1, 2, 3)]
            un = (roll - got[0], pitch - got[1], yaw - got[2])
            un_t = thrust - sum(e[0][i] * t[i] for i in range(n))
        self.unallocated = un
        self.saturated = un[0] * un[0] + un[1] * un[1] + un[2] * un[2] + un_t * un_t >= ACHIEVED_SQ
        return t


def _gain(strong: list[tuple[int, float]], sp: list[float], lo: float, hi: float) -> float:
    """``computeDesaturationGain``: the move along the column that best removes the
    saturation; ``strong`` its entries not below WEAK (``Allocator._strong``). ``k < k_min``
    is ``min(k_min, k)``'s own test (and ``k > k_max`` max's), NaN included."""
    k_min = k_max = 0.0
    for i, di in strong:
        si = sp[i]
        if si < lo:
            k = (lo - si) / di
            if k < k_min:
                k_min = k
            if k > k_max:
                k_max = k
        if si > hi:
            k = (hi - si) / di
            if k < k_min:
                k_min = k
            if k > k_max:
                k_max = k
    return k_min + k_max


def _desaturate(
    sp: list[float],
    d: list[float],
    strong: list[tuple[int, float]],
    lo: float,
    hi: float,
    reduce_only=False,
) -> None:
    """``desaturateActuators``: move sp along d; ``reduce_only`` (PX4's ``increase_only``, on
    PX4's negative thrust-z column) gives up when the first move would raise the thrust.
    A zero gain (nothing saturated: the usual case) moves nothing: adding ``0 * d`` changes
    at most the sign of a zero entry, which no output of ``allocate`` can tell."""
    k = _gain(strong, sp, lo, hi)
    if reduce_only and k > 0.0:
        return
    if k == 0.0:
        return  # then the second gain is zero too: sp is unchanged but for zero signs
    for i in range(len(sp)):
        sp[i] += k * d[i]
    k = 0.5 * _gain(strong, sp, lo, hi)
    if k != 0.0:
        for i in range(len(sp)):
            sp[i] += k * d[i]
