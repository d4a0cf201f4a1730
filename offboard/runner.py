"""Compatibility names: the runners moved to ``offboard.flight`` (plan, inprocess, report)."""

from offboard.flight.inprocess import fly_inprocess
from offboard.flight.plan import (
    HOLD_MAX_S,
    HOLD_SETTLED_S,
    SETTLED_TOL_M,
    START_TOL_M,
    START_TOL_M_S,
    ControlRecord,
    Flight,
    FlightPlan,
    MinJerk,
)
from offboard.flight.report import build_report

__all__ = ["HOLD_MAX_S", "HOLD_SETTLED_S", "SETTLED_TOL_M", "START_TOL_M", "START_TOL_M_S", "ControlRecord",
           "Flight", "FlightPlan", "MinJerk", "build_report", "fly_inprocess"]
