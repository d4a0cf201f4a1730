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

The modules: ``snapshot.py`` (the ``Snapshot`` and ``from_control``), ``view.py`` (``render``,
``render_line``), ``glyphs.py`` (``sparkline``, ``bar``), ``pacing.py`` (``DashboardRate``).
"""

from __future__ import annotations

from .glyphs import BAR_EMPTY, BAR_FULL, BAR_PARTIAL, SPARK, bar, sparkline
from .pacing import MAX_HZ, DashboardRate
from .snapshot import Snapshot, Vec3, from_control, solve_stats
from .view import HB_LOST_S, HB_WARN_S, MISSING, Cell, render, render_line

__all__ = [
    "BAR_EMPTY",
    "BAR_FULL",
    "BAR_PARTIAL",
    "HB_LOST_S",
    "HB_WARN_S",
    "MAX_HZ",
    "MISSING",
    "SPARK",
    "Cell",
    "DashboardRate",
    "Snapshot",
    "Vec3",
    "bar",
    "from_control",
    "render",
    "render_line",
    "solve_stats",
    "sparkline",
]
