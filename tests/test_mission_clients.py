"""Missions with a real client: MAVSDK-Python (PyPI ``mavsdk`` 4.x) uploads a mission to a
``simbridge`` subprocess, arms, starts it, follows its progress to "finished" and downloads it
back (equal to the upload); then clears it. Real time x2 (MAVSDK's timeouts are wall-clock).
MAVProxy (PyPI ``mavproxy``, the test extra) ``wp load`` of a QGC WPL file and ``wp list``."""

from __future__ import annotations

import asyncio
import math
import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from simbridge_helpers import Simbridge, udp_client

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.geofence import (  # noqa: E402
    Circle,
    FenceType,
    GeofenceAsync,
    GeofenceData,
    Point,
    Polygon,
)
from mavsdk.asyncio.plugins.mission import (  # noqa: E402
    MissionAsync,
    MissionItem,
    MissionPlan,
)
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

from tests.mavsdk_helpers import wait_until as _wait  # noqa: E402

HOME = (47.397742, 8.545594)  # simbridge's default home (PX4 SITL's)
R = 6378137.0


def latlon(n: float, e: float) -> tuple[float, float]:
    lat = HOME[0] + math.degrees(n / R)
    lon = HOME[1] + math.degrees(e / (R * math.cos(math.radians(HOME[0]))))
    return lat, lon


def waypoint(n, e, alt, **kw) -> MissionItem:
    lat, lon = latlon(n, e)
    args = dict(
        latitude_deg=lat,
        longitude_deg=lon,
        relative_altitude_m=alt,
        speed_m_s=float("nan"),
        is_fly_through=False,
        acceptance_radius_m=1.0,
        yaw_deg=float("nan"),
        loiter_time_s=float("nan"),
    )
    args.update(kw)
    return MissionItem(**args)


async def _mission(api_port: int) -> dict:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{api_port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None
        tel, action, mission = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)
        items = [
            waypoint(0.0, 0.0, 3.0),
            waypoint(6.0, 0.0, 3.0, speed_m_s=3.0),
            waypoint(6.0, 6.0, 4.0, yaw_deg=90.0, loiter_time_s=1.0),
            waypoint(0.0, 6.0, 3.0),
        ]
        await mission.upload_mission(MissionPlan(items))
        back = await mission.download_mission()
        # the fence list: stored and served (acting on it is the geofence's)
        fence = GeofenceAsync(system)
        square = [
            Point(*latlon(n, e)) for n, e in ((100, 100), (100, -100), (-100, -100), (-100, 100))
        ]
        data = GeofenceData(
            [Polygon(square, FenceType.INCLUSION)],
            [Circle(Point(*latlon(50, 50)), 5.0, FenceType.EXCLUSION)],
        )
        await fence.upload_geofence(data)
        fence_back = await fence.download_geofence()

        async def armable():
            h = await tel.health()
            return h.is_armable and h.is_global_position_ok and h.is_home_position_ok

        await _wait(armable, 10.0, "health + is_armable")
        await action.arm()
        await mission.start_mission()
        seen = []

        async def finished():
            p = await mission.mission_progress()
            if not seen or (p.current, p.total) != seen[-1]:
                seen.append((p.current, p.total))
            return await mission.is_mission_finished()

        await _wait(finished, 60.0, "mission finished", poll_s=0.2)
        pv = await tel.position_velocity_ned()
        await mission.clear_mission()
        cleared = await mission.download_mission()
        await action.land()

        async def disarmed():
            return not await tel.armed()

        await _wait(disarmed, 30.0, "auto-disarm after landing")
        return {
            "up": items,
            "back": back.mission_items,
            "progress": seen,
            "pos": (pv.position.north_m, pv.position.east_m, pv.position.down_m),
            "cleared": cleared.mission_items,
            "fence_up": data,
            "fence_back": fence_back,
        }


def _same(a: MissionItem, b: MissionItem) -> bool:
    def eq(x, y, tol):
        return (x != x and y != y) or abs(x - y) <= tol

    return (
        eq(a.latitude_deg, b.latitude_deg, 1e-7)
        and eq(a.longitude_deg, b.longitude_deg, 1e-7)
        and eq(a.relative_altitude_m, b.relative_altitude_m, 1e-4)
        and eq(a.speed_m_s, b.speed_m_s, 1e-4)
        and eq(a.yaw_deg, b.yaw_deg, 1e-4)
        and eq(a.loiter_time_s, b.loiter_time_s, 1e-4)
        and eq(a.acceptance_radius_m, b.acceptance_radius_m, 1e-4)
        and a.is_fly_through == b.is_fly_through
    )


def test_mavsdk_mission_upload_start_progress_finished_download_equals_upload_clear():
    gcs, gport = udp_client()
    api, aport = udp_client()
    api.close()  # MAVSDK listens on this port itself
    sb = Simbridge("--speed-factor", "2", "--vehicle", "paper_quad", gcs_port=gport, api_port=aport)
    try:
        r = asyncio.run(asyncio.wait_for(_mission(aport), 120.0))
    finally:
        rc, err = sb.stop()
    assert rc == 0, err
    assert len(r["back"]) == len(r["up"]) == 4
    assert all(_same(a, b) for a, b in zip(r["up"], r["back"])), [vars(b) for b in r["back"]]
    # progress counts up through every item to "finished"
    currents = [c for c, _ in r["progress"]]
    assert {t for _, t in r["progress"]} == {4}
    assert currents == sorted(currents) and currents[-1] in (3, 4) and len(set(currents)) >= 3
    n, e, d = r["pos"]
    assert math.hypot(n - 0.0, e - 6.0) < 1.5 and abs(d + 3.0) < 1.0
    assert r["cleared"] == []
    up, back = r["fence_up"], r["fence_back"]
    assert len(back.polygons) == 1 and len(back.circles) == 1
    assert back.polygons[0].fence_type == FenceType.INCLUSION
    assert [
        (round(p.latitude_deg, 7), round(p.longitude_deg, 7)) for p in back.polygons[0].points
    ] == [(round(p.latitude_deg, 7), round(p.longitude_deg, 7)) for p in up.polygons[0].points]
    c = back.circles[0]
    assert c.fence_type == FenceType.EXCLUSION and abs(c.radius - 5.0) < 1e-4


# ------------------------------------------------------------------ MAVProxy
WPL = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t488.0\t1
1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t3.0\t1
2\t0\t3\t16\t0\t0\t0\t0\t47.3978\t8.5456\t5.0\t1
3\t0\t3\t21\t0\t0\t0\t0\t47.3978\t8.5457\t0.0\t1
"""


def mavproxy_exe() -> str:
    """MAVProxy from the test extra (next to this interpreter), or $MAVPROXY."""
    exe = os.environ.get("MAVPROXY") or str(Path(sys.executable).with_name("mavproxy.py"))
    assert Path(exe).exists(), f"MAVProxy not found at {exe}: pip install -e '.[test]'"
    return exe


class Console:
    """A MAVProxy process driven through its stdin, its output read by a thread."""

    def __init__(self, args: list[str], cwd: Path):
        self.proc = subprocess.Popen(
            args,
            cwd=cwd,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: queue.Queue = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def send(self, cmd: str) -> None:
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()

    def expect(self, text: str, timeout_s: float) -> list[str]:
        """The lines up to the first one containing ``text``."""
        got: list[str] = []
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                continue
            got.append(line)
            self.seen.append(line)
            if text in line:
                return got
        raise AssertionError(f"MAVProxy never said {text!r}; it said: {self.seen[-30:]}")

    def close(self) -> None:
        try:
            self.send("exit")
            self.proc.wait(timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait()


def test_mavproxy_wp_load_then_wp_list_reads_the_items_back(tmp_path):
    (tmp_path / "mission.txt").write_text(WPL)
    gcs, gport = udp_client()
    gcs.close()  # MAVProxy listens on the GCS port itself
    api, aport = udp_client()
    sb = Simbridge("--vehicle", "paper_quad", gcs_port=gport, api_port=aport)
    con = Console(
        [mavproxy_exe(), f"--master=udpin:127.0.0.1:{gport}", "--cmd=set requireexit True"],
        tmp_path,
    )
    try:
        con.expect("online system 1", 20.0)
        con.send("wp load mission.txt")
        con.expect("Sent all 4 waypoints", 20.0)
        ack = con.expect("Got MISSION_ACK", 10.0)[-1]
        con.send("wp list")
        listed = con.expect("Saved 4 waypoints", 20.0)
    finally:
        con.close()
        api.close()
        rc, err = sb.stop()
    assert rc == 0, err
    assert "ACCEPTED" in ack
    rows = [line.split() for line in listed if line[:3] in ("16 ", "22 ", "21 ")]
    assert [int(r[0]) for r in rows] == [16, 22, 16, 21]
    assert [float(r[4]) for r in rows] == [488.0, 3.0, 5.0, 0.0]
    assert [(float(r[2]), float(r[3])) for r in rows[2:]] == [
        (pytest.approx(47.3978, abs=1e-7), pytest.approx(8.5456, abs=1e-7)),
        (pytest.approx(47.3978, abs=1e-7), pytest.approx(8.5457, abs=1e-7)),
    ]
    saved = (tmp_path / "way.txt").read_text().splitlines()
    assert len(saved) == 5 and saved[0].startswith("QGC WPL 110")


# a square inclusion polygon about home and an exclusion circle, as MAVProxy's `fence load`
# reads them (QGC WPL 110 rows of MAV_MISSION_TYPE_FENCE items; frame 0: global)
FENCE_WPL = """QGC WPL 110
0\t0\t0\t5001\t4\t0\t0\t0\t47.398\t8.546\t0\t1
1\t0\t0\t5001\t4\t0\t0\t0\t47.398\t8.545\t0\t1
2\t0\t0\t5001\t4\t0\t0\t0\t47.397\t8.545\t0\t1
3\t0\t0\t5001\t4\t0\t0\t0\t47.397\t8.546\t0\t1
4\t0\t0\t5004\t5\t0\t0\t0\t47.3978\t8.5458\t0\t1
"""


def test_mavproxy_fence_load_then_fence_list_reads_the_fence_back(tmp_path):
    (tmp_path / "fence.txt").write_text(FENCE_WPL)
    gcs, gport = udp_client()
    gcs.close()
    api, aport = udp_client()
    sb = Simbridge("--vehicle", "paper_quad", gcs_port=gport, api_port=aport)
    con = Console(
        [mavproxy_exe(), f"--master=udpin:127.0.0.1:{gport}", "--cmd=set requireexit True"],
        tmp_path,
    )
    try:
        con.expect("online system 1", 20.0)
        con.send("fence load fence.txt")
        ack = con.expect("Got MISSION_ACK", 20.0)[-1]
        con.send("fence list")
        listed = con.expect("Saved 5 fence items", 20.0)
    finally:
        con.close()
        api.close()
        rc, err = sb.stop()
    assert rc == 0, err
    assert "TYPE_FENCE: ACCEPTED" in ack
    rows = [line.split() for line in listed if line[:5] in ("5001 ", "5004 ")]
    assert [int(r[0]) for r in rows] == [5001] * 4 + [5004]
    assert [r[5] for r in rows] == ["p1=4.0"] * 4 + ["p1=5.0"]
    assert (float(rows[0][2]), float(rows[0][3])) == (
        pytest.approx(47.398, abs=1e-7),
        pytest.approx(8.546, abs=1e-7),
    )
