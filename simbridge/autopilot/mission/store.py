"""The vehicle's three stored lists (PX4's dataman: ``DM_KEY_WAYPOINTS_OFFBOARD_0/1``,
``DM_KEY_FENCE_POINTS``, ``DM_KEY_SAFE_POINTS``), shared by the mission manager of every link,
as PX4's ``MavlinkMissionManager`` keeps its counts and ``_transfer_in_progress`` static: one
upload at a time over all links.

Readers (the mission executor, the geofence, Return's rally points) call ``items(type)``;
only the mission protocol writes (``replace``), whole lists at once, as PX4 switches the
mission's dataman id only when an upload completed: a failed upload leaves the old list.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Sequence

from ..mission_item import MISSION, MISSION_TYPES, MissionItem

# most items per list: PX4 ``mavlink_mission.h`` MAX_COUNT = {DM_KEY_WAYPOINTS_OFFBOARD_0_MAX,
# DM_KEY_FENCE_POINTS_MAX - 1, DM_KEY_SAFE_POINTS_MAX - 1} of ``dataman.h`` without
# MEMORY_CONSTRAINED_SYSTEM (SITL): 2000 mission items, 63 fence items, 31 rally points
MAX_COUNT = {0: 2000, 1: 63, 2: 31}


def opaque_id(items: Sequence[MissionItem]) -> int:
    """A CRC32 of the list's content (PX4 >= 1.14 ``MavlinkMissionManager`` computes its
    ``opaque_id`` as a CRC32 over the items, so that an unchanged list keeps its id); 0 for an
    empty list. Changes whenever any stored field changes."""
    if not items:
        return 0
    crc = 0
    for it in items:
        crc = zlib.crc32(
            struct.pack(
                "<HHH4fiifB",
                it.seq,
                it.frame,
                it.command,
                it.param1,
                it.param2,
                it.param3,
                it.param4,
                it.x,
                it.y,
                it.z,
                it.autocontinue,
            ),
            crc,
        )
    return crc or 1


class MissionStore:
    """Per MAV_MISSION_TYPE a tuple of ``MissionItem``; ``version`` counts replacements (the
    executor re-reads and re-checks the mission when it changed, as PX4's navigator on a new
    ``mission`` topic); ``current_seq`` the mission item an upload flagged ``current``."""

    def __init__(self) -> None:
        self._lists: dict[int, tuple[MissionItem, ...]] = {t: () for t in MISSION_TYPES}
        self._ids: dict[int, int] = {t: 0 for t in MISSION_TYPES}
        self.version = 0
        self.upload_current_seq = -1  # from the last mission upload (-1: none flagged)
        self.transfer_in_progress = False  # PX4's static _transfer_in_progress
        # called with the MAV_MISSION_TYPE after each replacement (the core hands the FENCE list
        # to the geofence and the RALLY list to Return, as PX4's navigator reads its dataman)
        self.on_replace: Callable[[int], None] = lambda mission_type: None

    def items(self, mission_type: int) -> tuple[MissionItem, ...]:
        return self._lists[mission_type]

    def count(self, mission_type: int) -> int:
        return len(self._lists[mission_type])

    def opaque_id(self, mission_type: int) -> int:
        return self._ids[mission_type]

    def replace(
        self, mission_type: int, items: Sequence[MissionItem], current_seq: int = -1
    ) -> None:
        """A completed upload (or a clear: no items) of one list."""
        self._lists[mission_type] = tuple(items)
        self._ids[mission_type] = opaque_id(items)
        if mission_type == MISSION:
            self.upload_current_seq = current_seq
        self.version += 1
        self.on_replace(mission_type)
