"""Impaired links: the sans-IO model's statistics and determinism, simbridge's ``--link-*``
flags, and two real-process runs (offboard-mpc flying through 10 % loss + 20 ms latency; a
cut link mid-flight and the vehicle's offboard failsafe on time)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from simbridge.cli import main
from simbridge.impair import (
    MAX_HOLD_S,
    RX,
    TX,
    DeliveryQueue,
    ImpairSpec,
    LinkImpairment,
    impair_rng,
    parse_pair,
    specs_from_flags,
)
from simbridge_helpers import ROOT, Simbridge, recv, udp_client

N = 20000


def _run(spec: ImpairSpec, n: int = N, seed: int = 1, spacing_s: float = 0.001):
    """Offer datagrams 0..n-1 every ``spacing_s``; returns (model, [(t_deliver, i)])."""
    m = LinkImpairment(spec, impair_rng(seed, 1, RX))
    out = []
    for i in range(n):
        out += [(t, d) for t, d in m.submit(i * spacing_s, i)]
    out += [(t, d) for t, d in m.release(n * spacing_s + 1.0)]
    return m, out


# ------------------------------------------------------------------ the model
def test_loss_rate_and_counts():
    m, out = _run(ImpairSpec(loss=0.1))
    got = {d for _, d in out}
    lost = N - len(got)
    assert lost == m.stats.lost and len(out) == len(got)  # no duplicates asked, none made
    assert abs(lost / N - 0.1) < 0.01  # 5 sigma of a binomial(20000, 0.1)
    assert all(t == d * 0.001 for t, d in out)  # no latency: delivered when offered


def test_latency_and_jitter_distribution():
    m, out = _run(ImpairSpec(latency_s=0.020, jitter_s=0.005))
    delay_ms = np.array([(t - d * 0.001) * 1e3 for t, d in out])
    assert len(delay_ms) == N
    assert abs(delay_ms.mean() - 20.0) < 0.1
    assert abs(delay_ms.std() - 5.0 / np.sqrt(3)) < 0.1  # uniform +/- 5 ms
    assert delay_ms.min() >= 15.0 - 1e-9 and delay_ms.max() <= 25.0 + 1e-9
    assert delay_ms.min() < 15.1 and delay_ms.max() > 24.9
    # datagrams 1 ms apart with a 10 ms spread arrive out of order, as through netem
    q = DeliveryQueue()
    q.push(out)
    order = q.pop_due(1e9)
    assert sum(a > b for a, b in zip(order, order[1:])) > N // 10


def test_jitter_larger_than_latency_clips_at_zero():
    _, out = _run(ImpairSpec(latency_s=0.002, jitter_s=0.005))
    delay_ms = np.array([(t - d * 0.001) * 1e3 for t, d in out])
    assert delay_ms.min() == 0.0
    assert abs((delay_ms == 0.0).mean() - 0.3) < 0.02  # P(U(-5, 5) < -2) = 0.3


def test_duplicates_have_their_own_delay():
    m, out = _run(ImpairSpec(duplicate=0.05, latency_s=0.010, jitter_s=0.004))
    ids = [d for _, d in out]
    extra = len(ids) - len(set(ids))
    assert extra == m.stats.duplicated and abs(extra / N - 0.05) < 0.006
    by_id: dict = {}
    for t, d in out:
        by_id.setdefault(d, []).append(t)
    pairs = [ts for ts in by_id.values() if len(ts) == 2]
    assert len(pairs) == extra and sum(a != b for a, b in pairs) > 0.95 * extra


def test_reorder_swaps_with_the_next_datagram():
    p = 0.1
    m, out = _run(ImpairSpec(reorder=p, latency_s=0.010))
    q = DeliveryQueue()
    q.push(out)
    order = q.pop_due(1e9)
    assert sorted(order) == list(range(N))  # nothing lost, nothing doubled
    descents = [i for i in range(N - 1) if order[i] > order[i + 1]]
    assert len(descents) == m.stats.reordered
    assert all(order[i] == order[i + 1] + 1 for i in descents)  # adjacent swaps only
    # a datagram released with the next one cannot be held itself: rate p / (1 + p)
    assert abs(m.stats.reordered / N - p / (1 + p)) < 0.01


def test_a_held_datagram_is_released_on_a_quiet_link():
    m = LinkImpairment(ImpairSpec(reorder=1.0, latency_s=0.005), impair_rng(0, 0, TX))
    assert m.submit(1.0, b"a") == []  # held for reordering
    assert m.release(1.0 + 0.005 + MAX_HOLD_S - 1e-6) == []
    assert m.release(1.0 + 0.005 + MAX_HOLD_S) == [(1.0 + 0.005 + MAX_HOLD_S, b"a")]
    assert m.submit(2.0, b"b") == []  # held again: nothing was pending
    assert m.submit(2.001, b"c") == [(2.006, b"c"), (2.006, b"b")]  # b right after c


def test_same_seed_same_output_other_seed_other_output():
    spec = ImpairSpec(loss=0.1, latency_s=0.02, jitter_s=0.01, duplicate=0.02, reorder=0.05)
    a = _run(spec, n=3000, seed=7)[1]
    b = _run(spec, n=3000, seed=7)[1]
    c = _run(spec, n=3000, seed=8)[1]
    assert a == b and a != c
    # per link and direction its own stream
    assert (
        impair_rng(7, 0, RX).random()
        != impair_rng(7, 1, RX).random()
        != impair_rng(7, 1, TX).random()
    )


def test_draws_do_not_depend_on_which_impairments_are_on():
    lost_a = {d for d in range(N)} - {d for _, d in _run(ImpairSpec(loss=0.1))[1]}
    lost_b = {d for d in range(N)} - {
        d for _, d in _run(ImpairSpec(loss=0.1, latency_s=0.03, jitter_s=0.01, duplicate=0.1))[1]
    }
    assert lost_a == lost_b


def test_impairments_leave_the_vehicle_random_stream_alone():
    from simbridge.core import CoreConfig, VehicleCore
    from simbridge.model.vehicle import load_vehicle
    from simbridge.simconfig import load_sim_config
    from simbridge.udp import UdpBridge

    def core():
        v = load_vehicle("paper_quad")
        return VehicleCore(CoreConfig(v, seed=5, telemetry=load_sim_config("noisy").telemetry))

    clean, impaired = core(), core()
    spec = ImpairSpec(loss=0.3, latency_s=0.01, jitter_s=0.01, duplicate=0.1, reorder=0.1)
    br = UdpBridge(impaired, impairments=(spec, spec), impair_seed=5)
    for link in (0, 1):
        for d in (RX, TX):
            for i in range(500):
                br.models[link][d].submit(i * 1e-3, b"x")
    out_a = clean.advance(300)
    out_b = impaired.advance(300)
    assert np.array_equal(clean.x, impaired.x)
    noisy_a = [m.to_dict() for _, m in out_a if m.get_type() == "LOCAL_POSITION_NED"]
    noisy_b = [m.to_dict() for _, m in out_b if m.get_type() == "LOCAL_POSITION_NED"]
    assert len(noisy_a) > 5 and noisy_a == noisy_b


# ------------------------------------------------------------------ flags
def test_flag_values_per_direction():
    assert parse_pair("--link-loss", "0.1", 0, 1) == (0.1, 0.1)
    assert parse_pair("--link-loss", "1,0", 0, 1) == (1.0, 0.0)
    rx, tx = specs_from_flags("0.1,0", "20", "0,5", "0", "0.02")
    assert rx == ImpairSpec(loss=0.1, latency_s=0.02, jitter_s=0.0, reorder=0.02)
    assert tx == ImpairSpec(loss=0.0, latency_s=0.02, jitter_s=0.005, reorder=0.02)
    assert not ImpairSpec().active and ImpairSpec(jitter_s=0.001).active


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--link-loss", "1.5"], "--link-loss '1.5': each value must be in [0, 1]"),
        (["--link-loss", "0.1,0.2,0.3"], "--link-loss '0.1,0.2,0.3': expected V or RECEIVE,SEND"),
        (["--link-latency", "abc"], "--link-latency 'abc'"),
        (["--link-jitter", "-1"], "--link-jitter '-1'"),
        (["--link-duplicate", "nan"], "--link-duplicate 'nan'"),
        (["--link-reorder", "0,2"], "--link-reorder '0,2'"),
        (["--lockstep", "--link-latency", "20"], "--link-latency cannot be used with --lockstep"),
    ],
)
def test_bad_link_flags_one_line_exit_2(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err, err


# ------------------------------------------------------------------ real processes
def _env():
    return dict(os.environ, PYTHONPATH=str(ROOT))


LOSSY = ("--link-loss", "0.1", "--link-latency", "20")
MESSY = (
    "--link-loss",
    "0.05",
    "--link-latency",
    "10",
    "--link-jitter",
    "5",
    "--link-duplicate",
    "0.05",
    "--link-reorder",
    "0.05",
)


@pytest.mark.parametrize(
    "link, delay_ms", [(LOSSY, (40.0, 50.0)), (MESSY, (18.0, 30.0))], ids=["lossy", "messy"]
)
def test_client_flies_through_an_impaired_link(hover_mission, link, delay_ms):
    gcs, gport = udp_client()
    api, aport = udp_client()
    api.close()  # the client listens on that port
    # real time x1 (was x2): the impairments act in vehicle time, and so does everything
    # asserted below; the wall clock only has to give the client its share of a core, which a
    # busy machine (make test-loaded) did not at x2 (starved, the guard landed it)
    sb = Simbridge("--speed-factor", "1", *link, "--seed", "3", gcs_port=gport, api_port=aport)
    try:
        assert f"vehicle-receive loss {link[1]} latency {link[3]} ms" in sb.ready_line
        p = subprocess.run(
            [
                sys.executable,
                "-m",
                "offboard",
                "--connect",
                f"udpin:127.0.0.1:{aport}",
                "--mission",
                hover_mission,
                "--quiet",
                "--report-json",
                "-",
            ],
            cwd=ROOT,
            env=_env(),
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert p.returncode == 0, p.stderr
        r = json.loads(p.stdout)
    finally:
        rc, err = sb.stop()
        gcs.close()
    assert rc == 0, err
    assert r["completed"] and r["vehicle_landed_disarmed"], r
    lk = r["link"]
    loss = float(link[1])
    # the loop delay the client measured: the latency each way (+ its own time, in vehicle time)
    assert delay_ms[0] <= lk["loop_delay_ms"]["median"] <= delay_ms[1], lk
    assert lk["delay_compensated_ms"] == pytest.approx(2 * float(link[3]), abs=10.0), lk
    assert r["rmse_m"]["norm"] < 0.02, r["rmse_m"]
    m = re.search(
        r"vehicle-receive (\d+) offered, (\d+) lost, (\d+) duplicated, (\d+) reordered.*"
        r"vehicle-send (\d+) offered, (\d+) lost, (\d+) duplicated, (\d+) reordered",
        err,
    )
    assert m, err
    rx_off, rx_lost, rx_dup, rx_reo, tx_off, tx_lost, tx_dup, tx_reo = map(int, m.groups())
    assert abs(rx_lost / rx_off - loss) < 0.04 and abs(tx_lost / tx_off - loss) < 0.02, (
        err
    )  # >= 4 sigma
    if link is LOSSY:
        # 10 % of the vehicle's messages really went missing (sequence gaps seen by the client)
        frac = lk["messages_lost"] / (lk["messages_lost"] + lk["messages_received"])
        assert 0.07 < frac < 0.13, lk
        assert rx_dup == rx_reo == tx_dup == tx_reo == 0
    else:
        assert min(rx_dup, rx_reo, tx_dup, tx_reo) > 0, err


def _gcs_time(m) -> float | None:
    return m.time_boot_ms / 1e3 if m.get_type() == "ATTITUDE" else None


def _is_mode(m, main_mode, sub=0) -> bool:
    return m.get_type() == "HEARTBEAT" and m.custom_mode == (main_mode << 16 | sub << 24)


def test_cut_link_mid_flight_failsafe_on_time_then_restored():
    gcs, gport = udp_client()
    api, aport = udp_client()
    api.close()
    # lossy and slow towards the vehicle, slow but whole from it (GCS timing stays exact)
    sb = Simbridge(
        "--speed-factor",
        "2",
        "--link-loss",
        "0.05,0",
        "--link-latency",
        "20",
        "--seed",
        "4",
        gcs_port=gport,
        api_port=aport,
    )
    client = None
    try:
        assert recv(gcs, "HEARTBEAT") is not None
        for _ in range(3):  # we are a ground station (full GCS streams); the link is lossy
            gcs.mav.heartbeat_send(6, 8, 0, 0, 4)
        client = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "offboard",
                "--connect",
                f"udpin:127.0.0.1:{aport}",
                "--mission",
                "helix",
                "--quiet",
            ],
            cwd=ROOT,
            env=_env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert (
            recv(gcs, "HEARTBEAT", 30, cond=lambda m: _is_mode(m, 6) and m.base_mode & 128)
            is not None
        )
        assert recv(gcs, "LOCAL_POSITION_NED", 30, cond=lambda m: m.z < -0.8) is not None
        sb.proc.send_signal(signal.SIGUSR1)
        line = sb.proc.stderr.readline()
        m = re.search(
            r"link cut: the vehicle receives nothing \(t=([\d.]+) s, last setpoint t=([\d.]+) s\)",
            line,
        )
        assert m, line
        t_cut, t_sp = float(m.group(1)), float(m.group(2))
        assert 0.0 <= t_cut - t_sp < 0.1  # the client was streaming until the cut
        expected = t_sp + 1.0  # COM_OF_LOSS_T
        t_prev = t_next = None
        texts = []
        end = time.monotonic() + 10
        while time.monotonic() < end:
            g = gcs.recv_match(blocking=True, timeout=0.2)
            if g is None:
                continue
            if g.get_type() == "STATUSTEXT":
                texts.append(g.text)
            if texts and any(s.startswith("Failsafe activated") for s in texts):
                if _gcs_time(g) is not None:
                    t_next = _gcs_time(g)
                    break
            elif _gcs_time(g) is not None:
                t_prev = _gcs_time(g)
        assert t_prev is not None and t_next is not None, texts
        # the failsafe fired between two GCS ATTITUDE samples (50 Hz), both within 50 ms of
        # the expected instant
        assert abs(t_prev - expected) <= 0.05 and abs(t_next - expected) <= 0.05, (
            t_sp,
            t_prev,
            t_next,
            texts,
        )
        # PX4's mode fallback (failsafe.cpp checkModeFallback): COM_OBL_RC_ACT 0 (Position)
        # needs RC, so the manual-control-loss action NAV_RCL_ACT 2 (Return) at once, with no
        # COM_FAIL_ACT_T Hold first
        assert any("offboard lost, return" in s for s in texts), texts
        hb = recv(gcs, "HEARTBEAT", 3, cond=lambda m: _is_mode(m, 4, 5))
        assert hb is not None and hb.system_status == M.MAV_STATE_CRITICAL
        # the client sees its vehicle leave OFFBOARD (what the vehicle sends still arrives)
        _, cerr = client.communicate(timeout=30)
        assert client.returncode == 3 and "left OFFBOARD" in cerr, cerr
        # restored: the vehicle hears again
        sb.proc.send_signal(signal.SIGUSR1)
        assert "link restored" in sb.proc.stderr.readline()
        got = None
        for _ in range(5):
            gcs.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
            got = recv(gcs, "PARAM_VALUE", 1.0, cond=lambda m: m.param_id == "COM_OF_LOSS_T")
            if got is not None:
                break
        assert got is not None and got.param_value == 1.0
    finally:
        if client is not None and client.poll() is None:
            client.kill()
            client.wait()
        rc, err = sb.stop()
        gcs.close()
    assert rc == 0, err
    m = re.search(r"vehicle-receive [^;]*?(\d+) cut", err)
    assert m and int(m.group(1)) > 50, err  # 100 Hz setpoints (+ TIMESYNC) while cut


# ------------------------------------------------------------------ the client's side
def test_client_carries_the_older_sample_forward_over_a_lost_one(paper_quad):
    from offboard.controllers import make_controller
    from offboard.flight.sequence import FlightSequence
    from offboard.missions import load_mission
    from simbridge.model import quat

    fl = FlightSequence(
        load_mission("helix"),
        make_controller("tracking", paper_quad, "rates"),
        paper_quad,
        lockstep=False,
    )  # sans-IO: no socket needed
    lk = fl.link
    lk.pos, lk.vel = np.array([1.0, 2.0, -3.0]), np.array([0.5, -1.0, 0.2])
    lk.q, lk.rates = quat.from_euler(0.1, 0.0, 0.3), np.array([0.0, 0.0, 2.0])
    lk.att_ms = lk.pos_ms = 1000
    t, x = fl._state()
    assert t == 1.0 and np.array_equal(x[0:3], lk.pos)
    lk.att_ms = 1020  # the position sample of 1010 and 1020 lost: carried forward by its velocity
    t, x = fl._state()
    assert (
        t == 1.02 and np.allclose(x[0:3], lk.pos + 0.02 * lk.vel) and np.array_equal(x[6:10], lk.q)
    )
    lk.att_ms, lk.pos_ms = 1000, 1010  # the attitude one lost: turned on by its body rates
    t, x = fl._state()
    yaw = quat.to_euler(x[6:10])[2]
    # body z rate r at roll phi turns the heading at r cos(phi) (Euler kinematics, pitch 0)
    assert (
        t == 1.01
        and abs(yaw - (0.3 + 0.01 * 2.0 * np.cos(0.1))) < 1e-5
        and np.array_equal(x[0:3], lk.pos)
    )
    lk.att_ms = 1010 + 60  # beyond MAX_CARRY_S: the older stamp, nothing invented
    assert fl._state()[0] == 1.01
    fl.lockstep = True  # lockstep: exactly the link's state
    lk.att_ms = 1020
    assert fl._state()[0] == 1.01


def test_client_loop_delay_from_timesync_answers(paper_quad):
    from offboard.controllers import make_controller
    from offboard.flight.sequence import FlightSequence
    from offboard.missions import load_mission

    fl = FlightSequence(
        load_mission("helix"),
        make_controller("tracking", paper_quad, "rates"),
        paper_quad,
        lockstep=False,
    )
    fl.delay.request(5.0)  # asked with the state stamped 5.000 s
    veh = M.MAVLink(None, 1, 1)
    for m in (
        M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 3, 3),
        M.MAVLink_timesync_message(0, 5_000_000_000),  # the vehicle's own request: not an answer
        M.MAVLink_timesync_message(5_042_000_000, 4_000_000_000),  # an answer to nobody we asked
        M.MAVLink_timesync_message(
            5_042_000_000, 5_000_000_000
        ),  # ours: arrived 42 ms after the stamp
        M.MAVLink_timesync_message(5_042_000_000, 5_000_000_000),
    ):  # its duplicate
        fl.feed(bytes(m.pack(veh)), 0.0)
    assert fl.link.stats.rx_by_type["TIMESYNC"] == 4
    assert fl.delay.samples_ms == [42.0] and fl.delay.measured() == pytest.approx(0.042)
    fl.delay.retune(10.0, first=True)  # whole control periods to the controller
    assert fl.delay.applied_delay_s == pytest.approx(0.04) and fl.ctrl.delay_steps == 4
