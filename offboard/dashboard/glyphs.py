"""Text glyphs for the dashboard: a sparkline and a horizontal bar, plain strings (no rich)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import pairwise

import numpy as np

SPARK = "▁▂▃▄▅▆▇█"
BAR_FULL, BAR_EMPTY = "█", "░"
BAR_PARTIAL = " ▏▎▍▌▋▊▉"  # eighths, for a bar that does not end on a cell boundary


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
