"""Controllers by name: configs/controllers/<name>.yaml says which type and its settings.

``make_controller(name, vehicle, control)`` loads the config into its record
(``config.py``), resolves solver-failure injection (``faults.py``: the config's
``inject_failure`` or ``$QUATMPC_INJECT_SOLVER_FAILURE``) and builds the controller. The
contract every controller implements is ``base.Controller``.
"""

from __future__ import annotations

from dataclasses import replace

from offboard.blas import limit_blas_threads
from simbridge.model.config import ConfigError, available
from simbridge.model.vehicle import VehicleParams

from .base import Command, Control, Controller
from .config import (
    GeometricConfig,
    NmpcConfig,
    PaperConfig,
    PX4PosConfig,
    TrackingConfig,
    load_controller_config,
)
from .faults import with_environment

CONTROLS = tuple(c.value for c in Control)


def build_controller(
    cfg: PaperConfig | TrackingConfig | PX4PosConfig | GeometricConfig | NmpcConfig,
    vehicle: VehicleParams,
    control: Control | str = Control.MOTORS,
) -> Controller:
    """The controller for a loaded config record (no environment read: injection only as
    the record says). ``px4pos`` always flies ``Control.POSITION`` (``control`` ignored: a
    campaign or the CLI passes its motors/rates default); ``Control.POSITION`` for any other
    controller is a ConfigError naming ``--control``. Limits BLAS to one thread
    (``offboard.blas``: numpy may have been imported before ``offboard``)."""
    limit_blas_threads()
    control = Control.parse(control)
    if isinstance(cfg, PX4PosConfig):
        from .px4pos import PX4Position

        return PX4Position(vehicle, cfg)
    if control is Control.POSITION:
        raise ConfigError(
            "--control", "", f"position: only a px4pos controller flies it, not {cfg.name!r}"
        )
    if isinstance(cfg, PaperConfig):
        from .paper import PaperMPC

        return PaperMPC(vehicle, cfg, control)
    if isinstance(cfg, GeometricConfig):
        from .geometric import GeometricController

        return GeometricController(vehicle, cfg, control)
    if isinstance(cfg, NmpcConfig) and cfg.solver == "acados":
        from .nmpc.acados import AcadosNMPC

        return AcadosNMPC(vehicle, cfg, control)
    if isinstance(cfg, NmpcConfig):
        from .nmpc import NonlinearMPC

        return NonlinearMPC(vehicle, cfg, control)
    if cfg.type == "euler":
        from .tracking import EulerMPC

        return EulerMPC(vehicle, cfg, control, faults=cfg.inject_failure)
    from .tracking import TrackingMPC

    return TrackingMPC(vehicle, cfg, control, faults=cfg.inject_failure)


def make_controller(
    name_or_path: str, vehicle: VehicleParams, control: Control | str = Control.MOTORS
) -> Controller:
    """``control``: ``Control.MOTORS`` / ``"motors"`` (per-motor commands) or
    ``Control.RATES`` / ``"rates"`` (thrust + body rates). Raises ConfigError (file and key
    path) for a bad config, or for a bad ``control`` (named ``--control``)."""
    cfg = load_controller_config(name_or_path)
    try:
        control = Control.parse(control)
    except ValueError as e:
        raise ConfigError("--control", "", str(e)) from None
    if isinstance(cfg, TrackingConfig):
        cfg = replace(cfg, inject_failure=with_environment(cfg.inject_failure))
    return build_controller(cfg, vehicle, control)


def controller_names() -> list[str]:
    return available("controllers")


__all__ = [
    "CONTROLS",
    "Command",
    "Control",
    "Controller",
    "build_controller",
    "controller_names",
    "make_controller",
]
