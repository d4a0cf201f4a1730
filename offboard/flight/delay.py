"""The loop delay, measured with TIMESYNC (in lockstep: the state's age, its telemetry latency).

A request rides in the datagram of every ``TIMESYNC_EVERY``-th setpoint with ``ts1`` = the
stamp of the state that setpoint was computed from, and the vehicle answers ``tc1`` = its
clock when it arrived, so ``tc1 - ts1`` is the age of the state when the command acts (both
links' delays and the client's own time, in vehicle time, so the speed factor does not
matter). Its running median is given to the controller in whole control periods
(``set_state_delay``; the controller is then asked for the state stamp plus that delay), as
the in-process runner does for ``--latency-ms``.
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as M

from offboard.controllers.base import Controller

DELAY_SAMPLES = 15  # running median over this many TIMESYNC round trips
DELAY_RETUNE_S = 1.0  # vehicle time between two changes of the controller's delay
MAX_PENDING = 64  # requests not answered kept; older ones are forgotten (answers lost)


class DelayEstimator:
    def __init__(self, controller: Controller, *, enabled: bool):
        self.ctrl, self.enabled = controller, enabled
        self.samples_ms: list[float] = []  # state stamp -> command arrival
        self._pending: dict[int, None] = {}  # ts1 of our requests not yet answered
        self.delay_s: float | None = None  # median loop delay measured
        self.applied_delay_s = 0.0  # what the controller compensates
        self.time_shift_s = 0.0  # the controller is asked for the state stamp + this
        self._set_t = -1e9
        self._measured_n, self._measured = 0, None  # ``measured()`` of the first n samples

    def request(self, t_state_s: float):
        """A TIMESYNC request stamped with the state a setpoint was computed from."""
        ts1 = int(round(t_state_s * 1e9))
        if len(self._pending) > MAX_PENDING:
            del self._pending[next(iter(self._pending))]
        self._pending[ts1] = None
        return M.MAVLink_timesync_message(0, ts1)

    def on_timesync(self, m) -> None:
        if m.tc1 != 0 and m.ts1 in self._pending:
            del self._pending[m.ts1]  # a duplicate of the answer is not a second sample
            self.samples_ms.append((m.tc1 - m.ts1) / 1e6)

    def measured(self) -> float | None:
        # asked every control step; a new median only when a sample came (``on_timesync``
        # appends: the list's length names its content)
        n = len(self.samples_ms)
        if n != self._measured_n:
            d = self.samples_ms[-DELAY_SAMPLES:]
            self._measured = None if not d else max(0.0, float(np.median(d))) / 1e3
            self._measured_n = n
        return self._measured

    def retune(self, t: float, first: bool = False) -> None:
        """Give the controller the measured delay in whole control periods (below half a
        period nothing changes), at most once per ``DELAY_RETUNE_S``."""
        if not self.enabled:
            return
        d = self.measured()
        if d is None:
            return
        self.delay_s = d
        period = self.ctrl.period_s
        q = round(d / period) * period  # whole control periods, as the controller predicts
        if q != self.applied_delay_s and (first or t - self._set_t >= DELAY_RETUNE_S):
            self.ctrl.set_state_delay(q)
            self.applied_delay_s = q
            self._set_t = t
        self.time_shift_s = q
