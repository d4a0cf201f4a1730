"""Controllers by name: configs/controllers/<name>.yaml says which type and its settings."""

from __future__ import annotations

from simbridge.config import available, open_config
from simbridge.vehicle import VehicleParams

from .base import Command, Controller

TYPES = ("paper", "tracking", "euler")


def make_controller(name_or_path: str, vehicle: VehicleParams) -> Controller:
    r = open_config("controllers", name_or_path)
    kind = r.string("type", choices=TYPES)
    if kind == "paper":
        from .paper import PaperMPC

        return PaperMPC(vehicle, r)
    if kind == "tracking":
        from .tracking import TrackingMPC

        return TrackingMPC(vehicle, r)
    if kind == "euler":
        from .tracking import EulerMPC

        return EulerMPC(vehicle, r)
    raise AssertionError(kind)


def controller_names() -> list[str]:
    return available("controllers")


__all__ = ["Command", "Controller", "make_controller", "controller_names"]
