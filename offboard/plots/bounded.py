"""The bounded figure: one row per signal, left against its bounds, right zoomed.

Inputs near hover sit far inside their bounds, so with any bound known the figure has two
columns: the full box with the bounds (dashed, with the closest approach and the share of
steps at a bound), and the same signal zoomed on the mission phase. The effort and motor
figures are drawn with it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .canvas import _new_figure

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

BOUND_STYLE = {"color": "tab:red", "linestyle": "--", "linewidth": 1.0}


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
