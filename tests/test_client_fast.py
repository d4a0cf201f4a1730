"""The client's per-tick fast paths (issue 14, the client's side of a lockstep tick) give what
the code they replaced gave, to the bit: that code is kept here verbatim as the reference.

- ``ClientLink._on_odometry`` on plain floats: the same state (``==`` on every element), the
  same refusal kind, for random samples with non-finite, out-of-range, non-unit and failed
  ones, both velocity frames, stale and rebooting stamps;
- ``CommandJitter.add_values`` on floats: the same sums of squares and counts;
- ``guard.breach`` on floats: the same verdict, text included;
- the caches (``VehicleView.mode``, ``VehicleHealth.estimator_problems``,
  ``DelayEstimator.measured``, ``FlightPlan.mission_point``, ``ClientLink.state_time``)
  follow what they cache.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as M

from offboard.flight import guard
from offboard.flight.delay import DelayEstimator
from offboard.flight.health import VehicleHealth
from offboard.flight.state import MAV_FRAME_LOCAL_NED, unit_quat, velocity_ned
from offboard.flight.truth import CommandJitter
from offboard.link import (
    MAX_POS_M,
    MAX_RATE_RAD_S,
    MAX_VEL_M_S,
    QUAT_NORM_TOL,
    ClientLink,
    _finite,
)
from simbridge.protocol.px4 import Mode

NAN, INF = float("nan"), float("inf")


# ------------------------------------------------------------------ the replaced code, verbatim
def old_on_odometry(self, m) -> bool:
    if m.frame_id != MAV_FRAME_LOCAL_NED:
        return self._reject("odometry_frame")
    q = tuple(m.q)
    p, vel, w = (m.x, m.y, m.z), (m.vx, m.vy, m.vz), (m.rollspeed, m.pitchspeed, m.yawspeed)
    if not _finite(*p, *q, *vel, *w):
        return self._reject("non_finite")
    if abs(math.sqrt(sum(c * c for c in q)) - 1.0) >= QUAT_NORM_TOL:
        return self._reject("non_unit_quaternion")
    if (
        max(abs(c) for c in p) > MAX_POS_M
        or max(abs(c) for c in vel) > MAX_VEL_M_S
        or max(abs(r) for r in w) > MAX_RATE_RAD_S
    ):
        return self._reject("out_of_range")
    if m.quality < 0:
        return self._reject("odometry_failed")
    qn = unit_quat(q)
    v_ned = velocity_ned(m.child_frame_id, qn, vel)
    if v_ned is None:
        return self._reject("odometry_frame")
    if not self._fresh(self.odom_us, m.time_usec, per_ms=1000):
        return False
    x = np.concatenate([np.array(p, dtype=float), v_ned, qn, np.array(w, dtype=float)])
    self.odom_x = self.resets.take(m.time_usec / 1e6, m.reset_counter, x)
    self.odom_us, self.odom_quality = m.time_usec, m.quality
    return True


class OldLink(ClientLink):
    _on_odometry = old_on_odometry


def old_add_values(jit: dict, kind: str, values) -> None:
    v = np.atleast_1d(np.asarray(values, dtype=float))
    last = jit["last"].get(kind)
    if last is not None and last.shape == v.shape:
        d = v - last
        jit["sq"][kind] = jit["sq"].get(kind, 0.0) + float(np.sum(d * d))
        jit["n"][kind] = jit["n"].get(kind, 0) + d.size
    jit["last"][kind] = v


def old_breach_tail(env, x, ref_pos_ned_m):
    from simbridge.model import quat

    p = np.asarray(x[0:3], dtype=float)
    lo, hi = np.array(env.fence_lo_ned_m), np.array(env.fence_hi_ned_m)
    if not (np.all(p >= lo) and np.all(p <= hi)):
        return (
            f"left the geofence: position NED ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m outside "
            f"({lo[0]:.2f}..{hi[0]:.2f}, {lo[1]:.2f}..{hi[1]:.2f}, {lo[2]:.2f}..{hi[2]:.2f})"
        )
    if ref_pos_ned_m is None:
        return None
    tilt = quat.tilt_deg(x[6:10])
    if tilt > env.max_tilt_deg:
        return (
            f"tilt {tilt:.1f} deg above the mission's {env.need_tilt_deg:.1f} deg + margin "
            f"({env.max_tilt_deg:.1f} deg)"
        )
    err = float(np.linalg.norm(p - np.asarray(ref_pos_ned_m, dtype=float)))
    if not math.isfinite(err) or err > env.position_error_m:
        return f"position error {err:.2f} m above {env.position_error_m:g} m"
    return None


# ------------------------------------------------------------------ helpers
class Vehicle:
    def __init__(self):
        self.mav = M.MAVLink(None, 1, 1)

    def pack(self, msg) -> bytes:
        return bytes(msg.pack(self.mav))

    def heartbeat(self, custom_mode: int = 0) -> bytes:
        return self.pack(
            M.MAVLink_heartbeat_message(
                M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 1, custom_mode, 3, 3
            )
        )


def linked(cls):
    link = cls()
    veh = Vehicle()
    link.receive(veh.heartbeat(), 0.0)
    return link, veh


finite = st.floats(-2e3, 2e3, allow_nan=False, width=32)
odd = st.sampled_from([NAN, INF, -INF, 2e6, -2e6, 5e3, 1e30])
value = st.one_of(finite, finite, finite, odd)
quat_part = st.one_of(st.floats(-1.0, 1.0, width=32), st.sampled_from([NAN, INF, 0.0]))
sample = st.tuples(
    st.integers(0, 3_000_000),  # time_usec (back by more than 1 s: a reboot)
    st.sampled_from([M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD]),
    st.sampled_from([M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, 8]),
    st.tuples(value, value, value),
    st.tuples(quat_part, quat_part, quat_part, quat_part),
    st.tuples(value, value, value),
    st.tuples(value, value, value),
    st.integers(0, 2),  # reset_counter
    st.sampled_from([100, 50, -1]),  # quality
    st.booleans(),  # normalize the quaternion
    st.booleans(),  # clean: a good sample (finite, in range, unit, LOCAL_NED, not failed)
)


def _tame(v: tuple) -> tuple:
    return tuple(c if math.isfinite(c) and abs(c) < 1e3 else 0.25 for c in v)


def odometry(veh: Vehicle, s) -> bytes:
    t_us, frame, child, pos, q, vel, rates, reset, quality, unit, clean = s
    if clean:
        frame, quality, unit = M.MAV_FRAME_LOCAL_NED, 100, True
        pos, vel, rates, q = _tame(pos), _tame(vel), _tame(rates), _tame(q)
    if unit:
        n = math.sqrt(sum(c * c for c in q)) if all(map(math.isfinite, q)) else 0.0
        q = tuple(c / n for c in q) if n > 0.1 else (1.0, 0.0, 0.0, 0.0)
    cov = [NAN] + [0.0] * 20
    return veh.pack(
        M.MAVLink_odometry_message(
            t_us, frame, child, *pos, list(q), *vel, *rates, cov, cov, reset, 1, quality
        )
    )


# ------------------------------------------------------------------ the link
@settings(max_examples=300, deadline=None)
@given(st.lists(sample, min_size=1, max_size=12))
def test_odometry_in_floats_is_the_old_path_to_the_bit(samples):
    taken = TAKEN
    new, veh = linked(ClientLink)
    old, _ = linked(OldLink)
    for s in samples:
        data = odometry(veh, s)
        a, b = new.receive(data, 1.0), old.receive(data, 1.0)
        assert len(a) == len(b)
        taken.append(len(a))
        assert new.stats == old.stats
        assert new.odom_us == old.odom_us and new.odom_quality == old.odom_quality
        if old.odom_x is None:
            assert new.odom_x is None
        else:
            assert new.odom_x.dtype == old.odom_x.dtype
            assert new.odom_x.tolist() == old.odom_x.tolist()
            assert new.state()[0] == old.state()[0] == new.state_time()
        assert new.resets.resets == old.resets.resets


TAKEN: list[int] = []  # samples taken in / refused over the examples above


def test_the_odometry_examples_took_samples_in_and_refused_some():
    if not TAKEN:  # run alone: the property first
        test_odometry_in_floats_is_the_old_path_to_the_bit()
    assert TAKEN.count(1) > 50 and TAKEN.count(0) > 50


def test_state_time_is_the_state_s_time_on_both_paths():
    link, veh = linked(ClientLink)
    assert link.state_time() is None and link.state() is None
    link.receive(
        veh.pack(M.MAVLink_attitude_quaternion_message(1500, 1.0, 0.0, 0.0, 0.0, 0, 0, 0)), 0.0
    )
    assert link.state_time() is None
    link.receive(veh.pack(M.MAVLink_local_position_ned_message(1490, 1, 2, 3, 0, 0, 0)), 0.0)
    assert link.state_time() == link.state()[0] == 1.49


def test_the_mode_name_follows_the_heartbeat():
    link, veh = linked(ClientLink)
    assert link.vehicle.mode == "MODE0"
    link.receive(veh.heartbeat(Mode.OFFBOARD.custom_mode), 0.0)
    assert link.vehicle.mode == "OFFBOARD"
    link.receive(veh.heartbeat(Mode.AUTO_LAND.custom_mode), 0.0)
    assert link.vehicle.mode == "AUTO_LAND"
    link.vehicle.custom_mode = Mode.POSCTL.custom_mode  # set by hand, too
    assert link.vehicle.mode == "POSCTL"


# ------------------------------------------------------------------ the flight's figures
commands = st.one_of(
    st.floats(-1e3, 1e3, allow_nan=False),
    st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=3, max_size=3).map(np.array),
    st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=4, max_size=4).map(tuple),
    st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=8, max_size=8).map(np.array),
)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["a", "b"]), commands), max_size=30))
def test_command_jitter_in_floats_is_the_old_sum(steps):
    jit, ref = CommandJitter(), {"last": {}, "sq": {}, "n": {}}
    for kind, v in steps:
        jit.add_values(kind, v)
        old_add_values(ref, kind, v)
    assert jit._sq == ref["sq"] and jit._n == ref["n"]


def test_estimator_problems_follow_the_flags():
    h = VehicleHealth()
    assert h.estimator_problems() == []
    h.estimator_flags = 0
    first = h.estimator_problems()
    assert first and all(p.startswith("no valid") for p in first)
    first.append("mutated by a caller")
    assert "mutated by a caller" not in h.estimator_problems()
    h.estimator_flags = 0xFFFF
    assert h.estimator_problems() != first[:-1]


def test_the_delay_median_is_recomputed_when_a_sample_comes():
    class Ctrl:
        period_s = 0.01

    d = DelayEstimator(Ctrl(), enabled=True)
    assert d.measured() is None
    for k, ms in enumerate([4.0, 30.0, 2.0, 10.0] * 6):
        d.samples_ms.append(ms)
        want = max(0.0, float(np.median(d.samples_ms[-15:]))) / 1e3
        assert d.measured() == want, k


envs = st.builds(
    guard.Envelope,
    need_tilt_deg=st.just(20.0),
    max_tilt_deg=st.floats(5.0, 60.0),
    fence_lo_ned_m=st.tuples(*[st.floats(-20.0, 0.0)] * 3),
    fence_hi_ned_m=st.tuples(*[st.floats(0.0, 20.0)] * 3),
    position_error_m=st.floats(0.1, 5.0),
    telemetry_age_s=st.just(1.0),
)
coord = st.one_of(st.floats(-25.0, 25.0), st.sampled_from([NAN, INF]))


@settings(max_examples=400, deadline=None)
@given(
    envs,
    st.tuples(coord, coord, coord),
    st.tuples(*[st.floats(-1.0, 1.0)] * 4),
    st.one_of(st.none(), st.tuples(*[st.floats(-20.0, 20.0)] * 3).map(np.array)),
)
def test_guard_in_floats_gives_the_old_verdict(env, p, q, ref):
    x = np.array([*p, 0.0, 0.0, 0.0, *q, 0.0, 0.0, 0.0])
    got = guard.breach(env, x, ref, estimator_problems=[])
    assert got == old_breach_tail(env, x, ref)


@settings(max_examples=500, deadline=None)
@given(
    st.tuples(coord, coord, coord),
    st.tuples(*[st.floats(-20.0, 20.0)] * 3),
    st.floats(1e-3, 50.0),
)
def test_within_says_yes_only_where_numpy_s_norm_is_below_the_limit(p, ref, limit):
    r = np.array(ref)
    err = float(np.linalg.norm(np.array(p) - r))
    if guard.within(*p, r, limit):
        assert err < limit
    elif math.isfinite(err):
        assert err >= limit * (1.0 - 1e-6)  # only the rounding band goes to numpy
