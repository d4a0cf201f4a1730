"""Interop: MAVSDK-Python (PyPI ``mavsdk`` 4.x, the cmavsdk/ctypes API) flies simbridge.

connect -> health / is_armable -> arm -> offboard attitude rate -> offboard position NED
-> reach target -> stop offboard -> land -> auto-disarm. Real time x2 (MAVSDK's own
timeouts are wall-clock: 3 s heartbeat, 0.5 s command retries).
"""

from __future__ import annotations

import asyncio

import pytest

from simbridge_helpers import Simbridge, udp_client

mavsdk = pytest.importorskip("mavsdk")
# below importorskip on purpose: without mavsdk the module is skipped, not an ImportError
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import (  # noqa: E402
    AttitudeRate,
    OffboardAsync,
    PositionNedYaw,
)
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402

from tests.mavsdk_helpers import wait_until as _wait  # noqa: E402


async def _mode_if(tel, mode):
    m = FlightMode(int(await tel.flight_mode()))
    return m if m is mode else None


async def _fly(api_port: int) -> dict:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{api_port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None
        tel, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

        async def armable():
            h = await tel.health()
            return (
                h.is_armable
                and h.is_local_position_ok
                and h.is_home_position_ok
                and h.is_global_position_ok
            )

        await _wait(armable, 10.0, "health + is_armable")
        await action.arm()
        await _wait(tel.armed, 3.0, "armed")
        # attitude rates first: climb with 30 % more than hover thrust
        hover = 0.1415  # paper_quad, MPC_THR_HOVER
        await offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, hover * 1.3))
        await offboard.start()
        await _wait(tel.in_air, 5.0, "in air")
        await offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, hover))
        # then position NED
        await offboard.set_position_ned(PositionNedYaw(1.0, -1.0, -2.5, 30.0))

        async def at_target():
            pv = await tel.position_velocity_ned()
            p = pv.position
            return (
                abs(p.north_m - 1.0) < 0.15
                and abs(p.east_m + 1.0) < 0.15
                and abs(p.down_m + 2.5) < 0.15
            )

        await _wait(at_target, 15.0, "position target")
        pv = await tel.position_velocity_ned()
        mode_in_offboard = FlightMode(int(await tel.flight_mode()))
        await offboard.stop()
        mode_after_stop = await _wait(
            lambda: _mode_if(tel, FlightMode.HOLD), 3.0, "Hold after offboard stop"
        )
        await action.land()

        async def disarmed():
            return not await tel.armed()

        await _wait(disarmed, 20.0, "auto-disarm after landing")
        return {
            "pos": (pv.position.north_m, pv.position.east_m, pv.position.down_m),
            "mode_in_offboard": mode_in_offboard,
            "mode_after_stop": mode_after_stop,
        }


def test_mavsdk_connect_health_arm_offboard_land_disarm():
    gcs, gport = udp_client()
    api, aport = udp_client()
    api.close()  # MAVSDK listens on this port itself
    sb = Simbridge("--speed-factor", "2", "--vehicle", "paper_quad", gcs_port=gport, api_port=aport)
    try:
        result = asyncio.run(asyncio.wait_for(_fly(aport), 60.0))
    finally:
        rc, err = sb.stop()
    assert rc == 0, err
    assert result["mode_in_offboard"] is FlightMode.OFFBOARD
    assert result["mode_after_stop"] is FlightMode.HOLD
    n, e, d = result["pos"]
    assert abs(n - 1.0) < 0.15 and abs(e + 1.0) < 0.15 and abs(d + 2.5) < 0.15
