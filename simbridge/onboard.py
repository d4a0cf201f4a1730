"""The onboard control cascade under its former name: ``simbridge.autopilot.control`` (rate,
attitude, allocation), ``position_control`` and ``flight_control`` hold it now. Kept so that
``from simbridge.onboard import RateController, Gains`` (offboard's ``--control rates`` and the
documented example) keeps working."""

from .autopilot.control import AttitudeController, Gains, Mixer, RateController
from .autopilot.flight_control import Cascade
from .autopilot.position_control import Limits, PositionController, PositionSetpoint
from .model.quat import bodyz_to_attitude, yaw_of

__all__ = [
    "AttitudeController",
    "Cascade",
    "Gains",
    "Limits",
    "Mixer",
    "PositionController",
    "PositionSetpoint",
    "RateController",
    "bodyz_to_attitude",
    "yaw_of",
]
