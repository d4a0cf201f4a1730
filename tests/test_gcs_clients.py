"""The real ground-station clients against a real simbridge (issue 13 item 7, not missions):
MAVSDK-Python (goto, orbit, set_current_speed, offboard global setpoints, set_rate_* for the
streams it asks for, parameter sets outside PX4's range and of a read-only one) and MAVProxy
1.8 (parameter download at connect and ``param fetch``, the mode change that works).
Wall-clock bounds only where the clients' own timeouts are what is tested; MAVSDK runs the
vehicle at x2 real time."""

from __future__ import annotations

import asyncio
import math
import os
import subprocess
import sys
import threading
import time

import MAVProxy  # noqa: F401 - the test extra installs it; without it this module fails
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, OrbitYawBehavior
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionGlobalYaw
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from simbridge_helpers import Simbridge, free_port
from tests.mavsdk_helpers import wait_until as _wait  # noqa: E402
from tests.simbridge_helpers import make_core

EARTH_R_M = 6378137.0


async def _outcome(coro, timeout_s: float = 5.0) -> tuple[str, float]:
    """("ok" or the exception's text, wall seconds) of one MAVSDK call."""
    t0 = time.monotonic()
    try:
        await asyncio.wait_for(coro, timeout_s)
        return "ok", time.monotonic() - t0
    except Exception as e:  # noqa: BLE001 - MAVSDK raises one error class per plugin
        return f"{type(e).__name__}: {e}", time.monotonic() - t0


def _offset(lat: float, lon: float, n: float, e: float) -> tuple[float, float]:
    dlat = math.degrees(n / EARTH_R_M)
    dlon = math.degrees(e / (EARTH_R_M * math.cos(math.radians(lat))))
    return lat + dlat, lon + dlon


def _dist_m(lat0, lon0, lat1, lon1) -> float:
    n = math.radians(lat1 - lat0) * EARTH_R_M
    e = math.radians(lon1 - lon0) * EARTH_R_M * math.cos(math.radians(lat0))
    return math.hypot(n, e)


async def _arrived(get, arrived, timeout_s: float = 3.0):
    """MAVSDK hands out a default value (NaN, 0) until the first message has arrived: the
    first value that ``arrived`` accepts, else the last one after ``timeout_s``."""
    end = time.monotonic() + timeout_s
    while True:
        v = await get()
        if arrived(v) or time.monotonic() > end:
            return v
        await asyncio.sleep(0.05)


async def _session(api_port: int) -> dict:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    res: dict = {}
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{api_port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        tel, action, param = TelemetryAsync(system), ActionAsync(system), ParamAsync(system)
        offboard = OffboardAsync(system)

        async def armable():
            h = await tel.health()
            return h.is_armable and h.is_global_position_ok and h.is_home_position_ok

        await _wait(armable, 10.0, "health + is_armable")
        # streams MAVSDK asks for: PX4's are answered, the others refused at once
        rates = {
            "rc_status": tel.set_rate_rc_status,
            "scaled_imu": tel.set_rate_scaled_imu,
            "actuator_output_status": tel.set_rate_actuator_output_status,
            "ground_truth": tel.set_rate_ground_truth,
            "raw_imu": tel.set_rate_raw_imu,
            "distance_sensor": tel.set_rate_distance_sensor,
        }
        for name, set_rate in rates.items():
            res[f"rate_{name}"] = await _outcome(set_rate(10.0))
        imu = await _arrived(tel.scaled_imu, lambda m: math.isfinite(m.acceleration_frd.down_m_s2))
        res["scaled_imu_z"] = imu.acceleration_frd.down_m_s2
        res["rc_available"] = (await asyncio.wait_for(tel.rc_status(), 3.0)).is_available
        res["outputs"] = (await _arrived(tel.actuator_output_status, lambda m: m.active)).active
        # a set outside PX4's metadata range: stored and echoed, as PX4 (was: TIMEOUT)
        res["param_out_of_range"] = await _outcome(param.set_param_float("MPC_XY_CRUISE", 25.0))
        res["param_back"] = await param.get_param_float("MPC_XY_CRUISE")
        # read-only in simbridge: refused with PARAM_ERROR READ_ONLY and the old value echoed
        res["param_readonly"] = await _outcome(param.set_param_int("IMU_GYRO_RATEMAX", 1000), 8.0)
        await param.set_param_float("MPC_XY_CRUISE", 5.0)
        # take off, then go to a place 15 m north, 8 m east, 5 m above home
        await action.set_takeoff_altitude(3.0)
        await action.arm()
        await action.takeoff()

        async def hold_at_altitude():
            p = await tel.position()
            m = FlightMode(int(await tel.flight_mode()))
            return m is FlightMode.HOLD and abs(p.relative_altitude_m - 3.0) < 0.3

        await _wait(hold_at_altitude, 15.0, "Hold after take-off")
        home = await tel.home()
        lat, lon = _offset(home.latitude_deg, home.longitude_deg, 15.0, 8.0)
        alt = home.absolute_altitude_m + 5.0
        await action.goto_location(lat, lon, alt, 0.0)

        async def at_goto():
            p = await tel.position()
            d = _dist_m(lat, lon, p.latitude_deg, p.longitude_deg)
            return d < 0.3 and abs(p.absolute_altitude_m - alt) < 0.3

        await _wait(at_goto, 20.0, "go-to target")
        res["mode_after_goto"] = FlightMode(int(await tel.flight_mode()))
        res["set_current_speed"] = await _outcome(action.set_current_speed(3.0))
        # orbit 6 m around the go-to point at 2 m/s
        await action.do_orbit(
            6.0, 2.0, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER, lat, lon, float("nan")
        )
        await asyncio.sleep(5.0)  # approach (10 s of vehicle time at x2)
        radii, speeds = [], []
        for _ in range(20):
            p = await tel.position()
            v = await tel.velocity_ned()
            radii.append(_dist_m(lat, lon, p.latitude_deg, p.longitude_deg))
            speeds.append(math.hypot(v.north_m_s, v.east_m_s))
            await asyncio.sleep(0.2)
        res["orbit_radius"] = (min(radii), max(radii))
        res["orbit_speed"] = sum(speeds) / len(speeds)
        # offboard with global setpoints only (was: dropped, "no setpoint stream")
        glat, glon = _offset(home.latitude_deg, home.longitude_deg, 5.0, -4.0)
        rel = PositionGlobalYaw.AltitudeType.REL_HOME
        await offboard.set_position_global(PositionGlobalYaw(glat, glon, 4.0, 90.0, rel))
        res["offboard_start"] = await _outcome(offboard.start())

        async def at_global():
            p = await tel.position()
            d = _dist_m(glat, glon, p.latitude_deg, p.longitude_deg)
            return d < 0.3 and abs(p.relative_altitude_m - 4.0) < 0.3

        await _wait(at_global, 20.0, "global offboard target")
        res["mode_global"] = FlightMode(int(await tel.flight_mode()))
        res["heading_global"] = (await tel.heading()).heading_deg
        await offboard.stop()
        await action.land()

        async def disarmed():
            return not await tel.armed()

        await _wait(disarmed, 30.0, "auto-disarm after landing")
    return res


@pytest.mark.xdist_group("gcs_clients")
def test_mavsdk_goto_orbit_speed_streams_and_params_against_simbridge():
    gport, aport = free_port(), free_port()
    sb = Simbridge("--speed-factor", "2", "--vehicle", "iris_x", gcs_port=gport, api_port=aport)
    try:
        res = asyncio.run(asyncio.wait_for(_session(aport), 120.0))
    finally:
        rc, err = sb.stop()
    assert rc == 0, err
    for name in ("rc_status", "scaled_imu", "actuator_output_status", "ground_truth"):
        assert res[f"rate_{name}"][0] == "ok", (name, res[f"rate_{name}"])
    for name in ("raw_imu", "distance_sensor"):  # PX4 has no RAW_IMU; simbridge no rangefinder
        what, seconds = res[f"rate_{name}"]
        assert what != "ok" and seconds < 2.0, (name, what, seconds)
    assert res["scaled_imu_z"] == pytest.approx(-9.8, abs=0.3)  # specific force, FRD
    assert res["rc_available"] is False and res["outputs"] == 0b1111
    assert res["param_out_of_range"][0] == "ok" and res["param_back"] == pytest.approx(25.0)
    what, seconds = res["param_readonly"]  # MAVSDK reads PARAM_ERROR: no retries to TIMEOUT
    assert "READ_ONLY" in what and seconds < 1.0, res["param_readonly"]
    assert res["mode_after_goto"] is FlightMode.HOLD
    assert res["set_current_speed"][0] == "ok"
    lo, hi = res["orbit_radius"]
    assert 5.5 < lo and hi < 6.5, res["orbit_radius"]
    assert res["orbit_speed"] == pytest.approx(2.0, abs=0.3)
    assert res["offboard_start"][0] == "ok" and res["mode_global"] is FlightMode.OFFBOARD
    assert res["heading_global"] == pytest.approx(90.0, abs=3.0)


class _MAVProxy:
    """MAVProxy 1.8 on the GCS link, its console read line by line with wall-clock stamps."""

    def __init__(self, gcs_port: int, cwd, *extra: str):
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "MAVProxy.mavproxy",
                f"--master=udpin:127.0.0.1:{gcs_port}",
                "--nowait",
                "--default-modules=param,ftp,mode,cmdlong",
                *extra,
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
            cwd=cwd,
        )
        self.lines: list[tuple[float, str]] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append((time.monotonic(), line.rstrip()))

    def send(self, command: str) -> float:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return time.monotonic()

    def wait_for(self, text: str, timeout_s: float, count: int = 1) -> float:
        """The stamp of the ``count``-th line containing ``text``."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            hits = [t for t, line in list(self.lines) if text in line]
            if len(hits) >= count:
                return hits[count - 1]
            time.sleep(0.02)
        raise AssertionError(f"MAVProxy never said {text!r}: {[s for _, s in self.lines]}")

    def close(self) -> None:
        self.proc.kill()
        self.proc.wait(5)


# MAVProxy counts the vehicle's parameters without _HASH_CHECK (it saves that one too)
RECEIVED_ALL = f"Received {len(make_core().params)} parameters"


@pytest.mark.xdist_group("gcs_clients")
def test_mavproxy_param_download_is_fast_and_the_working_mode_command(tmp_path):
    gport, aport = free_port(), free_port()
    sb = Simbridge("--speed-factor", "1", gcs_port=gport, api_port=aport)
    mp = _MAVProxy(gport, tmp_path)
    try:
        online = mp.wait_for("online system 1", 20.0)
        # the download MAVProxy starts at connect: FTP first (@PARAM/param.pck), simbridge
        # NAKs at once (PX4: kErrFileNotFound), then PARAM_REQUEST_LIST. MAVProxy's own 1 Hz
        # param/FTP cadence makes it ~2 s; it was ~13 s (the FTP timeout) before issue 13
        got = mp.wait_for(RECEIVED_ALL, 10.0)
        assert got - online < 3.0, got - online
        sent = mp.send("param fetch")
        got = mp.wait_for(RECEIVED_ALL, 5.0, count=2)
        # MAVProxy's console acts on its 1 Hz cadence: 1.0 or 2.0 s seen (was 9.6 s); the
        # vehicle's own part is the test below (all parameters within 0.2 s)
        assert got - sent < 2.5, got - sent
        # `mode LOITER` fails inside MAVProxy 1.8 + pymavlink 2.4 for any PX4 (px4_map gives a
        # tuple that set_mode_px4 sends as param1); DO_SET_MODE by COMMAND_LONG works
        mp.send("long DO_SET_MODE 1 4 6")  # Land (disarmed: accepted)
        mp.wait_for("Mode LAND", 5.0)
        mp.send("long DO_SET_MODE 1 4 3")  # Hold
        mp.wait_for("Mode LOITER", 5.0, count=2)
    finally:
        mp.close()
        rc, err = sb.stop()
    assert rc == 0, err
    assert (tmp_path / "mav.parm").exists()  # MAVProxy saved what it downloaded


def test_the_whole_parameter_list_arrives_within_a_fifth_of_a_second_over_udp():
    """PARAM_REQUEST_LIST from a pymavlink GCS: _HASH_CHECK and every parameter, at once (PX4
    streams them as fast as the link allows; MAVProxy's own cadence is what its figures show)."""
    from pymavlink import mavutil

    gport, aport = free_port(), free_port()
    sb = Simbridge("--speed-factor", "1", gcs_port=gport, api_port=aport)
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gport}", source_system=255)
    try:
        assert m.wait_heartbeat(timeout=10) is not None
        n = len(make_core().params)
        t0 = time.monotonic()
        m.mav.param_request_list_send(1, 1)
        names: set[str] = set()
        while len(names) < n + 1 and time.monotonic() - t0 < 2.0:
            msg = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if msg is not None:
                names.add(msg.param_id)
        took = time.monotonic() - t0
    finally:
        m.close()
        rc, err = sb.stop()
    assert rc == 0, err
    assert len(names) == n + 1 and "_HASH_CHECK" in names, (len(names), n)
    assert took < 0.2, took  # measured 3-13 ms
