"""Land detector (PX4 ``src/modules/land_detector/MulticopterLandDetector.cpp``, reduced to
truth data): on the ground = at ground height and nearly still; landed = on the ground for
``LANDED_AFTER_US`` (at once while disarmed and already landed)."""

from __future__ import annotations

from .state import LandState

GROUND_Z_M = -0.05  # NED z above which the vehicle is at ground height
STILL_V2 = 0.04  # (m/s)^2
LANDED_AFTER_US = 300_000


def update(land: LandState, x, armed: bool, now_us: int) -> tuple[bool, bool]:
    """One detector cycle; returns (was_landed, landed) so the commander sees the edges."""
    v2 = float(x[3]) ** 2 + float(x[4]) ** 2 + float(x[5]) ** 2
    ground = float(x[2]) > GROUND_Z_M and v2 < STILL_V2
    if ground:
        if land.ground_since_us is None:
            land.ground_since_us = now_us
        landed = (now_us - land.ground_since_us) >= LANDED_AFTER_US or (not armed and land.landed)
    else:
        land.ground_since_us = None
        landed = False
    was = land.landed
    if landed and not was:
        land.landed_at_us = now_us
    land.landed = landed
    return was, landed
