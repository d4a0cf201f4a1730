"""The live dashboard, drawn by a separate process so that it never slows the control loop.

The control loop calls ``LiveDashboard.push(snapshot)`` (non-blocking: at most 10 per second
are even pickled; if the drawing process is behind, the snapshot is dropped). The child
process redraws with ``offboard.dashboard.render`` in a rich ``Live`` on a terminal, or
prints ``render_line`` once a second when stderr is not a terminal. ``monitor(url)`` is a
read-only dashboard for any MAVLink vehicle (simbridge or a real PX4), fed by
``offboard.link.ClientLink``.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import queue
import sys
import time

from offboard import dashboard as db


def _draw(q: mp.Queue, tty: bool) -> None:
    from rich.console import Console
    from rich.live import Live

    console = Console(stderr=True, force_terminal=tty)
    last_line = 0.0
    if tty:
        with Live(console=console, auto_refresh=False, transient=False) as live:
            while True:
                s = q.get()
                if s is None:
                    return
                live.update(db.render(s), refresh=True)
    while True:
        s = q.get()
        if s is None:
            return
        now = time.monotonic()
        if now - last_line >= 1.0:
            last_line = now
            print(db.render_line(s), file=sys.stderr, flush=True)


class LiveDashboard:
    def __init__(self, max_hz: float = 10.0, tty: bool | None = None):
        self.tty = sys.stderr.isatty() if tty is None else tty
        self.rate = db.DashboardRate(min(max_hz, 10.0))
        ctx = mp.get_context("spawn")
        self._q: mp.Queue = ctx.Queue(maxsize=2)
        self._proc = ctx.Process(target=_draw, args=(self._q, self.tty), daemon=True)
        self._proc.start()
        self.dropped = 0

    def due(self) -> bool:
        return self.rate.due()

    def push(self, snapshot: db.Snapshot) -> None:
        try:
            self._q.put_nowait(snapshot)
        except queue.Full:
            self.dropped += 1

    def close(self) -> None:
        try:
            self._q.put(None, timeout=1.0)
        except queue.Full:
            pass
        self._proc.join(3.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(1.0)


STATUS_NAMES = {
    0: "UNINIT",
    1: "BOOT",
    2: "CALIBRATING",
    3: "STANDBY",
    4: "ACTIVE",
    5: "CRITICAL",
    6: "EMERGENCY",
    7: "POWEROFF",
    8: "TERMINATION",
}


def link_snapshot(
    link, *, rates_hz: dict | None = None, now: float | None = None, **kw
) -> db.Snapshot:
    """Vehicle and link fields of a snapshot from what a ClientLink knows."""
    v = link.vehicle
    now = time.monotonic() if now is None else now
    failsafe = ""
    if v.system_status == 5:
        texts = [t for (_, _, t) in link.statustexts if "ailsafe" in t]
        failsafe = texts[-1] if texts else "CRITICAL"
    st = link.state()
    fields = dict(
        mode=v.mode if v.heartbeat_wall_s is not None else "NO HEARTBEAT",
        armed=v.armed,
        system_status=STATUS_NAMES.get(v.system_status, str(v.system_status)),
        failsafe=failsafe,
        stream_rates_hz=rates_hz or {},
        packets_lost=link.stats.lost,
        heartbeat_age_s=(now - v.heartbeat_wall_s) if v.heartbeat_wall_s is not None else math.inf,
    )
    if st is not None and "pos_ned_m" not in kw:
        t, x = st
        fields.update(
            t_s=t,
            pos_ned_m=tuple(float(c) for c in x[0:3]),
            quat_wxyz=tuple(float(c) for c in x[6:10]),
        )
    fields.update(kw)
    return db.Snapshot(**fields)


class RateMeter:
    """Messages per second per type over the last window (for the link-health panel)."""

    def __init__(self, window_s: float = 2.0):
        self.window = window_s
        self._t0 = None
        self._c0: dict = {}
        self.rates: dict = {}

    def update(self, counts: dict, now: float) -> dict:
        if self._t0 is None:
            self._t0, self._c0 = now, dict(counts)
        elif now - self._t0 >= self.window:
            dt = now - self._t0
            self.rates = {k: (n - self._c0.get(k, 0)) / dt for k, n in counts.items()}
            self._t0, self._c0 = now, dict(counts)
        return self.rates


def monitor(url: str, duration_s: float | None = None, dash: LiveDashboard | None = None) -> int:
    """Read-only: listen on ``url`` and show the vehicle until Ctrl-C (or ``duration_s``).

    It commands nothing; like QGroundControl it sends a GCS HEARTBEAT once a second, which
    tells simbridge (and PX4) that a ground station listens on this link."""
    from pymavlink.dialects.v20 import common as M

    from offboard.link import ClientLink
    from offboard.mavclient import UdpTransport

    tr = UdpTransport(url)
    link = ClientLink()
    own = dash is None
    dash = dash or LiveDashboard()
    meter = RateMeter()
    end = None if duration_s is None else time.monotonic() + duration_s
    try:
        next_hb = 0.0
        while end is None or time.monotonic() < end:
            now = time.monotonic()
            for d in tr.recv(0.05):
                link.receive(d, now)
            if now >= next_hb and tr.peer is not None:
                tr.send(
                    link.pack(
                        M.MAVLink_heartbeat_message(
                            M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3
                        )
                    )
                )
                next_hb = now + 1.0
            if dash.due():
                dash.push(
                    link_snapshot(
                        link,
                        rates_hz=meter.update(link.stats.rx_by_type, now),
                        now=now,
                        controller="monitor (read-only)",
                    )
                )
    except KeyboardInterrupt:
        pass
    finally:
        tr.close()
        if own:
            dash.close()
    return 0
