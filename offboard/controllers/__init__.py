"""Controllers by name: configs/controllers/<name>.yaml says which type and its settings."""

from __future__ import annotations

from simbridge.model.config import ConfigError, available, open_config
from simbridge.model.vehicle import VehicleParams

from .base import Command, Controller

TYPES = ("paper", "tracking", "euler")


CONTROLS = ("motors", "rates")


def make_controller(name_or_path: str, vehicle: VehicleParams, control: str = "motors") -> Controller:
    """``control``: ``motors`` (per-motor commands) or ``rates`` (thrust + body rates)."""
    r = open_config("controllers", name_or_path)
    kind = r.string("type", choices=TYPES)
    if control not in CONTROLS:
        raise ConfigError("--control", "", f"must be one of {', '.join(CONTROLS)}, got {control!r}")
    if kind == "paper":
        from .paper import PaperMPC

        return PaperMPC(vehicle, r, control)
    if kind == "tracking":
        from .tracking import TrackingMPC

        return TrackingMPC(vehicle, r, control)
    if kind == "euler":
        from .tracking import EulerMPC

        return EulerMPC(vehicle, r, control)
    raise AssertionError(kind)


def controller_names() -> list[str]:
    return available("controllers")


__all__ = ["Command", "Controller", "make_controller", "controller_names"]
