"""Shared by the mission tests: items built as a client builds them, and an upload / download
through the core's mission protocol (in memory, packed and decoded as over UDP)."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as M

from simbridge.autopilot.messages import geo
from simbridge.core import API, VehicleCore
from tests.simbridge_helpers import Client, of_type

NAN = float("nan")
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def item(
    core: VehicleCore,
    seq: int,
    cmd: int,
    n: float = 0.0,
    e: float = 0.0,
    alt: float = 0.0,
    p1: float = 0.0,
    p2: float = 0.0,
    p3: float = 0.0,
    p4: float = NAN,
    frame: int = REL,
    mission_type: int = 0,
    current: int = 0,
):
    """A MISSION_ITEM_INT at (n, e) metres from the local origin, ``alt`` in ``frame``."""
    lat, lon, _ = geo(core.snapshot.site, n, e, 0.0)
    if frame == M.MAV_FRAME_MISSION:
        lat = lon = 0
    return M.MAVLink_mission_item_int_message(
        1, 1, seq, frame, cmd, current, 1, p1, p2, p3, p4, lat, lon, alt, mission_type
    )


def upload(cl: Client, items: list, mission_type: int = 0, link: int = API) -> list:
    """MISSION_COUNT, then each item the vehicle asks for; returns everything it sent."""
    out = cl.send(M.MAVLink_mission_count_message(1, 1, len(items), mission_type), link)
    allout = list(out)
    while True:
        reqs = of_type(out, "MISSION_REQUEST_INT")
        if not reqs:
            return allout
        out = cl.send(items[reqs[-1].seq], link)
        allout += out


def download(cl: Client, mission_type: int = 0, link: int = API) -> list:
    """MISSION_REQUEST_LIST, each item by MISSION_REQUEST_INT, the final ACK; the items."""
    out = cl.send(M.MAVLink_mission_request_list_message(1, 1, mission_type), link)
    (count,) = of_type(out, "MISSION_COUNT")
    got = []
    for seq in range(count.count):
        out = cl.send(M.MAVLink_mission_request_int_message(1, 1, seq, mission_type), link)
        (it,) = of_type(out, "MISSION_ITEM_INT")
        got.append(it)
    cl.send(M.MAVLink_mission_ack_message(1, 1, M.MAV_MISSION_ACCEPTED, mission_type), link)
    return got


def fields(m) -> tuple:
    """What must survive a round trip (NaN compared as NaN)."""
    vals = (m.seq, m.frame, m.command, m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z)
    return tuple("nan" if v != v else v for v in vals) + (m.autocontinue, m.mission_type)
