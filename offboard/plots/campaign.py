"""The campaign bar chart: RMSE norm per mission and controller from ``tools/campaign.py``'s CSV.

Bars are the mean over seeds (completed runs only), whiskers min..max, one panel per
disturbance; a log scale when the means are orders of magnitude apart.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .canvas import _new_figure
from .errors import PlotError

if TYPE_CHECKING:
    from matplotlib.figure import Figure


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
