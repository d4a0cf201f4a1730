"""Missions: the stored mission, fence and rally lists, the MAVLink mission protocol that
uploads, downloads and clears them (``protocol``, sans-IO), and AUTO_MISSION's executor.
See docs/missions.md."""

from .executor import MissionExecutor
from .protocol import MissionProtocol
from .service import Missions
from .store import MAX_COUNT, MissionStore

__all__ = ["MAX_COUNT", "MissionExecutor", "MissionProtocol", "MissionStore", "Missions"]
