"""Flight and campaign plots (PNG, matplotlib; the ``plot`` extra).

``plot_flight(read_csv(path), out_dir, vehicle)`` writes the paper's kinds of figure from one
CSV flight log (``offboard.logs``) or from the columns ``offboard.tlog.read_tlog`` rebuilds
from a ``.tlog``:

- ``path3d.png``: 3-D path against the reference (Figs. 2-3). Drawn East, North, altitude
  (= -down), a right-handed frame with up up, so the picture is not mirrored.
- ``error.png``: tracking error per axis (position - reference, NED) and its norm over the
  mission phase, with the RMSE of each.
- ``effort.png``: the controller's inputs u1..u4 with their bounds as dashed lines (Fig. 4).
  Units follow the log's input convention (see ``input_convention``).
- ``motors.png``: rotor speed commands with the motor limits W_min, W_max (Fig. 5). A
  rates-interface log has no motor column; it shows the normalized thrust and the body-rate
  setpoints (with the measured rates) instead, and its title says so. Columns
  ``out1..4_rad_s`` (the vehicle's SERVO_OUTPUT_RAW, from a tlog) are drawn over the commands.

A log without a reference (a tlog read without its mission: ``ref_*`` all NaN) has no
``error.png``; ``unavailable(columns)`` says why, and ``path3d.png`` shows the flown path alone
with a title that says there is no reference.

Inputs near hover sit far inside their bounds, so effort and motor figures have two columns
when bounds are known: left the full box with the bounds, right the same signal zoomed.

``plot_campaign(csv, png)`` draws a bar chart of RMSE norm per mission and controller (mean
over seeds, whiskers min..max) from ``tools/campaign.py``'s CSV, one panel per disturbance.

matplotlib is imported inside the functions (package works without it) and figures are made
with ``matplotlib.figure.Figure`` on an Agg canvas, never ``pyplot``: no global state, no GUI
backend, nothing to close.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from simbridge.model.vehicle import VehicleParams

FLIGHT_FIGURES = ("path3d", "error", "effort", "motors")
CONVENTIONS = ("wrench", "paper", "rates")
BOUND_STYLE = {"color": "tab:red", "linestyle": "--", "linewidth": 1.0}
REF_COLUMNS = ("ref_n_m", "ref_e_m", "ref_d_m")
REQUIRED = ("t_s", "pos_n_m", "pos_e_m", "pos_d_m", *REF_COLUMNS)
OUT_COLUMNS = ("out1_rad_s", "out2_rad_s", "out3_rad_s", "out4_rad_s")
_CONV_NAME = {
    "wrench": "wrench: T, tau",
    "paper": "the paper's u: T, tau_x/l, tau_y/l, tau_z",
    "rates": "rates interface: T, p, q, r",
}


class PlotError(ValueError):
    """A log or campaign file cannot be plotted; ``str(err)`` is one line."""


# ---------------------------------------------------------------------------- conventions


def is_rates_log(columns: Mapping[str, np.ndarray]) -> bool:
    """A rates-interface log: ``thrust_norm`` has values (and motor columns are empty)."""
    tn = columns.get("thrust_norm")
    return tn is not None and bool(np.any(np.isfinite(tn)))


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


# ---------------------------------------------------------------------------- in-process flights


def columns_from_records(records: Sequence[Any]) -> dict[str, np.ndarray]:
    """The columns ``read_csv`` would give for the CSV ``logs.write_flight_csv`` writes from
    ``flight.records`` (``fly_inprocess(..., keep_records=True)``), without the file."""
    from offboard.logs import COLUMNS, record_row

    rows = [
        record_row(r.t_s, "mission" if r.t_s >= 0 else "takeoff", r.x, r.ref, r.cmd)
        for r in records
    ]
    out: dict[str, np.ndarray] = {}
    for i, name in enumerate(COLUMNS):
        col = [row[i] for row in rows]
        if name in ("phase", "status"):
            out[name] = np.array(col, dtype=str)
        else:
            out[name] = np.array([float(v) if v != "" else np.nan for v in col])
    return out


# ---------------------------------------------------------------------------- helpers


def has_reference(columns: Mapping[str, np.ndarray]) -> bool:
    """Any finite reference position (a tlog read without its mission has none)."""
    return all(c in columns for c in REF_COLUMNS) and any(
        bool(np.any(np.isfinite(columns[c]))) for c in REF_COLUMNS
    )


NO_REFERENCE = (
    "the log has no reference (a .tlog carries none: give the mission flown, "
    "e.g. plot_flight.py --mission NAME, or plot the CSV log)"
)


def unavailable(columns: Mapping[str, np.ndarray]) -> dict[str, str]:
    """Flight figures that cannot be drawn from this log, with the reason."""
    return {} if has_reference(columns) else {"error": NO_REFERENCE}


def _check(columns: Mapping[str, np.ndarray]) -> None:
    missing = [c for c in REQUIRED if c not in columns]
    if missing:
        raise PlotError(f"not a flight log: missing column(s) {', '.join(missing)}")
    if len(columns["t_s"]) == 0:
        raise PlotError("flight log has no rows")


def _mission_mask(columns: Mapping[str, np.ndarray]) -> np.ndarray:
    if "phase" in columns:
        m = np.asarray(columns["phase"]) == "mission"
        if m.any():
            return m
    return np.asarray(columns["t_s"]) >= 0.0


def _time_label(columns: Mapping[str, np.ndarray]) -> str:
    """A tlog read without its mission has no mission time: its clock starts at the first
    OFFBOARD command (phase ``offboard``)."""
    if "phase" in columns and np.any(np.asarray(columns["phase"]) == "offboard"):
        return "time since the first OFFBOARD command (s)"
    return "mission time (s)"


def _length_unit(max_abs_m: float) -> tuple[float, str]:
    """Scale and unit so that errors read as plain numbers."""
    if not math.isfinite(max_abs_m) or max_abs_m >= 2.0:
        return 1.0, "m"
    if max_abs_m >= 0.05:
        return 100.0, "cm"
    return 1000.0, "mm"


def _new_figure(w_in: float, h_in: float) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w_in, h_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _shade_takeoff(ax: Axes, t: np.ndarray, mission: np.ndarray) -> None:
    if (~mission).any() and mission.any():
        t0 = float(np.min(t[mission]))
        if t0 > float(np.min(t)):
            ax.axvspan(float(np.min(t)), t0, color="0.92", zorder=0, lw=0)


@dataclass
class _Row:
    label: str
    unit: str
    y: np.ndarray
    lo: float | None
    hi: float | None
    extra: tuple[tuple[str, np.ndarray, str], ...] = ()  # (label, y, style) overlays
    ref_line: tuple[str, float] | None = None  # (label, y) dotted reference, e.g. hover


def _margin_text(y: np.ndarray, lo: float | None, hi: float | None, unit: str = "") -> str:
    """Closest approach to a bound and the share of steps at one (saturation)."""
    y = y[np.isfinite(y)]
    if len(y) == 0:
        return ""
    parts = []
    span = (hi - lo) if lo is not None and hi is not None else None
    tol = 1e-6 * (span if span else max(1.0, float(np.max(np.abs(y)))))
    margins = []
    if lo is not None:
        margins.append(float(np.min(y - lo)))
    if hi is not None:
        margins.append(float(np.min(hi - y)))
    if margins:
        parts.append(f"min margin {min(margins):.3g} {unit}".rstrip())
        at = np.zeros(len(y), dtype=bool)
        if lo is not None:
            at |= y <= lo + tol
        if hi is not None:
            at |= y >= hi - tol
        parts.append(f"at bound {100.0 * at.mean():.1f} %")
    return " · ".join(parts)


def _padded(lo: float, hi: float, frac: float = 0.06) -> tuple[float, float]:
    span = hi - lo
    pad = frac * (span if span > 0 else max(abs(hi), 1e-9))
    return lo - pad, hi + pad


def _bounded_figure(
    t: np.ndarray,
    mission: np.ndarray,
    rows: Sequence[_Row],
    title: str,
    xlabel: str = "mission time (s)",
) -> Figure:
    """One row per signal; with any bound known, a left column against the bounds and a
    right column zoomed on the signal over the mission phase (the take-off, shaded, may
    leave that scale)."""
    with_bounds = any(r.lo is not None or r.hi is not None for r in rows)
    ncols = 2 if with_bounds else 1
    fig = _new_figure(11.0 if with_bounds else 8.0, 1.9 * len(rows) + 0.8)
    axes = fig.subplots(len(rows), ncols, sharex="col", squeeze=False)
    for i, r in enumerate(rows):
        for j in range(ncols):
            ax = axes[i, j]
            _shade_takeoff(ax, t, mission)
            ax.plot(t, r.y, drawstyle="steps-post", lw=1.0, color="tab:blue", label=r.label)
            for k, (lab, y2, style) in enumerate(r.extra):
                ax.plot(t, y2, style, lw=0.9, color=f"C{k + 1}", label=lab)
            if r.ref_line is not None:
                ax.axhline(r.ref_line[1], color="0.4", linestyle=":", lw=1.0, label=r.ref_line[0])
            ax.grid(True, alpha=0.3)
            if j == 0:
                ax.set_ylabel(f"{r.label} ({r.unit})", fontsize=9)
            if i == len(rows) - 1:
                ax.set_xlabel(xlabel)
        if with_bounds:
            ax = axes[i, 0]
            for b, name in ((r.lo, "lower"), (r.hi, "upper")):
                if b is not None:
                    ax.axhline(b, **BOUND_STYLE, label=f"{name} bound {b:.4g}", gid=f"bound:{name}")
            ys = r.y[np.isfinite(r.y)]
            vals = [v for v in (r.lo, r.hi) if v is not None]
            vals += [float(ys.min()), float(ys.max())] if len(ys) else []
            ax.set_ylim(*_padded(min(vals), max(vals)))
            txt = _margin_text(r.y, r.lo, r.hi, "" if r.unit == "0..1" else r.unit)
            if txt:
                ax.set_title(txt, loc="right", fontsize=7.5, color="0.3")
            # zoom: the mission phase's range (the take-off transient would set the scale)
            zm = r.y[mission & np.isfinite(r.y)]
            for _, y2, _ in r.extra:
                y2m = np.asarray(y2)[mission]
                zm = np.concatenate([zm, y2m[np.isfinite(y2m)]])
            if len(zm):
                axes[i, 1].set_ylim(*_padded(float(zm.min()), float(zm.max()), 0.1))
        if r.extra or r.ref_line is not None:
            axes[i, ncols - 1].legend(fontsize=7, loc="upper right")
    if with_bounds:
        axes[0, 0].set_title("against bounds (dashed)", loc="left", fontsize=9)
        axes[0, 1].set_title("zoom on the mission phase", loc="left", fontsize=9)
    if with_bounds and mission.any() and np.ptp(t[mission]) > 0:
        axes[0, 1].set_xlim(float(np.min(t[mission])), float(np.max(t[mission])))
    if (~mission).any() and mission.any():
        t_to = 0.5 * (float(np.min(t)) + float(np.min(t[mission])))
        axes[0, 0].text(
            t_to,
            0.72,
            "take-off",
            transform=axes[0, 0].get_xaxis_transform(),
            rotation=90,
            ha="center",
            va="center",
            fontsize=7,
            color="0.35",
        )
    fig.suptitle(title, fontsize=11)
    return fig


# ---------------------------------------------------------------------------- flight figures


def path_figure(columns: Mapping[str, np.ndarray], title: str = "") -> Figure:
    """3-D path (solid) against the reference (dashed); take-off dotted."""
    _check(columns)
    fig = _new_figure(7.5, 6.5)
    ax = fig.add_subplot(projection="3d")
    m = _mission_mask(columns)
    e, n, up = columns["pos_e_m"], columns["pos_n_m"], -columns["pos_d_m"]
    re, rn, rup = columns["ref_e_m"], columns["ref_n_m"], -columns["ref_d_m"]
    with_ref = has_reference(columns)
    if with_ref:
        # the reference wide and pale underneath, so a path within millimetres still shows both
        ax.plot(re[m], rn[m], rup[m], color="tab:red", lw=4.0, alpha=0.3, label="reference")
    offb = _time_label(columns) != "mission time (s)"
    ax.plot(
        e[m],
        n[m],
        up[m],
        color="tab:blue",
        lw=1.1,
        label="flown (OFFBOARD)" if offb else "flown (mission)",
    )
    if (~m).any():
        ax.plot(e[~m], n[~m], up[~m], ":", color="0.5", lw=1.0, label="take-off")
    if m.any():
        i0, i1 = np.nonzero(m)[0][[0, -1]]
        ax.scatter(
            [e[i0]],
            [n[i0]],
            [up[i0]],
            color="tab:green",
            s=25,
            label="first command" if offb else "mission start",
        )
        ax.scatter([e[i1]], [n[i1]], [up[i1]], color="black", marker="x", s=30, label="end")
    ax.set_xlabel("East (m)")
    ax.set_ylabel("North (m)")
    ax.set_zlabel("altitude (m)")
    # equal scale on the horizontal axes, so a circle looks like one
    xs = np.concatenate([e, re])
    ys = np.concatenate([n, rn])
    xs, ys = xs[np.isfinite(xs)], ys[np.isfinite(ys)]
    if len(xs) and len(ys):
        half = 0.5 * max(np.ptp(xs), np.ptp(ys), 0.5) * 1.05
        cx, cy = 0.5 * (xs.max() + xs.min()), 0.5 * (ys.max() + ys.min())
        ax.set_xlim(cx - half, cx + half)
        ax.set_ylim(cy - half, cy + half)
    zs = np.concatenate([up, rup])
    zs = zs[np.isfinite(zs)]
    if len(zs):
        ax.set_zlim(min(0.0, float(zs.min())), float(zs.max()) + 0.1 * max(np.ptp(zs), 0.5))
    ax.legend(fontsize=8, loc="upper left")
    ax.view_init(elev=25, azim=-60)
    if not with_ref:
        title = f"{title or '3-D path'}\nno reference in the log: flown path only"
    fig.suptitle(title or "3-D path", fontsize=11)
    return fig


def error_figure(columns: Mapping[str, np.ndarray], title: str = "") -> Figure:
    """Position - reference per NED axis and the norm, over the mission phase, with RMSE.
    Raises ``PlotError`` for a log without a reference."""
    _check(columns)
    if not has_reference(columns):
        raise PlotError(f"error figure: {NO_REFERENCE}")
    m = _mission_mask(columns)
    t = columns["t_s"][m]
    err = np.stack([columns[f"pos_{a}_m"][m] - columns[f"ref_{a}_m"][m] for a in "ned"])
    norm = np.linalg.norm(err, axis=0)
    scale, unit = _length_unit(float(np.nanmax(np.abs(norm))) if len(norm) else 0.0)
    fig = _new_figure(8.0, 7.0)
    axes = fig.subplots(4, 1, sharex=True, squeeze=False)[:, 0]
    names = ("e_N (north)", "e_E (east)", "e_D (down +)", "|e|")
    for ax, y, name in zip(axes, [*err, norm], names, strict=True):
        rmse = float(np.sqrt(np.nanmean(y**2))) if len(y) else float("nan")
        ax.plot(t, y * scale, lw=1.0, color="tab:blue" if name != "|e|" else "black")
        ax.axhline(0.0, color="0.5", lw=0.6)
        ax.set_ylabel(f"{name} ({unit})", fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.set_title(
            f"RMSE {rmse * scale:.3g} {unit}, max {np.nanmax(np.abs(y)) * scale:.3g} {unit}"
            if len(y)
            else "",
            loc="right",
            fontsize=8,
            color="0.25",
        )
    axes[-1].set_xlabel("mission time (s)")
    fig.suptitle(title or "tracking error (position - reference, NED)", fontsize=11)
    return fig


def effort_figure(columns: Mapping[str, np.ndarray], spec: InputSpec, title: str = "") -> Figure:
    """u1..u4 (zero-order held, as applied) with the bounds of ``spec``."""
    _check(columns)
    rows = [
        _Row(
            spec.labels[i],
            spec.units[i],
            np.asarray(columns[f"u{i + 1}"], dtype=float),
            spec.lower[i],
            spec.upper[i],
        )
        for i in range(4)
    ]
    return _bounded_figure(
        columns["t_s"],
        _mission_mask(columns),
        rows,
        title or f"control effort u1..u4 ({_CONV_NAME[spec.convention]})",
        xlabel=_time_label(columns),
    )


def motors_figure(
    columns: Mapping[str, np.ndarray],
    vehicle: VehicleParams | None = None,
    title: str = "",
    *,
    rate_limit_rad_s: float | None = None,
    thrust_min: float = 0.0,
) -> Figure:
    """Rotor speed commands with W_min, W_max; rates logs: thrust_norm and rate setpoints."""
    _check(columns)
    t, m = columns["t_s"], _mission_mask(columns)
    motor_cols = [f"motor{i}_rad_s" for i in range(1, 5)]
    has_motors = all(c in columns for c in motor_cols) and any(
        np.any(np.isfinite(columns[c])) for c in motor_cols
    )
    if has_motors:
        lo = vehicle.omega_min_rad_s if vehicle is not None else None
        hi = vehicle.omega_max_rad_s if vehicle is not None else None
        hover = ("hover", vehicle.hover_omega_rad_s) if vehicle is not None else None
        rows = []
        for i, c in enumerate(motor_cols, start=1):
            out = columns.get(OUT_COLUMNS[i - 1])
            extra = (
                ((f"W{i} vehicle output (SERVO_OUTPUT_RAW)", np.asarray(out, dtype=float), "-"),)
                if out is not None and np.any(np.isfinite(out))
                else ()
            )
            rows.append(
                _Row(
                    f"W{i}",
                    "rad/s",
                    np.asarray(columns[c], dtype=float),
                    lo,
                    hi,
                    extra=extra,
                    ref_line=hover,
                )
            )
        return _bounded_figure(
            t, m, rows, title or "motor angular velocity commands", xlabel=_time_label(columns)
        )
    if not is_rates_log(columns):
        raise PlotError("log has neither motor commands nor thrust_norm")
    hover_n = ("hover", vehicle.hover_thrust_normalized) if vehicle is not None else None
    rows = [
        _Row(
            "thrust_norm",
            "0..1",
            np.asarray(columns["thrust_norm"], dtype=float),
            thrust_min,
            1.0,
            ref_line=hover_n,
        )
    ]
    for ax_name, sp, meas in (
        ("p", "rate_sp_p", "p_rad_s"),
        ("q", "rate_sp_q", "q_rad_s"),
        ("r", "rate_sp_r", "r_rad_s"),
    ):
        extra = ((f"{ax_name} measured", columns[meas], "-"),) if meas in columns else ()
        rl = rate_limit_rad_s
        rows.append(
            _Row(
                f"{ax_name} setpoint",
                "rad/s",
                np.asarray(columns[sp], dtype=float),
                -rl if rl is not None else None,
                rl,
                extra=extra,
            )
        )
    return _bounded_figure(
        t,
        m,
        rows,
        title or "rates interface: no motor commands in the log; thrust and body-rate setpoints",
        xlabel=_time_label(columns),
    )


def flight_figures(
    columns: Mapping[str, np.ndarray],
    vehicle: VehicleParams | None = None,
    title: str = "",
    *,
    convention: str | None = None,
    rate_limit_rad_s: float | None = None,
    thrust_min: float = 0.0,
) -> dict[str, Figure]:
    """The flight figures by name (``FLIGHT_FIGURES``, less ``unavailable(columns)``), unsaved."""
    _check(columns)
    conv = convention or input_convention(columns, vehicle)
    spec = input_spec(conv, vehicle, rate_limit_rad_s=rate_limit_rad_s, thrust_min=thrust_min)
    pre = f"{title}: " if title else ""
    m = _mission_mask(columns)
    rates_title = "rates interface: no motor commands in the log; thrust and body-rate setpoints"
    figs: dict[str, Figure] = {}
    if has_reference(columns):
        err = np.stack([columns[f"pos_{a}_m"][m] - columns[f"ref_{a}_m"][m] for a in "ned"])
        rmse = float(np.sqrt(np.nanmean(np.sum(err**2, axis=0)))) if err.shape[1] else float("nan")
        s, u = _length_unit(rmse * 3)
        figs["path3d"] = path_figure(
            columns, f"{pre}3-D path vs reference (RMSE |e| {rmse * s:.3g} {u})"
        )
        figs["error"] = error_figure(columns, f"{pre}tracking error (position - reference, NED)")
    else:
        figs["path3d"] = path_figure(columns, f"{pre}3-D path")
    return figs | {
        "effort": effort_figure(columns, spec, f"{pre}control effort u1..u4 ({_CONV_NAME[conv]})"),
        "motors": motors_figure(
            columns,
            vehicle,
            f"{pre}{rates_title}" if conv == "rates" else f"{pre}motor angular velocity commands",
            rate_limit_rad_s=rate_limit_rad_s,
            thrust_min=thrust_min,
        ),
    }


def plot_flight(
    columns: Mapping[str, np.ndarray],
    out_dir: Path,
    vehicle: VehicleParams | None = None,
    title: str = "",
    *,
    convention: str | None = None,
    rate_limit_rad_s: float | None = None,
    thrust_min: float = 0.0,
    dpi: int = 100,
) -> list[Path]:
    """Write path3d.png, error.png, effort.png, motors.png into ``out_dir``; their paths
    (without error.png for a log with no reference: see ``unavailable``).

    ``columns`` as from ``offboard.logs.read_csv``. Without ``vehicle`` no bounds are drawn.
    ``convention`` overrides ``input_convention`` (``"paper"`` for the paper's controller);
    ``rate_limit_rad_s`` and ``thrust_min`` are the rates-interface limits of the controller
    (``TrackingMPC.rate_lim``, ``.thr_min``). Raises ``PlotError`` for a file that is not a log.
    """
    figs = flight_figures(
        columns,
        vehicle,
        title,
        convention=convention,
        rate_limit_rad_s=rate_limit_rad_s,
        thrust_min=thrust_min,
    )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in FLIGHT_FIGURES:
        if name not in figs:
            continue
        p = out / f"{name}.png"
        figs[name].savefig(p, dpi=dpi)
        paths.append(p)
    return paths


# ---------------------------------------------------------------------------- campaign


def read_campaign(csv_path: Path) -> list[dict[str, str]]:
    """Rows of a campaign CSV as strings; checks the columns the bar chart needs."""
    path = Path(csv_path)
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except OSError as e:
        raise PlotError(f"{path.name}: cannot read: {e.strerror}") from None
    except (UnicodeDecodeError, csv.Error) as e:
        raise PlotError(f"{path.name}: not a CSV file ({e})") from None
    if not rows:
        raise PlotError(f"{path.name}: no rows")
    missing = [c for c in ("mission", "controller", "rmse_m.norm") if c not in rows[0]]
    if missing:
        raise PlotError(f"{path.name}: not a campaign CSV: missing column(s) {', '.join(missing)}")
    return rows


@dataclass(frozen=True)
class BarGroup:
    """RMSE norm (m) of one (disturbance, mission, controller) over its completed runs."""

    disturbance: str
    mission: str
    controller: str
    runs: int
    completed: int
    mean_m: float
    min_m: float
    max_m: float


def _done(row: Mapping[str, Any]) -> bool:
    v = str(row.get("completed", "True")).strip()
    return v in ("True", "true", "1", "")


def campaign_groups(rows: Sequence[Mapping[str, Any]]) -> list[BarGroup]:
    """Mean/min/max RMSE norm per (disturbance, mission, controller), over the completed runs
    (an aborted run's RMSE covers only part of the window, as in tools/campaign.py), in order
    of first appearance."""
    acc: dict[tuple[str, str, str], list[tuple[bool, float]]] = {}
    for r in rows:
        key = (str(r.get("disturbance", "") or ""), str(r["mission"]), str(r["controller"]))
        try:
            v = float(r["rmse_m.norm"])
        except (TypeError, ValueError):
            v = float("nan")
        acc.setdefault(key, []).append((_done(r), v))
    out = []
    for (d, m, c), runs in acc.items():
        vals = np.array([v for ok, v in runs if ok and math.isfinite(v)])
        if len(vals):
            out.append(
                BarGroup(
                    d,
                    m,
                    c,
                    len(runs),
                    len(vals),
                    float(vals.mean()),
                    float(vals.min()),
                    float(vals.max()),
                )
            )
        else:
            nan = float("nan")
            out.append(BarGroup(d, m, c, len(runs), 0, nan, nan, nan))
    return out


def _fmt_mm(v: float) -> str:
    return f"{v:.0f}" if abs(v) >= 100 else f"{v:.3g}"


def _unique(seq: Sequence[str]) -> list[str]:
    return list(dict.fromkeys(seq))


def campaign_figure(rows: Sequence[Mapping[str, Any]], title: str = "") -> Figure:
    """Grouped bars: missions on x, one bar per controller, one panel per disturbance."""
    groups = campaign_groups(rows)
    dists = _unique([g.disturbance for g in groups])
    missions = _unique([g.mission for g in groups])
    ctrls = _unique([g.controller for g in groups])
    means = np.array([g.mean_m for g in groups])
    finite = means[np.isfinite(means) & (means > 0)]
    log = bool(len(finite) and finite.max() / finite.min() > 30.0)  # orders of magnitude apart
    panel_w = max(3.5, 1.0 + 0.9 * len(missions) * len(ctrls))
    fig = _new_figure(min(18.0, panel_w * len(dists) + 0.8), 4.6)
    axes = fig.subplots(1, len(dists), squeeze=False, sharey=True)[0]
    width = 0.8 / max(1, len(ctrls))
    colors = [f"C{i}" for i in range(len(ctrls))]
    by = {(g.disturbance, g.mission, g.controller): g for g in groups}
    for ax, d in zip(axes, dists, strict=True):
        for ci, c in enumerate(ctrls):
            xs, hs, lo, hi, labels = [], [], [], [], []
            for mi, m in enumerate(missions):
                g = by.get((d, m, c))
                if g is None:
                    continue
                x = mi + (ci - (len(ctrls) - 1) / 2) * width
                if g.completed == 0:
                    ax.text(
                        x,
                        0.02,
                        "aborted",
                        transform=ax.get_xaxis_transform(),
                        rotation=90,
                        ha="center",
                        va="bottom",
                        fontsize=7,
                        color="tab:red",
                    )
                    continue
                xs.append(x)
                hs.append(g.mean_m * 1e3)
                # identical runs: the mean can round below the min by an ulp
                lo.append(max(0.0, (g.mean_m - g.min_m) * 1e3))
                hi.append(max(0.0, (g.max_m - g.mean_m) * 1e3))
                labels.append(
                    _fmt_mm(g.mean_m * 1e3)
                    + ("" if g.completed == g.runs else f"\n{g.completed}/{g.runs}")
                )
            if xs:
                bars = ax.bar(
                    xs,
                    hs,
                    width * 0.95,
                    color=colors[ci],
                    label=c,
                    yerr=[lo, hi] if any(v > 0 for v in lo + hi) else None,
                    capsize=2,
                    error_kw={"lw": 0.8},
                )
                ax.bar_label(bars, labels=labels, fontsize=7, padding=2)
            else:
                ax.bar([], [], color=colors[ci], label=c)
        ax.set_xticks(range(len(missions)), missions)
        ax.set_title(f"disturbance: {d}" if d else "", fontsize=10)
        ax.grid(True, axis="y", alpha=0.3)
        if log:
            ax.set_yscale("log")
        else:
            ax.set_ylim(bottom=0.0)
            ax.margins(y=0.15)
    axes[0].set_ylabel("RMSE |e| (mm)" + (", log scale" if log else ""))
    axes[0].legend(title="controller", fontsize=8, title_fontsize=8)
    fig.suptitle(
        title or "position RMSE per mission and controller (mean over seeds, bars min..max)",
        fontsize=10,
    )
    return fig


def plot_campaign(csv_path: Path, out_png: Path, *, title: str = "", dpi: int = 100) -> Path:
    """Bar chart of ``rmse_m.norm`` from a ``tools/campaign.py`` CSV; returns ``out_png``.
    Raises ``PlotError`` for a file that is not such a CSV."""
    fig = campaign_figure(read_campaign(Path(csv_path)), title)
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    return out
