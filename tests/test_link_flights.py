"""Whole flights for issue 11 items 5-7: an estimator reset under a flying MPC, the two-stream
fallback, ``--control motors`` refused on a vehicle without simbridge's extension, and a
lockstep vehicle recognised by a client that was not told (in memory: ``memjoin``; then with
real processes: a hand-started ``simbridge --lockstep`` and ``offboard-mpc --connect``)."""

from __future__ import annotations

import json
import os
import socket
import threading
import time

import numpy as np
import pytest
from memjoin import join, vehicle_endpoint
from pymavlink.dialects.v20 import common as M

from offboard.controllers import make_controller
from offboard.flight.exchange import MOTORS_REFUSED, ControlRefused
from offboard.flight.phases import Phase
from offboard.flight.sequence import FlightSequence
from simbridge.autopilot import messages
from simbridge.core import API, CoreConfig, VehicleCore
from simbridge.endpoint import VehicleEndpoint
from simbridge.sensors import TelemetryConfig
from simbridge.spawn import free_udp_port, spawn
from simbridge_helpers import run_offboard
from tools.golden import comparable, golden_path

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# one worker flies the module's `clean` circle once (read by three tests; make test: pytest -n 2
# --dist loadgroup)
pytestmark = pytest.mark.xdist_group("link_flights")


def _fly(mission, vehicle, *, control="rates", lockstep=True, telemetry=None, before=None):
    seq = FlightSequence(
        mission,
        make_controller("tracking", vehicle, control),
        vehicle,
        lockstep=lockstep,
        keep_records=True,
    )
    if before is not None:
        before(seq)
    cfg = CoreConfig(vehicle=vehicle, telemetry=telemetry or TelemetryConfig())
    ep = VehicleEndpoint(VehicleCore(cfg), lockstep=True)
    flight, code = join(seq, ep)
    return flight, code, seq, ep


def _errors(flight) -> np.ndarray:
    return np.array([np.linalg.norm(r.x[0:3] - r.ref.pos) for r in flight.records])


@pytest.fixture(scope="module")
def clean(circle, paper_quad):
    return _fly(circle, paper_quad)


# ------------------------------------------------------------------ item 5
def test_an_estimator_reset_mid_mission_moves_neither_the_error_nor_the_vehicle(
    circle, paper_quad, clean
):
    f0, code0, s0, e0 = clean
    assert code0 == 0 and f0.report["link"]["state_source"] == "odometry"
    t_reset = s0.plan.t_mission0 + 2.005  # halfway round the circle, between control steps
    jump = (0.5, -0.3, 0.2)
    tel = TelemetryConfig(reset_at_s=t_reset, reset_pos_m=jump, reset_yaw_deg=20.0)
    f1, code1, s1, e1 = _fly(circle, paper_quad, telemetry=tel)
    assert code1 == 0 and f1.report["link"]["estimator_resets"] == 1
    dpos, dyaw = s1.link.resets.last_jump
    np.testing.assert_allclose(dpos, jump, atol=1e-5)  # the jump, measured from the samples
    assert np.degrees(dyaw) == pytest.approx(20.0, abs=1e-4)
    # the vehicle reported a 0.62 m / 20 deg jump; the MPC's error did not see it
    e_clean, e_reset = _errors(f0), _errors(f1)
    assert len(e_clean) == len(e_reset)
    assert np.max(np.abs(e_reset - e_clean)) < 1e-5
    assert f1.report["rmse_m"]["norm"] == pytest.approx(f0.report["rmse_m"]["norm"], rel=1e-4)
    # and neither did the vehicle: where it ended, in truth
    np.testing.assert_allclose(e1.core.x[0:3], e0.core.x[0:3], atol=1e-5)


def test_without_odometry_the_two_streams_give_the_same_flight_to_the_bit(
    circle, paper_quad, clean, monkeypatch
):
    f0 = clean[0]

    def no_odometry(seq):  # a vehicle that does not stream it: the client never sees one
        seq.link._on_odometry = lambda m: False

    # nor announces simbridge's extension (which says each quantum ends with ODOMETRY): the
    # client keeps the two streams on
    monkeypatch.setattr(messages, "autopilot_version", _px4_version)
    f1, code, _, _ = _fly(circle, paper_quad, before=no_odometry)
    assert code == 0
    assert f1.report["link"]["state_source"] == "attitude_quaternion+local_position_ned"
    assert f1.report["rmse_m"] == f0.report["rmse_m"]  # the same float32 samples: bit-identical
    assert f1.report["link"]["ticks"] == f0.report["link"]["ticks"]


# ------------------------------------------------------------------ item 6
def _px4_version(snapshot):
    """AUTOPILOT_VERSION as PX4 sends it: its git hash in the custom-version fields."""
    git = list(bytes.fromhex("8d2a6c1f03b4e955"))
    return M.MAVLink_autopilot_version_message(
        messages.CAPABILITIES, messages.FLIGHT_SW_VERSION, 0, 0, 0, git, git, [0] * 8, 0, 0, 1
    )


def test_motors_are_refused_before_anything_is_armed_on_a_vehicle_without_the_extension(
    circle, paper_quad, monkeypatch
):
    monkeypatch.setattr(messages, "autopilot_version", _px4_version)
    seq = FlightSequence(
        circle, make_controller("tracking", paper_quad, "motors"), paper_quad, lockstep=True
    )
    ep = vehicle_endpoint(paper_quad, seed=0, disturbance="none")
    with pytest.raises(ControlRefused) as e:
        join(seq, ep)
    assert str(e.value) == f"--control motors: {MOTORS_REFUSED}"
    assert "PX4 >= 1.14 ignores SET_ACTUATOR_CONTROL_TARGET" in str(e.value)
    assert seq.phase is Phase.FAILED and seq.link.vehicle.version_seen
    assert not ep.core.armed and ep.core.rx_counts["SET_ACTUATOR_CONTROL_TARGET"] == 0
    assert ep.core.rx_counts["COMMAND_LONG"] == 1  # the AUTOPILOT_VERSION request, nothing else


def test_motors_fly_the_extension_with_any_thr_mdl_fac(circle, paper_quad):
    """The curve is the vehicle's alone: a THR_MDL_FAC the client never reads flies the same
    (before, the client inverted the curve it had read, the vehicle applied the one it had)."""
    rmse = {}
    for fac in (0.0, 0.7):
        seq = FlightSequence(
            circle, make_controller("tracking", paper_quad, "motors"), paper_quad, lockstep=True
        )
        core = VehicleCore(CoreConfig(vehicle=paper_quad))
        core.params.set("THR_MDL_FAC", fac)
        core.control.apply_thrust_curve()
        flight, code = join(seq, VehicleEndpoint(core, lockstep=True))
        assert code == 0 and seq.link.params["THR_MDL_FAC"] == pytest.approx(fac)
        rmse[fac] = flight.report["rmse_m"]["norm"]
    assert rmse[0.7] == pytest.approx(rmse[0.0], rel=1e-3)


# ------------------------------------------------------------------ item 7, in memory
def test_a_client_not_told_recognises_the_lockstep_vehicle(circle, paper_quad, clean):
    f0 = clean[0]
    f1, code, seq, _ = _fly(circle, paper_quad, lockstep=False)
    assert code == 0 and seq.lockstep and f1.report["link"]["lockstep"] is True
    assert comparable(f1.report) == comparable(f0.report)


# ------------------------------------------------------------------ real processes
def test_a_hand_started_lockstep_simbridge_flies_the_embedded_helix(tmp_path):
    """``simbridge --lockstep`` started by hand, then ``offboard-mpc --connect``: the client
    reads the lockstep quantum from AUTOPILOT_VERSION and flies the embedded flight, to the
    bit (before: lockstep false, a 10 mm steady z error instead of 0.1 mm)."""
    port = free_udp_port()
    with spawn(lockstep=True, api_port=port):
        hand = run_offboard(
            "--connect",
            f"udpin:127.0.0.1:{port}",
            "--mission",
            "helix",
            "--quiet",
            "--report-json",
            str(tmp_path / "hand.json"),
        )
    assert hand.returncode == 0, hand.stderr
    a = json.loads((tmp_path / "hand.json").read_text())
    # the embedded flight is the golden one (tools.golden flies `--sim embedded`, seed 0)
    b = json.loads(golden_path(("helix", "tracking", "rates")).read_text())
    assert (a["embedded_sim"], b["embedded_sim"]) == (False, True)
    assert a["link"]["lockstep"] is True and a["link"]["state_source"] == "odometry"
    assert a["rmse_m"] == b["rmse_m"] and a["rmse_m"]["norm"] < 2e-4
    a.pop("embedded_sim"), b.pop("embedded_sim"), b.pop("exit_code")
    assert comparable(a) == comparable(b)


class FakePx4:
    """A PX4 as far as the client's first questions go: HEARTBEAT at 10 Hz to the client's
    port, COMMAND_ACK and PX4's AUTOPILOT_VERSION (no extension) for REQUEST_MESSAGE."""

    def __init__(self, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.dest = ("127.0.0.1", port)
        self.mav = M.MAVLink(None, 1, 1)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)

    def send(self, msg) -> None:
        self.sock.sendto(bytes(msg.pack(self.mav)), self.dest)

    def run(self) -> None:
        rx = M.MAVLink(None, 0, 0)
        last = 0.0
        while not self.stop.is_set():
            if time.monotonic() - last > 0.1:
                last = time.monotonic()
                hb = M.MAVLink_heartbeat_message(2, 12, 1, 0x03040000, 3, 3)
                self.send(hb)
            try:
                data = self.sock.recv(65535)
            except OSError:
                continue
            for m in rx.parse_buffer(data) or []:
                if m.get_type() == "COMMAND_LONG" and m.command == M.MAV_CMD_REQUEST_MESSAGE:
                    self.send(M.MAVLink_command_ack_message(m.command, 0, 0, 0, 245, 190))
                    self.send(_px4_version(None))

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(2.0)
        self.sock.close()


def test_cli_control_motors_on_px4_exits_2_with_one_line_saying_why():
    port = free_udp_port()
    with FakePx4(port):
        p = run_offboard(
            "--connect", f"udpin:127.0.0.1:{port}", "--control", "motors", timeout=60.0
        )
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert lines == [f"offboard-mpc: error: --control motors: {MOTORS_REFUSED}"], p.stderr


# ------------------------------------------------------------------ item 5, real time
def _realtime(seq, core, until) -> None:
    """The sequence against a real-time vehicle, in memory: 1 ms of vehicle time per 1 ms of
    the client's clock, datagrams delivered at once, until ``until(seq)``."""
    ep = VehicleEndpoint(core, lockstep=False)
    clock = 0.0
    seq.start(clock)
    out = core.advance(0)
    while not seq.done and not until(seq):
        for d in seq.outgoing():
            out += ep.on_datagram(API, d).out
        out += core.advance(1)
        clock += 0.001
        seq.receive([ep.encode(link, m) for link, m in out if link == API], clock)
        out = []
    assert not seq.done, seq.phase


@pytest.mark.parametrize("odometry", [True, False])
def test_real_time_streams_odometry_or_the_two_streams_of_a_vehicle_without_it(
    circle, paper_quad, monkeypatch, odometry
):
    odo = M.MAVLINK_MSG_ID_ODOMETRY
    if not odometry:  # a vehicle that has no ODOMETRY stream: MESSAGE_INTERVAL says 0
        monkeypatch.delitem(messages.BUILDERS, odo)
    core = VehicleCore(CoreConfig(vehicle=paper_quad))
    if not odometry:
        for link_streams in core.streams.streams:
            link_streams.pop(odo, None)
    seq = FlightSequence(
        circle, make_controller("tracking", paper_quad, "rates"), paper_quad, lockstep=False
    )
    _realtime(seq, core, lambda s: s.phase is Phase.FLY and s.plan.phase == "mission")
    two = (M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    api = core.streams.streams[API]
    if odometry:
        assert api[odo][0] == 10_000 and all(api[mid][0] == 0 for mid in two)
        assert seq.link.odometry and seq.link.stats.rx_by_type.get("ATTITUDE_QUATERNION", 0) < 60
    else:
        assert seq.intervals[odo] == 0 and all(api[mid][0] == 10_000 for mid in two)
        assert not seq.link.odometry and "ODOMETRY" not in seq.link.stats.rx_by_type
    assert seq.figs.stream_retries == 1 - int(odometry)  # the fallback is asked for once more
    assert core.armed and core.mode.label == "Offboard"
