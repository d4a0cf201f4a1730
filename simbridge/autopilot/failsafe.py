"""PX4's failsafe decisions for offboard loss and geofence breach (PX4
``src/modules/commander/failsafe/``), pure: which action COM_OBL_RC_ACT / GF_ACTION asks for,
and where PX4's fallback chain takes it when a mode cannot run. The commander (offboard loss)
and ``geofence_monitor`` (breach) apply the result.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from ..protocol.px4 import Mode

# PX4's failsafe actions (failsafe/framework.h ``Action``) in the order of the fallback chain
# of ``FailsafeBase::getSelectedAction`` (framework.cpp: "Check if the selected action is
# possible, and fall back if needed"): PosCtrl -> AltCtrl -> Stab -> Hold -> RTL -> Land ->
# (Descend) -> Terminate; Disarm stands alone
CHAIN = ("position", "altitude", "stabilized", "hold", "return", "land", "terminate")
CHAIN_MODES = {
    "position": Mode.POSCTL,
    "altitude": Mode.ALTCTL,
    "stabilized": Mode.STABILIZED,
    "hold": Mode.AUTO_LOITER,
    "return": Mode.AUTO_RTL,
    "land": Mode.AUTO_LAND,
}
# COM_OBL_RC_ACT -> action (failsafe.cpp ``Failsafe::fromOffboardLossActParam``)
OBL_ACTIONS = {
    0: "position",
    1: "altitude",
    2: "stabilized",
    3: "return",
    4: "land",
    5: "hold",
    6: "terminate",
    7: "disarm",
}
# NAV_RCL_ACT -> action (failsafe.cpp ``fromNavDllOrRclActParam``: 0 and 4 "no failsafe" are
# Hold here, the mode Commander switches to on manual-control loss)
RCL_ACTIONS = {0: "hold", 1: "hold", 2: "return", 3: "land", 4: "hold", 5: "terminate", 6: "disarm"}
STICK_ACTIONS = ("position", "altitude", "stabilized")  # need manual control (RC)


def offboard_loss_action(obl_rc_act: int, nav_rcl_act: int, can_run: Callable[[Mode], bool]) -> str:
    """COM_OBL_RC_ACT's action (failsafe.cpp ``fromOffboardLossActParam``); the stick modes
    0-2 need manual control, and without RC ``checkModeFallback`` replaces them by the
    manual-control-loss action (NAV_RCL_ACT here); then down PX4's chain while the mode
    cannot run (framework.cpp ``getSelectedAction``). Disarm is final ("user_intended_mode is
    not modified, we shouldn't check additional fallbacks")."""
    act = OBL_ACTIONS.get(obl_rc_act, "position")
    if act in STICK_ACTIONS:  # simbridge has no RC
        act = RCL_ACTIONS.get(nav_rcl_act, "hold")
    if act == "disarm":
        return act
    for a in CHAIN[CHAIN.index(act) :]:
        mode = CHAIN_MODES.get(a)
        if mode is None or can_run(mode):
            return a
    return "terminate"


def chain_action(act: str, can_run: Callable[[Mode], bool]) -> str:
    """The first action from ``act`` down PX4's chain whose mode can run (framework.cpp
    ``getSelectedAction``, "Check if the selected action is possible, and fall back")."""
    for a in CHAIN[CHAIN.index(act) :]:
        mode = CHAIN_MODES.get(a)
        if mode is None or can_run(mode):
            return a
    return "terminate"


@dataclass(frozen=True)
class FenceAction:
    """A geofence breach's failsafe (``Failsafe::fromGfActParam``): the action, when it ends
    (``clear``: "mode_change" = ClearCondition::OnModeChangeOrDisarm, "condition" =
    WhenConditionClears, the default, "never"), and whether PX4 holds COM_FAIL_ACT_T first
    (``delayed``: allow_user_takeover left at Auto, framework.cpp ``checkFailsafe``; Hold is
    AlwaysModeSwitchOnly, Terminate Never, a warning is never delayed)."""

    action: str  # "none" | "warn" | "hold" | "return" | "land" | "terminate"
    clear: str
    delayed: bool = False


# GF_ACTION -> its failsafe (failsafe.cpp ``fromGfActParam``; an unknown value warns)
GF_ACTIONS = {
    0: FenceAction("none", "condition"),
    1: FenceAction("warn", "condition"),
    2: FenceAction("hold", "mode_change"),
    3: FenceAction("return", "mode_change", delayed=True),
    4: FenceAction("terminate", "never"),
    5: FenceAction("land", "condition", delayed=True),
}


def fence_action(gf_action: int) -> FenceAction:
    return GF_ACTIONS.get(gf_action, GF_ACTIONS[1])
