"""Flight and campaign plots (PNG, matplotlib; the ``plot`` extra).

``plot_flight(read_csv(path), out_dir, vehicle)`` writes the paper's kinds of figure from one
CSV flight log (``offboard.logs``) or from the columns ``offboard.tlog.read_tlog`` rebuilds
from a ``.tlog``: ``path3d.png``, ``error.png``, ``effort.png``, ``motors.png`` (``flight.py``
says what each shows).

A log without a reference (a tlog read without its mission: ``ref_*`` all NaN) has no
``error.png``; ``unavailable(columns)`` says why, and ``path3d.png`` shows the flown path alone
with a title that says there is no reference.

``plot_campaign(csv, png)`` draws a bar chart of RMSE norm per mission and controller (mean
over seeds, whiskers min..max) from ``tools/campaign.py``'s CSV, one panel per disturbance.

The modules, one job each:

- ``columns.py``: a log's columns (from in-process flight records, checked, reference or not);
- ``inputs.py``: what u1..u4 are (wrench, paper, rates) and their bounds;
- ``canvas.py``: a figure on an Agg canvas (matplotlib imported only here, when drawing);
- ``bounded.py``: the two-column figure of signals against their bounds, and zoomed;
- ``flight.py``: the per-flight figures and ``plot_flight``;
- ``campaign.py``: the campaign bar chart and ``plot_campaign``;
- ``errors.py``: ``PlotError``.

matplotlib is imported inside the functions (the package works without it) and figures are
made with ``matplotlib.figure.Figure`` on an Agg canvas, never ``pyplot``: no global state, no
GUI backend, nothing to close.
"""

from __future__ import annotations

from .bounded import BOUND_STYLE
from .campaign import BarGroup, campaign_figure, campaign_groups, plot_campaign, read_campaign
from .columns import (
    NO_REFERENCE,
    OUT_COLUMNS,
    REF_COLUMNS,
    REQUIRED,
    columns_from_records,
    has_reference,
    is_rates_log,
    unavailable,
)
from .errors import PlotError
from .flight import (
    FLIGHT_FIGURES,
    effort_figure,
    error_figure,
    flight_figures,
    motors_figure,
    path_figure,
    plot_flight,
)
from .inputs import CONVENTIONS, InputSpec, input_convention, input_spec

__all__ = [
    "BOUND_STYLE",
    "CONVENTIONS",
    "FLIGHT_FIGURES",
    "NO_REFERENCE",
    "OUT_COLUMNS",
    "REF_COLUMNS",
    "REQUIRED",
    "BarGroup",
    "InputSpec",
    "PlotError",
    "campaign_figure",
    "campaign_groups",
    "columns_from_records",
    "effort_figure",
    "error_figure",
    "flight_figures",
    "has_reference",
    "input_convention",
    "input_spec",
    "is_rates_log",
    "motors_figure",
    "path_figure",
    "plot_campaign",
    "plot_flight",
    "read_campaign",
    "unavailable",
]
