"""MISSION_ITEM(_INT) <-> ``MissionItem``: PX4's ``parse_mavlink_mission_item`` and
``format_mavlink_mission_item`` (``src/modules/mavlink/mavlink_mission.cpp``), and the checks
the mission manager makes per list before it stores an item (``handle_mission_item_both``).

Parsing gives the item or the MAV_MISSION_RESULT PX4 answers in its MISSION_ACK; the reason is
a STATUSTEXT (PX4 says "IGN MISSION_ITEM: Invalid item"; simbridge adds which field).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as M

from ..mission_item import FENCE, MISSION, RALLY, MissionItem

# development.xml commands PX4 accepts (not in pymavlink's common dialect)
MAV_CMD_GROUP_START, MAV_CMD_GROUP_END = 301, 302

# frames with coordinates (``parse_mavlink_mission_item``: GLOBAL, GLOBAL_RELATIVE_ALT and, in
# int mode, their _INT twins); MAV_FRAME_MISSION carries no coordinates
GLOBAL_FRAMES = frozenset(
    {
        M.MAV_FRAME_GLOBAL,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        M.MAV_FRAME_GLOBAL_INT,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    }
)
RELATIVE_FRAMES = frozenset({M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
# commands PX4 accepts in a global frame (the first switch of parse_mavlink_mission_item)
GLOBAL_COMMANDS = frozenset(
    {
        M.MAV_CMD_NAV_WAYPOINT,
        M.MAV_CMD_NAV_LOITER_UNLIM,
        M.MAV_CMD_NAV_LOITER_TIME,
        M.MAV_CMD_NAV_LAND,
        M.MAV_CMD_NAV_TAKEOFF,
        M.MAV_CMD_NAV_LOITER_TO_ALT,
        M.MAV_CMD_NAV_ROI,
        M.MAV_CMD_DO_SET_ROI,
        M.MAV_CMD_DO_SET_ROI_LOCATION,
        M.MAV_CMD_NAV_VTOL_TAKEOFF,
        M.MAV_CMD_NAV_VTOL_LAND,
        M.MAV_CMD_CONDITION_GATE,
        M.MAV_CMD_NAV_FENCE_RETURN_POINT,
        M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
        M.MAV_CMD_NAV_RALLY_POINT,
        MAV_CMD_GROUP_START,
        MAV_CMD_GROUP_END,
    }
)
# commands PX4 accepts in MAV_FRAME_MISSION (the second switch); simbridge flies DO_JUMP,
# DO_CHANGE_SPEED and NAV_RETURN_TO_LAUNCH and passes over the others (camera, gimbal, ...)
MISSION_FRAME_COMMANDS = frozenset(
    {
        M.MAV_CMD_DO_JUMP,
        M.MAV_CMD_NAV_ROI,
        M.MAV_CMD_DO_SET_ROI,
        M.MAV_CMD_DO_CHANGE_SPEED,
        M.MAV_CMD_DO_SET_HOME,
        M.MAV_CMD_DO_SET_SERVO,
        M.MAV_CMD_DO_LAND_START,
        M.MAV_CMD_DO_TRIGGER_CONTROL,
        M.MAV_CMD_DO_DIGICAM_CONTROL,
        M.MAV_CMD_DO_MOUNT_CONFIGURE,
        M.MAV_CMD_DO_MOUNT_CONTROL,
        M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
        M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
        M.MAV_CMD_SET_CAMERA_FOCUS,
        M.MAV_CMD_IMAGE_START_CAPTURE,
        M.MAV_CMD_IMAGE_STOP_CAPTURE,
        M.MAV_CMD_VIDEO_START_CAPTURE,
        M.MAV_CMD_VIDEO_STOP_CAPTURE,
        M.MAV_CMD_DO_CONTROL_VIDEO,
        M.MAV_CMD_DO_SET_CAM_TRIGG_DIST,
        M.MAV_CMD_OBLIQUE_SURVEY,
        M.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL,
        M.MAV_CMD_SET_CAMERA_MODE,
        M.MAV_CMD_SET_CAMERA_ZOOM,
        M.MAV_CMD_DO_VTOL_TRANSITION,
        M.MAV_CMD_NAV_DELAY,
        M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        M.MAV_CMD_DO_SET_ROI_WPNEXT_OFFSET,
        M.MAV_CMD_DO_SET_ROI_NONE,
        M.MAV_CMD_CONDITION_DELAY,
        M.MAV_CMD_CONDITION_DISTANCE,
        MAV_CMD_GROUP_START,
        MAV_CMD_GROUP_END,
    }
)
FENCE_COMMANDS = frozenset(
    {
        M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
        M.MAV_CMD_NAV_FENCE_RETURN_POINT,
    }
)
POLYGON_COMMANDS = frozenset(
    {
        M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
    }
)


class ItemRefused(Exception):
    """An item PX4 would not store: ``result`` is the MAV_MISSION_RESULT of the MISSION_ACK."""

    def __init__(self, result: int, why: str):
        super().__init__(why)
        self.result = result
        self.why = why


def parse(msg, mission_type: int) -> MissionItem:
    """A MISSION_ITEM_INT (or float MISSION_ITEM: degrees in x/y) as stored, or ItemRefused."""
    frame, cmd = int(msg.frame), int(msg.command)
    params = (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4))
    is_int = msg.get_type() == "MISSION_ITEM_INT"
    if frame in GLOBAL_FRAMES:
        if cmd not in GLOBAL_COMMANDS:
            raise ItemRefused(M.MAV_MISSION_UNSUPPORTED, f"unsupported command {cmd}")
        if is_int:
            x, y = int(msg.x), int(msg.y)
        else:
            if not (math.isfinite(msg.x) and math.isfinite(msg.y)):
                raise ItemRefused(M.MAV_MISSION_INVALID_PARAM5_X, "latitude not finite")
            x, y = int(round(msg.x * 1e7)), int(round(msg.y * 1e7))
        if not -900_000_000 <= x <= 900_000_000:
            raise ItemRefused(M.MAV_MISSION_INVALID_PARAM5_X, f"latitude {x * 1e-7:g} out of range")
        if not -1_800_000_000 <= y <= 1_800_000_000:
            raise ItemRefused(
                M.MAV_MISSION_INVALID_PARAM6_Y, f"longitude {y * 1e-7:g} out of range"
            )
        if not math.isfinite(msg.z):
            raise ItemRefused(M.MAV_MISSION_INVALID_PARAM7, "altitude not finite")
        if cmd in POLYGON_COMMANDS and not (math.isfinite(params[0]) and params[0] + 0.5 >= 3):
            raise ItemRefused(M.MAV_MISSION_ERROR, "fence polygon needs >= 3 vertices")
    elif frame == M.MAV_FRAME_MISSION:
        if cmd not in MISSION_FRAME_COMMANDS:
            raise ItemRefused(M.MAV_MISSION_UNSUPPORTED, f"unsupported command {cmd}")
        if is_int:
            x, y = int(msg.x), int(msg.y)
        elif math.isfinite(msg.x) and math.isfinite(msg.y):
            x, y = int(round(msg.x)), int(round(msg.y))
        else:
            raise ItemRefused(M.MAV_MISSION_INVALID_PARAM5_X, "x/y not finite")
        if cmd == M.MAV_CMD_DO_JUMP and not (math.isfinite(params[0]) and params[0] >= 0):
            raise ItemRefused(M.MAV_MISSION_INVALID_PARAM1, "DO_JUMP target not a mission index")
        if cmd == M.MAV_CMD_DO_JUMP and not math.isfinite(params[1]):
            raise ItemRefused(M.MAV_MISSION_INVALID_PARAM2, "DO_JUMP repeat count not finite")
    else:
        raise ItemRefused(M.MAV_MISSION_UNSUPPORTED_FRAME, f"unsupported frame {frame}")
    if (cmd in (M.MAV_CMD_NAV_ROI, M.MAV_CMD_DO_SET_ROI)) and int(params[0]) not in (
        M.MAV_ROI_NONE,
        M.MAV_ROI_WPNEXT,
        M.MAV_ROI_WPINDEX,
        M.MAV_ROI_LOCATION,
    ):
        raise ItemRefused(M.MAV_MISSION_INVALID_PARAM1, "ROI mode")
    check_list(cmd, mission_type)
    return MissionItem(
        int(msg.seq),
        frame,
        cmd,
        *params,
        x,
        y,
        float(msg.z),
        bool(msg.autocontinue),
        mission_type,
    )


def check_list(cmd: int, mission_type: int) -> None:
    """Which list an item may go in: PX4 refuses fence and rally items in a mission (MISSION_ACK
    ERROR, ``check_failed``); a fence takes fence items, a rally list rally points."""
    if mission_type == MISSION and (cmd in FENCE_COMMANDS or cmd == M.MAV_CMD_NAV_RALLY_POINT):
        raise ItemRefused(M.MAV_MISSION_ERROR, f"command {cmd} is not a mission item")
    if mission_type == FENCE and cmd not in FENCE_COMMANDS:
        raise ItemRefused(M.MAV_MISSION_ERROR, f"command {cmd} is not a fence item")
    if mission_type == RALLY and cmd != M.MAV_CMD_NAV_RALLY_POINT:
        raise ItemRefused(M.MAV_MISSION_ERROR, f"command {cmd} is not a rally point")


def to_message(item: MissionItem, target: tuple[int, int], current: bool, int_mode: bool):
    """The stored item as PX4 sends it back (MISSION_ITEM_INT, or MISSION_ITEM to a client that
    asked with MISSION_REQUEST: degrees in x/y). The frame goes out as uploaded: PX4 keeps only
    "relative or not" and answers with the frame of the request's kind (int or float), which
    ``_frame_for`` reproduces."""
    frame = _frame_for(item.frame, int_mode)
    if int_mode:
        x, y = item.x, item.y
        cls = M.MAVLink_mission_item_int_message
    else:
        glob = item.frame in GLOBAL_FRAMES
        x = item.x * 1e-7 if glob else float(item.x)
        y = item.y * 1e-7 if glob else float(item.y)
        cls = M.MAVLink_mission_item_message
    return cls(
        target[0],
        target[1],
        item.seq,
        frame,
        item.command,
        int(current),
        int(item.autocontinue),
        item.param1,
        item.param2,
        item.param3,
        item.param4,
        x,
        y,
        item.z,
        item.mission_type,
    )


def _frame_for(frame: int, int_mode: bool) -> int:
    if frame not in GLOBAL_FRAMES:
        return frame
    rel = frame in RELATIVE_FRAMES
    if int_mode:
        return M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT if rel else M.MAV_FRAME_GLOBAL_INT
    return M.MAV_FRAME_GLOBAL_RELATIVE_ALT if rel else M.MAV_FRAME_GLOBAL
