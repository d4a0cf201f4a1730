"""The live terminal dashboard's view: pure functions of a ``Snapshot``.

- ``render(snapshot) -> rich Renderable``: panels for the vehicle (mode, armed, status,
  failsafe), the link (message rate per stream, packets lost, heartbeat age), the mission
  (name, controller, progress), position and reference with the error per axis (NED), the
  attitude (quaternion w, x, y, z body FRD -> NED, and ZYX roll/pitch/yaw), the command
  (thrust and body rates, or motor commands), motor speeds as bars against their limits, MPC
  solve time (now, median, p99) with a sparkline, and the disturbance estimate.
- ``render_line(snapshot) -> str``: one plain ``key=value`` line for a log that is not a TTY.
- ``DashboardRate``: says when to redraw (at most 10 Hz of wall clock); it never sleeps, so
  the control loop calls it every step and only pays for a render when it says so.

Nothing here reads a socket, a clock (except ``DashboardRate``'s injectable one) or prints;
the caller builds snapshots (``from_control`` for an in-process flight) and owns the
``rich.live.Live``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from typing import Any

import numpy as np
from rich import box
from rich.console import Group, RenderableType
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

Vec3 = tuple[float, float, float]

SPARK = "▁▂▃▄▅▆▇█"
BAR_FULL, BAR_EMPTY = "█", "░"
BAR_PARTIAL = " ▏▎▍▌▋▊▉"  # eighths, for a bar that does not end on a cell boundary
MAX_HZ = 10.0  # the issue's refresh cap: redraws never compete with a 100 Hz control loop
# MAVLink heartbeats come at 1 Hz: past 1.5 s one is missing; PX4's GCS link-loss
# failsafe (COM_DL_LOSS_T) is seconds more, so 3 s is a link about to be declared lost.
HB_WARN_S, HB_LOST_S = 1.5, 3.0
MISSING = "—"


@dataclass(frozen=True)
class Snapshot:
    """Everything the dashboard shows at one instant; any field may be unknown (None/empty).

    Frames and units as in the names: world NED, body FRD, quaternion (w, x, y, z) body ->
    NED. ``motor_speeds`` are in ``motor_unit`` against ``motor_limits`` (rad/s for the
    simulator; a real PX4 may only give normalized outputs 0..1).
    """

    # vehicle state (HEARTBEAT / SYS_STATUS)
    mode: str = "UNKNOWN"
    armed: bool = False
    system_status: str = "UNINIT"
    failsafe: str = ""  # "" = no failsafe active
    # link health
    stream_rates_hz: Mapping[str, float] = field(default_factory=dict)
    packets_lost: int = 0
    heartbeat_age_s: float | None = None  # None: no MAVLink link (in-process flight)
    # tracking
    t_s: float = 0.0  # mission time (negative during take-off)
    pos_ned_m: Vec3 | None = None
    ref_ned_m: Vec3 | None = None
    quat_wxyz: tuple[float, float, float, float] | None = None
    # command
    thrust_cmd_N: float | None = None
    thrust_cmd_norm: float | None = None  # rates interface: collective thrust 0..1
    rates_cmd_frd_rad_s: Vec3 | None = None
    motor_cmd_rad_s: tuple[float, ...] | None = None
    # motors
    motor_speeds: tuple[float, ...] | None = None
    motor_limits: tuple[float, float] = (0.0, 1.0)
    motor_unit: str = "rad/s"
    # MPC
    solve_ms: float | None = None
    solve_ms_median: float | None = None
    solve_ms_p99: float | None = None
    solve_ms_history: tuple[float, ...] = ()
    solve_budget_ms: float | None = None  # the control period: a solve past it misses its deadline
    deadline_misses: int = 0
    # disturbance estimate (the controller's observer)
    dist_force_N: Vec3 | None = None
    dist_torque_N_m: Vec3 | None = None
    # mission / controller
    mission: str = ""
    progress: float = 0.0  # 0..1
    controller: str = ""
    control_mode: str = ""  # "motors" | "rates"

    @property
    def error_ned_m(self) -> Vec3 | None:
        """Position - reference (NED)."""
        if self.pos_ned_m is None or self.ref_ned_m is None:
            return None
        e = tuple(float(p - r) for p, r in zip(self.pos_ned_m, self.ref_ned_m, strict=True))
        return e  # type: ignore[return-value]

    @property
    def rpy_deg(self) -> Vec3 | None:
        """ZYX roll, pitch, yaw in degrees from ``quat_wxyz``."""
        if self.quat_wxyz is None:
            return None
        w, x, y, z = self.quat_wxyz
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - x * z))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return (math.degrees(roll), math.degrees(pitch), math.degrees(yaw))


# ---------------------------------------------------------------------------- pieces


def solve_stats(history_ms: Sequence[float]) -> tuple[float | None, float | None, float | None]:
    """(now, median, p99) of a solve-time history in ms (None when empty)."""
    a = np.asarray([v for v in history_ms if v is not None and math.isfinite(v)], dtype=float)
    if len(a) == 0:
        return None, None, None
    return float(a[-1]), float(np.median(a)), float(np.percentile(a, 99))


def sparkline(values: Sequence[float], width: int = 40) -> str:
    """Unicode sparkline of the last values, min..max of what is shown mapped onto ▁..█.

    More values than ``width`` are bucketed by their maximum, so a single slow solve
    still shows as a spike.
    """
    v = np.asarray([x if x is not None else np.nan for x in values], dtype=float)
    if len(v) == 0 or width <= 0:
        return ""
    if len(v) > width:
        edges = np.linspace(0, len(v), width + 1).astype(int)
        v = np.array(
            [np.nanmax(v[a:b]) if np.isfinite(v[a:b]).any() else np.nan for a, b in pairwise(edges)]
        )
    fin = v[np.isfinite(v)]
    if len(fin) == 0:
        return " " * len(v)
    lo, hi = float(fin.min()), float(fin.max())
    span = hi - lo
    out = []
    for x in v:
        if not math.isfinite(x):
            out.append(" ")
        elif span <= 0:
            out.append(SPARK[0])
        else:
            out.append(SPARK[min(len(SPARK) - 1, int((x - lo) / span * len(SPARK)))])
    return "".join(out)


def bar(value: float | None, lo: float, hi: float, width: int = 20) -> str:
    """A horizontal bar of ``width`` cells: the fraction of [lo, hi] ``value`` fills."""
    if value is None or not math.isfinite(value) or hi <= lo:
        return BAR_EMPTY * width
    frac = min(1.0, max(0.0, (value - lo) / (hi - lo)))
    eighths = round(frac * width * 8)
    full, part = divmod(eighths, 8)
    s = BAR_FULL * full
    if full < width:
        s += (BAR_PARTIAL[part] if part else "") + BAR_EMPTY * (width - full - (1 if part else 0))
    return s


def _fraction(value: float | None, lo: float, hi: float) -> float | None:
    if value is None or not math.isfinite(value) or hi <= lo:
        return None
    return (value - lo) / (hi - lo)


def _level_style(frac: float | None) -> str:
    """Green well inside the limits, yellow near one, red at one (saturation)."""
    if frac is None:
        return "dim"
    if frac >= 0.98 or frac <= 0.02:
        return "bold red"
    if frac >= 0.85 or frac <= 0.1:
        return "yellow"
    return "green"


def _num(v: float | None, fmt: str = "+.3f") -> str:
    return MISSING if v is None or not math.isfinite(v) else format(v, fmt)


def _vec(v: Sequence[float] | None, fmt: str = "+.3f") -> str:
    return MISSING if v is None else " ".join(_num(x, fmt) for x in v)


def _hb_style(age: float | None) -> str:
    if age is None:
        return "dim"
    return "bold red" if age > HB_LOST_S else ("yellow" if age > HB_WARN_S else "green")


# ---------------------------------------------------------------------------- panels
# Panel bodies are Text, not nested tables: rich measures every cell of a table on every
# refresh, and nested grids made one frame cost ~20 ms; Text bodies keep it near 5 ms.

Cell = str | Text | tuple[str, str]


def _kv(rows: Sequence[tuple[str, Sequence[Cell]]]) -> Text:
    """Key (dim, padded to the longest) and value pieces, one row per line."""
    kw = max((len(k) for k, _ in rows), default=0)
    t = Text(no_wrap=True, overflow="ellipsis")
    for i, (k, pieces) in enumerate(rows):
        if i:
            t.append("\n")
        t.append(f"{k:<{kw}} ", style="dim")
        for p in pieces:
            if isinstance(p, tuple):
                t.append(p[0], style=p[1])
            else:
                t.append(p)
    return t


def _vehicle_panel(s: Snapshot) -> Panel:
    return Panel(
        _kv(
            [
                ("mode", [(s.mode, "bold cyan")]),
                ("armed", [("ARMED", "bold green") if s.armed else ("DISARMED", "yellow")]),
                ("status", [s.system_status]),
                ("failsafe", [("ACTIVE", "bold red") if s.failsafe else ("none", "dim")]),
            ]
        ),
        title="vehicle",
        box=box.ROUNDED,
    )


def _link_panel(s: Snapshot) -> Panel:
    if s.heartbeat_age_s is None and not s.stream_rates_hz:
        return Panel(_kv([("link", [("none (in-process)", "dim")])]), title="link", box=box.ROUNDED)
    rows: list[tuple[str, Sequence[Cell]]] = [
        ("heartbeat", [(f"{_num(s.heartbeat_age_s, '.1f')} s ago", _hb_style(s.heartbeat_age_s))]),
        ("lost", [(f"{s.packets_lost} packets", "yellow" if s.packets_lost else "")]),
    ]
    rows += [
        (name.lower(), [f"{_num(hz, '6.1f')} Hz"]) for name, hz in sorted(s.stream_rates_hz.items())
    ]
    return Panel(_kv(rows), title="link", box=box.ROUNDED)


def _mission_panel(s: Snapshot) -> Panel:
    frac = min(1.0, max(0.0, s.progress if math.isfinite(s.progress) else 0.0))
    ctrl = s.controller or MISSING
    return Panel(
        _kv(
            [
                ("mission", [(s.mission or MISSING, "bold")]),
                ("control", [f"{ctrl} ({s.control_mode})" if s.control_mode else ctrl]),
                ("t", [f"{s.t_s:.2f} s"]),
                ("progress", [(bar(frac, 0.0, 1.0, 12), "cyan"), f" {frac * 100:5.1f} %"]),
            ]
        ),
        title="mission",
        box=box.ROUNDED,
    )


def _position_panel(s: Snapshot) -> Panel:
    e = s.error_ned_m
    t = Text(no_wrap=True)
    t.append(f"{'NED':<4}{'pos m':>10}{'ref m':>10}{'err mm':>10}\n", style="bold")
    for i, axis in enumerate("NED"):
        pos = s.pos_ned_m[i] if s.pos_ned_m is not None else None
        ref = s.ref_ned_m[i] if s.ref_ned_m is not None else None
        err = e[i] * 1e3 if e is not None else None
        t.append(f"{axis:<4}", style="dim")
        t.append(f"{_num(pos):>10}{_num(ref):>10}{_num(err, '+.1f'):>10}\n")
    norm = math.sqrt(sum(x * x for x in e)) * 1e3 if e is not None else None
    t.append(f"{'|e|':<4}", style="dim")
    t.append(f"{'':>20}")
    t.append(f"{_num(norm, '.1f'):>10}", style="bold")
    return Panel(t, title="position vs reference (NED)", box=box.ROUNDED)


def _attitude_panel(s: Snapshot) -> Panel:
    rpy = s.rpy_deg
    return Panel(
        _kv(
            [
                ("q wxyz", [_vec(s.quat_wxyz, "+.4f")]),
                ("roll", [f"{_num(rpy[0] if rpy else None, '+8.2f')} deg"]),
                ("pitch", [f"{_num(rpy[1] if rpy else None, '+8.2f')} deg"]),
                ("yaw", [f"{_num(rpy[2] if rpy else None, '+8.2f')} deg"]),
            ]
        ),
        title="attitude (body FRD -> NED)",
        box=box.ROUNDED,
    )


def _command_panel(s: Snapshot) -> Panel:
    thrust = f"{_num(s.thrust_cmd_N, '.2f')} N"
    if s.thrust_cmd_norm is not None:
        thrust += f"  ({s.thrust_cmd_norm:.3f} of max)"
    rows: list[tuple[str, Sequence[Cell]]] = [("thrust", [thrust])]
    if s.rates_cmd_frd_rad_s is not None:
        rows.append(("rates", [f"{_vec(s.rates_cmd_frd_rad_s)} rad/s (FRD)"]))
    if s.motor_cmd_rad_s is not None:
        rows.append(("motors", [f"{_vec(s.motor_cmd_rad_s, '.1f')} rad/s"]))
    if s.rates_cmd_frd_rad_s is None and s.motor_cmd_rad_s is None:
        rows.append(("", [("no command", "dim")]))
    return Panel(_kv(rows), title="command", box=box.ROUNDED)


def _motors_panel(s: Snapshot) -> Panel:
    lo, hi = s.motor_limits
    title = f"motor speeds [{lo:g}, {hi:g}] {s.motor_unit}"
    if not s.motor_speeds:
        return Panel(Text("no motor speeds", style="dim"), title=title, box=box.ROUNDED)
    rows: list[tuple[str, Sequence[Cell]]] = []
    for i, w in enumerate(s.motor_speeds, start=1):
        frac = _fraction(w, lo, hi)
        pct = f"{frac * 100:4.0f} %" if frac is not None else ""
        rows.append(
            (f"M{i}", [(bar(w, lo, hi, 20), _level_style(frac)), f" {_num(w, '5.0f')} {pct}"])
        )
    return Panel(_kv(rows), title=title, box=box.ROUNDED)


def _mpc_panel(s: Snapshot) -> Panel:
    budget = s.solve_budget_ms

    def style(v: float | None) -> str:
        if v is None or budget is None:
            return ""
        return "bold red" if v > budget else ("yellow" if v > 0.5 * budget else "green")

    rows: list[tuple[str, Sequence[Cell]]] = [
        (
            "solve ms",
            [
                ("now ", "dim"),
                (_num(s.solve_ms, ".2f"), style(s.solve_ms)),
                ("  median ", "dim"),
                (_num(s.solve_ms_median, ".2f"), style(s.solve_ms_median)),
                ("  p99 ", "dim"),
                (_num(s.solve_ms_p99, ".2f"), style(s.solve_ms_p99)),
            ],
        )
    ]
    hist = [v for v in s.solve_ms_history if v is not None and math.isfinite(v)]
    rows.append(("history", [(sparkline(s.solve_ms_history, 32), "cyan")]))
    if hist:
        rows.append(
            ("range", [(f"{min(hist):.2f} .. {max(hist):.2f} ms, last {len(hist)}", "dim")])
        )
    if budget is not None:
        rows.append(
            (
                "budget",
                [
                    (
                        f"{budget:g} ms, {s.deadline_misses} missed",
                        "yellow" if s.deadline_misses else "",
                    )
                ],
            )
        )
    return Panel(_kv(rows), title="MPC", box=box.ROUNDED)


def _disturbance_panel(s: Snapshot) -> Panel:
    return Panel(
        _kv(
            [
                ("force", [f"{_vec(s.dist_force_N)} N (NED)"]),
                ("torque", [f"{_vec(s.dist_torque_N_m, '+.4f')} N m (FRD)"]),
            ]
        ),
        title="disturbance estimate",
        box=box.ROUNDED,
    )


def _row(*cells: RenderableType, ratios: Sequence[int]) -> Table:
    t = Table.grid(expand=True)
    for r in ratios:
        t.add_column(ratio=r)
    t.add_row(*cells)
    return t


def render(snapshot: Snapshot) -> RenderableType:
    """The dashboard for one snapshot (pure: same snapshot, same output)."""
    s = snapshot
    banner: list[RenderableType] = []
    if s.failsafe:  # the reason in full, whatever the panel widths
        banner.append(Text(f" FAILSAFE: {s.failsafe} ", style="bold white on red", overflow="fold"))
    return Group(
        *banner,
        _row(_vehicle_panel(s), _link_panel(s), _mission_panel(s), ratios=(26, 37, 37)),
        _row(_position_panel(s), _attitude_panel(s), ratios=(1, 1)),
        _row(
            Group(_command_panel(s), _motors_panel(s)),
            Group(_mpc_panel(s), _disturbance_panel(s)),
            ratios=(1, 1),
        ),
    )


def render_line(snapshot: Snapshot) -> str:
    """One plain line (no markup, no newline): the essentials for a non-TTY log."""
    s = snapshot
    e = s.error_ned_m
    norm = math.sqrt(sum(x * x for x in e)) if e is not None else None
    parts = [
        f"t={s.t_s:.2f}s",
        f"mission={s.mission or '-'}",
        f"progress={100 * s.progress:.0f}%",
        f"mode={s.mode}",
        "armed" if s.armed else "disarmed",
        f"status={s.system_status}",
        f"failsafe={s.failsafe or 'none'}",
        f"pos_ned_m={_csv(s.pos_ned_m)}",
        f"err_ned_mm={_csv(tuple(x * 1e3 for x in e) if e else None, '+.1f')}",
        f"err_norm_mm={_num(norm * 1e3 if norm is not None else None, '.1f')}",
        f"thrust_N={_num(s.thrust_cmd_N, '.2f')}",
        f"solve_ms={_num(s.solve_ms, '.2f')}/{_num(s.solve_ms_median, '.2f')}/"
        f"{_num(s.solve_ms_p99, '.2f')}",
    ]
    if s.motor_speeds:
        top = max(s.motor_speeds)
        parts.append(f"motor_max={top:.0f}/{s.motor_limits[1]:g}{s.motor_unit}")
    if s.heartbeat_age_s is not None or s.stream_rates_hz:
        parts.append(f"hb_age_s={_num(s.heartbeat_age_s, '.1f')}")
        parts.append(f"lost={s.packets_lost}")
    return " ".join(parts).replace(MISSING, "-")


def _csv(v: Sequence[float] | None, fmt: str = "+.3f") -> str:
    return "-" if v is None else ",".join(_num(x, fmt) for x in v)


# ---------------------------------------------------------------------------- building and pacing


def from_control(
    t_s: float,
    x: np.ndarray,
    ref_pos_ned_m: Sequence[float],
    cmd: Any,
    *,
    vehicle: Any = None,
    mission: str = "",
    progress: float = 0.0,
    controller: Any = None,
    solve_history_ms: Sequence[float] = (),
    deadline_misses: int = 0,
    mode: str = "OFFBOARD",
    armed: bool = True,
    system_status: str = "ACTIVE",
) -> Snapshot:
    """A snapshot of an in-process control step.

    ``x``: the plant state (13 or 17: pos, vel, quat, rates[, rotor speeds rad/s]); ``cmd``:
    an ``offboard.controllers.Command``; ``vehicle``: ``VehicleParams`` for the motor limits;
    ``controller``: the controller (its name, control, period_s and ``estimates()``: the
    disturbance observer's force and torque, where it has one), or None.
    """
    x = np.asarray(x, dtype=float)
    now, med, p99 = solve_stats(solve_history_ms)
    motors = tuple(float(w) for w in x[13:17]) if len(x) >= 17 else None
    limits = (
        (vehicle.omega_min_rad_s, vehicle.omega_max_rad_s)
        if vehicle is not None
        else (0.0, max(motors) if motors else 1.0)
    )
    u = cmd.u if cmd is not None else None
    est = controller.estimates() if controller is not None else {}
    d_f, d_t = est.get("force_ned_N"), est.get("torque_frd_Nm")
    period = controller.period_s if controller is not None else None

    def v3(a: Any) -> Vec3 | None:
        return None if a is None else tuple(float(c) for c in a)  # type: ignore[return-value]

    return Snapshot(
        mode=mode,
        armed=armed,
        system_status=system_status,
        t_s=float(t_s),
        pos_ned_m=v3(x[0:3]),
        ref_ned_m=v3(ref_pos_ned_m),
        quat_wxyz=tuple(float(c) for c in x[6:10]),  # type: ignore[arg-type]
        thrust_cmd_N=float(u[0]) if u is not None else None,
        thrust_cmd_norm=cmd.thrust_norm if cmd is not None else None,
        rates_cmd_frd_rad_s=v3(cmd.rates_frd_rad_s if cmd is not None else None),
        motor_cmd_rad_s=(
            tuple(float(w) for w in cmd.omega_cmd_rad_s)
            if cmd is not None and cmd.omega_cmd_rad_s is not None
            else None
        ),
        motor_speeds=motors,
        motor_limits=(float(limits[0]), float(limits[1])),
        solve_ms=now,
        solve_ms_median=med,
        solve_ms_p99=p99,
        solve_ms_history=tuple(float(v) for v in solve_history_ms[-200:]),
        solve_budget_ms=period * 1e3 if period else None,
        deadline_misses=deadline_misses,
        dist_force_N=v3(d_f),
        dist_torque_N_m=v3(d_t),
        mission=mission,
        progress=float(progress),
        controller=controller.name if controller is not None else "",
        control_mode=str(controller.control.value) if controller is not None else "",
    )


class DashboardRate:
    """Whether to redraw now: at most ``max_hz`` (<= 10) by ``clock`` (wall, monotonic).

    ``due()`` only reads the clock and compares; it never sleeps. A late call does not
    produce a burst of catch-up redraws: the next one is a full period after the last.
    """

    def __init__(self, max_hz: float = MAX_HZ, clock: Callable[[], float] = time.monotonic):
        if not (0.0 < max_hz <= MAX_HZ):
            raise ValueError(f"max_hz: must be in (0, {MAX_HZ:g}], got {max_hz!r}")
        self.period_s = 1.0 / max_hz
        self._clock = clock
        self._last: float | None = None
        self.redraws = 0

    def due(self) -> bool:
        now = self._clock()
        # a clock that went backwards (e.g. an injected one reset) starts over
        if self._last is None or now - self._last >= self.period_s - 1e-9 or now < self._last:
            self._last = now
            self.redraws += 1
            return True
        return False

    def reset(self) -> None:
        self._last = None
