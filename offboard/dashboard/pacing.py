"""When to redraw the dashboard: ``DashboardRate``, at most 10 Hz of wall clock, never sleeping."""

from __future__ import annotations

import time
from collections.abc import Callable

MAX_HZ = 10.0  # the refresh cap: redraws never compete with a 100 Hz control loop


class DashboardRate:
    """Whether to redraw now: at most ``max_hz`` (<= 10) by ``clock`` (wall, monotonic).

    ``due()`` only reads the clock and compares; it never sleeps. A late call does not
    produce a burst of catch-up redraws: the next one is a full period after the last.
    """

    def __init__(self, max_hz: float = MAX_HZ, clock: Callable[[], float] = time.monotonic):
        if not (0.0 < max_hz <= MAX_HZ):
            raise ValueError(f"max_hz: must be in (0, {MAX_HZ:g}], got {max_hz!r}")
        self.period_s = 1.0 / max_hz
        self._clock = clock
        self._last: float | None = None
        self.redraws = 0

    def due(self) -> bool:
        now = self._clock()
        # a clock that went backwards (e.g. an injected one reset) starts over
        if self._last is None or now - self._last >= self.period_s - 1e-9 or now < self._last:
            self._last = now
            self.redraws += 1
            return True
        return False

    def reset(self) -> None:
        self._last = None
