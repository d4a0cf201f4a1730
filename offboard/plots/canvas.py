"""A new matplotlib ``Figure`` on its own Agg canvas, never ``pyplot``: no global state, no GUI
backend, nothing to close. matplotlib (the ``plot`` extra) is imported only when a figure is
made, so the package imports without it."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def _new_figure(w_in: float, h_in: float) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w_in, h_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig
