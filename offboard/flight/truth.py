"""Truth versus estimate: the tracking error against the TRUE state, and the jitter of the
commands, for the report (``rmse_truth_m``, ``command_jitter``).

The controller never sees the truth: it flies on the estimate (over MAVLink the vehicle's
ODOMETRY; in-process the plant state through the same sensor model as simbridge's,
``simbridge.sensors``). The truth only measures:

- Over MAVLink it is the simulator's ground truth, HIL_STATE_QUATERNION (PX4 SITL's, from
  ``simbridge --groundtruth`` or asked for with SET_MESSAGE_INTERVAL): position in lat/lon
  degE7 and altitude mm AMSL, turned back into local NED with HOME_POSITION (which gives the
  same point in both frames) by the inverse of the vehicle's flat-earth projection. The
  message's units quantize the position (1e-7 deg is 11.1 mm north and 7.5 mm east at the
  SITL home, 1 mm altitude): uniform errors of 3.2 / 2.2 / 0.3 mm rms, about 3.9 mm rms of
  the norm, a floor under ``rmse_truth_m`` over MAVLink that the in-process truth (exact)
  does not have.
- ``rmse_truth_m`` is sampled at the tracking log's instants (the estimate's stamps, vehicle
  time), the truth interpolated linearly between its samples (in lockstep at the loop rate
  they coincide with the estimate's stamps: no interpolation), per axis and of the norm, as
  ``rmse_m``.
- ``command_jitter``: the RMS of the step-to-step change of the command over the mission's
  control steps (per component, pooled): rotor speed rad/s for ``motors``; normalized
  thrust and body rates rad/s for ``rates``. Noise in the state the controller sees shows
  here first: the motors feel it as heat and wear, the airframe as vibration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from offboard.report import AXES, FlightLog

EARTH_R_M = 6378137.0  # simbridge.autopilot.messages.geo's flat-earth radius (WGS-84 a)
MAX_TRUTH_SAMPLES = 2_000_000  # a day at 20 Hz: beyond it the oldest go


@dataclass(frozen=True)
class Home:
    """HOME_POSITION: the same point as lat/lon degE7, alt mm AMSL and local NED m."""

    lat_e7: int
    lon_e7: int
    alt_mm: int
    ned_m: tuple[float, float, float]

    def origin_deg(self) -> tuple[float, float, float]:
        """Lat, lon (deg) and altitude (m AMSL) of the local frame's origin."""
        n, e, d = self.ned_m
        lat0 = self.lat_e7 * 1e-7 - math.degrees(n / EARTH_R_M)
        lon0 = self.lon_e7 * 1e-7 - math.degrees(e / (EARTH_R_M * math.cos(math.radians(lat0))))
        return lat0, lon0, self.alt_mm * 1e-3 + d


def local_ned(home: Home, lat_e7, lon_e7, alt_mm) -> np.ndarray:
    """Local NED positions (n x 3) of lat/lon degE7 and altitude mm AMSL (arrays)."""
    lat0, lon0, alt0 = home.origin_deg()
    lat = np.asarray(lat_e7, dtype=float) * 1e-7
    lon = np.asarray(lon_e7, dtype=float) * 1e-7
    alt = np.asarray(alt_mm, dtype=float) * 1e-3
    n = np.radians(lat - lat0) * EARTH_R_M
    e = np.radians(lon - lon0) * EARTH_R_M * math.cos(math.radians(lat0))
    return np.stack([n, e, alt0 - alt], axis=1)


@dataclass
class TruthTrack:
    """Truth samples in vehicle time: ``t_s`` and NED ``pos`` (m), either given directly
    (in-process: the plant) or from HIL_STATE_QUATERNION's geodetic position (``add_geo``,
    turned into NED by ``positions`` once HOME_POSITION is known)."""

    t_s: list = field(default_factory=list)
    pos: list = field(default_factory=list)  # NED m (direct samples)
    geo: list = field(default_factory=list)  # (lat_e7, lon_e7, alt_mm) (MAVLink samples)

    def add(self, t_s: float, pos_ned_m) -> None:
        self.t_s.append(float(t_s))
        self.pos.append(np.array(pos_ned_m[:3], dtype=float))

    def add_geo(self, t_s: float, lat_e7: int, lon_e7: int, alt_mm: int) -> None:
        if len(self.t_s) >= MAX_TRUTH_SAMPLES:
            del self.t_s[0], self.geo[0]
        self.t_s.append(float(t_s))
        self.geo.append((lat_e7, lon_e7, alt_mm))

    def __len__(self) -> int:
        return len(self.t_s)

    def positions(self, home: Home | None) -> np.ndarray | None:
        """(n x 3) NED; None for geodetic samples without a home."""
        if self.geo:
            if home is None:
                return None
            g = np.array(self.geo, dtype=float)
            return local_ned(home, g[:, 0], g[:, 1], g[:, 2])
        return np.array(self.pos, dtype=float).reshape(-1, 3)


def rmse_truth(
    log: FlightLog, t_mission0_s: float, t_s, pos: np.ndarray
) -> dict[str, float] | None:
    """RMSE (per axis and of the norm) of the truth against the log's reference, at the log's
    instants within the truth's span; None when no log sample has truth."""
    t_truth = np.asarray(t_s, dtype=float)
    if len(t_truth) == 0 or len(log.t) == 0:
        return None
    order = np.argsort(t_truth, kind="stable")
    t_truth, pos = t_truth[order], np.asarray(pos)[order]
    t_log = np.asarray(log.t, dtype=float) + t_mission0_s
    keep = (t_log >= t_truth[0] - 1e-9) & (t_log <= t_truth[-1] + 1e-9)
    if not keep.any():
        return None
    tk = np.clip(t_log[keep], t_truth[0], t_truth[-1])
    P = np.stack([np.interp(tk, t_truth, pos[:, i]) for i in range(3)], axis=1)
    R = np.array(log.ref).reshape(-1, 3)[keep]
    E = P - R
    rmse = np.sqrt(np.mean(E**2, axis=0))
    norm = float(np.sqrt(np.mean(np.sum(E**2, axis=1))))
    return {**{a: float(rmse[i]) for i, a in enumerate(AXES)}, "norm": norm}


class CommandJitter:
    """The RMS of the step-to-step change of the commands given to ``add`` (one per control
    step, in order), per kind of command, over all its components."""

    def __init__(self) -> None:
        self._last: dict[str, tuple[float, ...]] = {}
        self._sq: dict[str, float] = {}
        self._n: dict[str, int] = {}

    def add_values(self, kind: str, values) -> None:
        # once per control step, on plain floats: the sum of squares in np.sum's order for a
        # few elements (from 0.0, one after the other), so the figures are what they were
        if isinstance(values, float):
            v: tuple[float, ...] = (values,)
        else:
            v = tuple(np.asarray(values, dtype=float).ravel().tolist())
        last = self._last.get(kind)
        if last is not None and len(last) == len(v):
            if len(v) < 8:  # numpy adds fewer than 8 elements in order (pairwise from 8 on)
                sq = 0.0
                for a, b in zip(v, last):
                    d = a - b
                    sq += d * d
            else:
                d = np.subtract(v, last)
                sq = float(np.sum(d * d))
            self._sq[kind] = self._sq.get(kind, 0.0) + sq
            self._n[kind] = self._n.get(kind, 0) + len(v)
        self._last[kind] = v

    def add(self, cmd) -> None:
        """A controller ``Command``: whatever of rotor speeds, thrust and body rates it has."""
        if cmd.omega_cmd_rad_s is not None:
            self.add_values("rotor_speed_rad_s", cmd.omega_cmd_rad_s)
        if cmd.thrust_norm is not None:
            self.add_values("thrust_norm", cmd.thrust_norm)
        if cmd.rates_frd_rad_s is not None:
            self.add_values("rates_rad_s", cmd.rates_frd_rad_s)

    def figures(self) -> dict[str, float]:
        return {k: math.sqrt(self._sq[k] / self._n[k]) for k in sorted(self._n) if self._n[k]}


def truth_section(
    log: FlightLog,
    t_mission0_s: float,
    track: TruthTrack,
    jitter: CommandJitter,
    home: Home | None = None,
) -> dict:
    """The report's truth keys: ``rmse_truth_m`` (absent without truth in the window) and
    ``command_jitter``."""
    out: dict = {}
    pos = track.positions(home)
    if pos is not None and math.isfinite(t_mission0_s):
        r = rmse_truth(log, t_mission0_s, track.t_s, pos)
        if r is not None:
            out["rmse_truth_m"] = r
    out["command_jitter"] = jitter.figures()
    return out
