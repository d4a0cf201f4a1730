"""A flight under a datagram flood, over real loopback UDP: simbridge in lockstep (a
subprocess), the offboard MAVLink client in this process, and ``python -m tools.flood send`` as a
third process firing >= 100 k garbage and valid-but-wrong datagrams at both simbridge links
as fast as one socket goes, from the start of the mission phase.

The flooder outruns simbridge by far, so the kernel drops most datagrams at simbridge's
full socket buffers - the client's setpoints among them. The shipped client sends each
lockstep setpoint once and waits 5 s for the state (a stall: see the README's Reliability
section); the client flown here re-sends it after 0.5 s without an answer
(``flood.resending_flight_class``). Everything the flood delivers is rejected, so the
flight is the clean one: same RMSE (the test allows the issue's 10 %), simbridge's memory
the same. The full helix under a longer flood is ``python -m tools.flood``.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tools import flood

ROOT = Path(__file__).resolve().parent.parent

FLOOD_DATAGRAMS = 150_000


@pytest.fixture(scope="module")
def short_helix(tmp_path_factory) -> str:
    """The helix mission, first 6 s (the same trajectory; the whole one is for tools/flood.py)."""
    text = (ROOT / "configs" / "missions" / "helix.yaml").read_text()
    text = text.replace("duration_s: 42.0", "duration_s: 6.0").replace(
        "name: helix", "name: helix6"
    )
    assert "duration_s: 6.0" in text
    p = tmp_path_factory.mktemp("missions") / "helix6.yaml"
    p.write_text(text)
    return str(p)


def _rejections(summary: str) -> dict[str, int]:
    line = summary.splitlines()[-1]
    assert "rejections:" in line, summary
    return {k: int(v) for k, v in re.findall(r"(\w+) (\d+)", line.split("rejections:")[1])}


def test_flight_completes_under_a_flood_with_the_clean_rmse_and_bounded_memory(short_helix):
    # the reference is the shipped client (sends each lockstep setpoint once, waits 5 s): the
    # clean flight whatever the load. The re-sending client re-sends after 0.5 s of wall time
    # without the state, and a loaded machine (make test-loaded, other work) delays a state
    # that long with no datagram lost: that re-send advanced a quantum the clean run must not
    # have (seen: resends 1 at a load average of 4)
    clean = flood.fly(short_helix, seed=0, resend=False)
    assert clean["completed"] and clean["exit_code"] == 0, clean
    assert clean["resends"] == 0 and _rejections(clean["simbridge_summary"]) == {}

    hit = flood.fly(short_helix, seed=0, flood_count=FLOOD_DATAGRAMS)
    assert hit["completed"] and hit["exit_code"] == 0, hit.get(
        "flight_error", hit.get("abort_reason")
    )
    assert hit["vehicle_landed_disarmed"] is True
    fl = hit["flood"]
    assert fl["sent"] >= 100_000 and len(fl["ports"]) == 2 and fl["ports"] == hit["simbridge_ports"]
    rej = _rejections(hit["simbridge_summary"])
    # it really arrived, on both links, and every kind in the pool was refused as what it is
    for kind in (
        "garbage",
        "bad_crc",
        "truncated",
        "unknown_id",
        "wrong_target",
        "nan_setpoint",
        "out_of_range",
        "bad_command_param",
        "unknown_mode",
        "param_rejected",
    ):
        assert rej.get(kind, 0) > 0, (kind, rej)
    assert sum(rej.values()) >= 200, (
        rej
    )  # typically ~8 k (the rest the kernel drops); 200 on a starved CPU
    # the flight: what the client saw is what it sees in a clean run
    a, b = clean["rmse_m"]["norm"], hit["rmse_m"]["norm"]
    assert abs(b - a) <= 0.1 * a, (a, b)
    assert (
        hit["link"]["vehicle_reboots"] == 0 and hit["link"]["bad_frames"] == 0
    )  # nothing leaked to the client
    # memory: simbridge's RSS from the mission start (flood on) to the landing within 4 MiB
    assert hit["rss_kb_after"] - hit["rss_kb_before"] < 4096, (
        hit["rss_kb_before"],
        hit["rss_kb_after"],
    )
