"""The one error of the plots: a log or campaign file that cannot be plotted."""

from __future__ import annotations


class PlotError(ValueError):
    """A log or campaign file cannot be plotted; ``str(err)`` is one line."""
