"""What a log's inputs u1..u4 are and their bounds, in the three conventions.

``wrench`` (T N, tau N m; the tracking controller), ``paper`` (T, tau_x/l, tau_y/l N, tau_z N m;
the paper's eq. (8) scaling) and ``rates`` (T N, p, q, r rad/s; the rates interface).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .columns import is_rates_log

if TYPE_CHECKING:
    from simbridge.model.vehicle import VehicleParams

CONVENTIONS = ("wrench", "paper", "rates")
_CONV_NAME = {
    "wrench": "wrench: T, tau",
    "paper": "the paper's u: T, tau_x/l, tau_y/l, tau_z",
    "rates": "rates interface: T, p, q, r",
}


def input_convention(
    columns: Mapping[str, np.ndarray], vehicle: VehicleParams | None = None
) -> str:
    """What the log's u1..u4 are: ``rates`` (T N, p, q, r rad/s), ``wrench``
    (T N, tau_x, tau_y, tau_z N m; the tracking controller) or ``paper`` (T, tau_x/l, tau_y/l
    N, tau_z N m; the paper's eq. (8) scaling).

    Wrench and paper differ only by the arm length on u2, u3. The log does not name its
    controller, so with a vehicle this checks which one the motor commands reproduce through
    the mixer (wrench = G W^2); without one it assumes ``wrench``.
    """
    if is_rates_log(columns):
        return "rates"
    if vehicle is None or "motor1_rad_s" not in columns:
        return "wrench"
    w = np.stack([columns[f"motor{i}_rad_s"] for i in range(1, 5)])
    u = np.stack([columns[f"u{i}"] for i in range(1, 5)])
    ok = np.all(np.isfinite(w), axis=0) & np.all(np.isfinite(u), axis=0)
    if not ok.any():
        return "wrench"
    tau = (vehicle.mixer @ w[:, ok] ** 2)[1:3]
    l_m = vehicle.arm_length_m
    # clipped motor commands disagree with both; the median ignores those steps
    r_wrench = float(np.median(np.abs(tau - u[1:3, ok])))
    r_paper = float(np.median(np.abs(tau / l_m - u[1:3, ok]) * l_m))
    return "paper" if r_paper < r_wrench else "wrench"


@dataclass(frozen=True)
class InputSpec:
    """Labels, units and bounds (None: unknown) of u1..u4 for one convention."""

    convention: str
    labels: tuple[str, str, str, str]
    units: tuple[str, str, str, str]
    lower: tuple[float | None, ...]
    upper: tuple[float | None, ...]


def input_spec(
    convention: str,
    vehicle: VehicleParams | None = None,
    *,
    rate_limit_rad_s: float | None = None,
    thrust_min: float = 0.0,
) -> InputSpec:
    """Bounds from ``vehicle.wrench_bounds()`` (the box of eqs. (22)-(24); /l on u2, u3 for
    ``paper``); for ``rates`` thrust in [thrust_min, 1] x T_max and rates within
    +-``rate_limit_rad_s`` (the controller's config; unknown if None)."""
    none4: tuple[float | None, ...] = (None, None, None, None)
    if convention == "rates":
        lo, hi = list(none4), list(none4)
        if vehicle is not None:
            lo[0], hi[0] = thrust_min * vehicle.max_thrust_N, vehicle.max_thrust_N
        if rate_limit_rad_s is not None:
            for i in (1, 2, 3):
                lo[i], hi[i] = -rate_limit_rad_s, rate_limit_rad_s
        return InputSpec(
            "rates",
            ("u1 = T", "u2 = p", "u3 = q", "u4 = r"),
            ("N", "rad/s", "rad/s", "rad/s"),
            tuple(lo),
            tuple(hi),
        )
    if convention == "wrench":
        labels = ("u1 = T", "u2 = tau_x", "u3 = tau_y", "u4 = tau_z")
        units = ("N", "N m", "N m", "N m")
    elif convention == "paper":
        labels = ("u1 = T", "u2 = tau_x / l", "u3 = tau_y / l", "u4 = tau_z")
        units = ("N", "N", "N", "N m")
    else:
        raise ValueError(f"convention: must be one of {', '.join(CONVENTIONS)}, got {convention!r}")
    if vehicle is None:
        return InputSpec(convention, labels, units, none4, none4)
    lo_a, hi_a = (np.array(b, dtype=float) for b in vehicle.wrench_bounds())
    if convention == "paper":
        lo_a[1:3] /= vehicle.arm_length_m
        hi_a[1:3] /= vehicle.arm_length_m
    return InputSpec(
        convention, labels, units, tuple(float(v) for v in lo_a), tuple(float(v) for v in hi_a)
    )
