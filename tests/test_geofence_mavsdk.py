"""A geofence breach with a real client (issue 13 item 7): MAVSDK-Python uploads an inclusion
square of 30 m about home, sets GF_ACTION 3 (Return), takes off and goes to a place 40 m
north. The vehicle stops at the fence (Hold for COM_FAIL_ACT_T, as PX4's failsafe framework
delays Return), then returns home and lands (PX4 ``geofence.cpp``, ``failsafe.cpp``
``fromGfActParam``). Real time x2: MAVSDK's timeouts are wall-clock."""

from __future__ import annotations

import asyncio
import math

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.geofence import FenceType, GeofenceAsync, GeofenceData, Point, Polygon
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from simbridge_helpers import Simbridge, free_port
from tests.mavsdk_helpers import wait_until as _wait  # noqa: E402
from tests.test_mission_clients import latlon

HALF_SIDE_M = 15.0


async def _breach(api_port: int) -> dict:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{api_port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        tel, action = TelemetryAsync(system), ActionAsync(system)
        fence, param = GeofenceAsync(system), ParamAsync(system)
        h = HALF_SIDE_M
        square = [Point(*latlon(n, e)) for n, e in ((h, h), (h, -h), (-h, -h), (-h, h))]
        await fence.upload_geofence(GeofenceData([Polygon(square, FenceType.INCLUSION)], []))
        await param.set_param_int("GF_ACTION", 3)
        await param.set_param_float("RTL_RETURN_ALT", 5.0)  # PX4's 60 m: a long descent

        async def armable():
            s = await tel.health()
            return s.is_armable and s.is_global_position_ok and s.is_home_position_ok

        await _wait(armable, 10.0, "health + is_armable")
        await action.set_takeoff_altitude(3.0)
        await action.arm()
        await action.takeoff()

        async def hovering():
            p = await tel.position()
            m = FlightMode(int(await tel.flight_mode()))
            return m is FlightMode.HOLD and abs(p.relative_altitude_m - 3.0) < 0.3

        await _wait(hovering, 15.0, "Hold after take-off")
        home = await tel.home()
        lat, lon = latlon(40.0, 0.0)
        await action.goto_location(lat, lon, home.absolute_altitude_m + 3.0, float("nan"))
        modes, north_max = [], 0.0

        async def landed_home():
            nonlocal north_max
            m = FlightMode(int(await tel.flight_mode()))
            if not modes or modes[-1] is not m:
                modes.append(m)
            pv = await tel.position_velocity_ned()
            north_max = max(north_max, pv.position.north_m)
            return m is FlightMode.RETURN_TO_LAUNCH and not await tel.in_air()

        try:
            await _wait(landed_home, 60.0, "Return home and land", poll_s=0.05)
        except AssertionError as e:
            pv = await tel.position_velocity_ned()
            raise AssertionError(f"{e}: modes {modes}, north max {north_max}, at {pv}") from None
        pv = await tel.position_velocity_ned()
        return {"modes": modes, "north_max": north_max, "end": pv.position}


@pytest.mark.xdist_group("gcs_clients")
def test_mavsdk_fence_upload_then_breach_holds_then_returns_and_lands():
    gport, aport = free_port(), free_port()
    sb = Simbridge("--speed-factor", "2", "--vehicle", "paper_quad", gcs_port=gport, api_port=aport)
    try:
        r = asyncio.run(asyncio.wait_for(_breach(aport), 120.0))
    finally:
        rc, err = sb.stop()
    assert rc == 0, err
    # Hold (the go-to and the delayed action's Hold), then Return; the vehicle brakes from the
    # go-to's speed at the fence (no GF_PREDICT, as PX4's default), so it stops a few m past it
    assert r["modes"][0] is FlightMode.HOLD and r["modes"][-1] is FlightMode.RETURN_TO_LAUNCH
    assert HALF_SIDE_M - 1.0 < r["north_max"] < HALF_SIDE_M + 6.0, r["north_max"]
    assert math.hypot(r["end"].north_m, r["end"].east_m) < 1.0
