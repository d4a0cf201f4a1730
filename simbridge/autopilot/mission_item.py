"""One stored mission item, as PX4 keeps it (``src/modules/navigator/navigation.h``
``mission_item_s`` fed from MISSION_ITEM_INT by ``src/modules/mavlink/mavlink_mission.cpp``
``parse_mavlink_mission_item``): the vocabulary shared by the mission protocol (upload /
download / clear of the mission, fence and rally lists), the mission executor, the geofence
and Return's rally points. Integer latitude/longitude in degE7 as on the wire; ``z`` in metres
in the item's frame.
"""

from __future__ import annotations

from dataclasses import dataclass

# MAV_MISSION_TYPE
MISSION = 0
FENCE = 1
RALLY = 2
MISSION_TYPES = (MISSION, FENCE, RALLY)


@dataclass(frozen=True)
class MissionItem:
    seq: int
    frame: int  # MAV_FRAME
    command: int  # MAV_CMD
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0  # latitude degE7 (or local x * 1e4 in local frames, as MISSION_ITEM_INT)
    y: int = 0  # longitude degE7
    z: float = 0.0  # altitude, m, in ``frame``
    autocontinue: bool = True
    mission_type: int = MISSION

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7
