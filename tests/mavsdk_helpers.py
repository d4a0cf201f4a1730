"""Shared by the tests that drive a real MAVSDK-Python client against a simbridge process:
MAVSDK's calls are coroutines that return the latest value, so a test polls for a condition
(wall-clock timeouts: MAVSDK's own are wall-clock too)."""

from __future__ import annotations

import asyncio
import time


async def wait_until(pred, timeout_s: float, what: str, poll_s: float = 0.1):
    """Poll the coroutine function ``pred`` until it returns something true; return that."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v = await pred()
        if v:
            return v
        await asyncio.sleep(poll_s)
    raise AssertionError(f"timed out waiting for {what}")
