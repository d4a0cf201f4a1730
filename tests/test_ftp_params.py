"""MAVLink FTP answers, ``_HASH_CHECK`` and PARAM_SET as PX4 (issue 13 item 4), sans-IO."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from simbridge.autopilot import ftp
from simbridge_helpers import Client, make_core, of_type, texts


def _ftp(cl: Client, payload: bytes, target=(1, 1)) -> list:
    msg = M.MAVLink_file_transfer_protocol_message(0, target[0], target[1], list(payload))
    return of_type(cl.send(msg), "FILE_TRANSFER_PROTOCOL")


def test_ftp_naks_at_once_file_not_found_for_mavproxy_param_pck_and_qgc_metadata():
    cl = Client(make_core())
    for seq, path in ((7, b"@PARAM/param.pck?withdefaults=1"), (65535, b"/etc/extras/x.json.xz")):
        out = _ftp(cl, ftp.request(seq, ftp.OPEN_FILE_RO, path))
        assert len(out) == 1
        m = out[0]
        assert (m.target_system, m.target_component, m.target_network) == (255, 190, 0)
        # seq + 1 (wrapping), NAK, the request's opcode, one data byte: kErrFileNotFound
        assert ftp.decode(m.payload) == ((seq + 1) & 0xFFFF, ftp.NAK, ftp.OPEN_FILE_RO, 1, 10)
    (m,) = _ftp(cl, ftp.request(8, ftp.LIST_DIRECTORY, b"/"))
    assert ftp.decode(m.payload)[1:] == (ftp.NAK, ftp.LIST_DIRECTORY, 1, 10)
    (m,) = _ftp(cl, ftp.request(9, ftp.TERMINATE_SESSION))
    assert ftp.decode(m.payload)[:4] == (10, ftp.ACK, ftp.TERMINATE_SESSION, 0)
    (m,) = _ftp(cl, ftp.request(10, ftp.BURST_READ_FILE))
    assert ftp.decode(m.payload)[1:] == (ftp.NAK, ftp.BURST_READ_FILE, 1, 4)  # no session
    (m,) = _ftp(cl, ftp.request(11, 99))
    assert ftp.decode(m.payload)[1:] == (ftp.NAK, 99, 1, 7)  # kErrUnknownCommand


def test_ftp_for_another_system_or_a_reply_or_a_short_payload_gets_nothing():
    core = make_core()
    cl = Client(core)
    assert _ftp(cl, ftp.request(1, ftp.OPEN_FILE_RO, b"x"), target=(2, 1)) == []
    assert core.rejections["wrong_target"] == 1
    nak = ftp.reply(ftp.request(1, ftp.OPEN_FILE_RO, b"x"))
    assert _ftp(cl, nak) == []  # a NAK that came back is not a request
    assert ftp.reply(b"\x01\x00") is None
    assert core.rejections["internal_error"] == 0


def _crc32_px4(data: bytes, crc: int) -> int:
    """NuttX crc32part, bit by bit (reflected 0xEDB88320, no inversions)."""
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc


def test_hash_check_leads_the_list_matches_px4_s_crc_and_changes_with_a_value():
    core = make_core()
    cl = Client(core)
    pv = of_type(cl.send(M.MAVLink_param_request_list_message(1, 1)), "PARAM_VALUE")
    first = pv[0]
    n = len(core.params)
    assert first.param_id == "_HASH_CHECK" and first.param_type == M.MAV_PARAM_TYPE_UINT32
    assert first.param_index == 65535 and first.param_count == n and len(pv) == n + 1
    h = struct.unpack("<I", struct.pack("<f", first.param_value))[0]
    want = 0
    for s in core.params.specs:
        v = core.params[s.name]
        raw = struct.pack("<i", v) if s.type == M.MAV_PARAM_TYPE_INT32 else struct.pack("<f", v)
        want = _crc32_px4(raw, _crc32_px4(s.name.encode(), want))
    assert h == want == core.params.hash_check()
    read = of_type(
        cl.send(M.MAVLink_param_request_read_message(1, 1, b"_HASH_CHECK", -1)), "PARAM_VALUE"
    )
    assert [p.param_value for p in read] == [first.param_value]
    cl.set_param("MIS_TAKEOFF_ALT", 4.0)
    assert core.params.hash_check() != h
    # PARAM_SET _HASH_CHECK: PX4 only stops a list in progress; nothing is answered
    assert of_type(cl.set_param("_HASH_CHECK", 1.0), "PARAM_VALUE") == []


def test_param_set_out_of_range_is_stored_as_px4_and_refusals_carry_param_error():
    core = make_core()
    cl = Client(core)
    # PX4's param_set has no range check: stored, echoed, and simbridge says so once
    out = cl.set_param("MPC_XY_VEL_MAX", 25.0)  # PX4 metadata range [0.5, 20]
    assert of_type(out, "PARAM_VALUE")[0].param_value == 25.0
    assert core.params["MPC_XY_VEL_MAX"] == 25.0
    assert of_type(out, "PARAM_ERROR") == []
    assert "MPC_XY_VEL_MAX=25 outside [0.5, 20], stored" in texts(out)
    # read-only in simbridge (fixed by the simulation): PARAM_ERROR READ_ONLY, old value echoed
    out = cl.set_param("IMU_GYRO_RATEMAX", 1000, M.MAV_PARAM_TYPE_INT32)
    (err,) = of_type(out, "PARAM_ERROR")
    assert err.error == M.MAV_PARAM_ERROR_READ_ONLY and err.param_id == "IMU_GYRO_RATEMAX"
    assert (err.target_system, err.target_component) == (255, 190)
    assert core.params["IMU_GYRO_RATEMAX"] == 500 and len(of_type(out, "PARAM_VALUE")) == 1
    out = cl.set_param("MPC_XY_VEL_MAX", float("nan"))
    assert of_type(out, "PARAM_ERROR")[0].error == M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
    assert of_type(out, "PARAM_VALUE")[0].param_value == 25.0
    # an int32 outside its range (an enumeration here) is refused
    out = cl.set_param("COM_OBL_RC_ACT", 9, M.MAV_PARAM_TYPE_INT32)
    assert of_type(out, "PARAM_ERROR")[0].error == M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
    assert core.params["COM_OBL_RC_ACT"] == 0
    out = cl.set_param("NO_SUCH_PARAM", 1.0)
    assert of_type(out, "PARAM_ERROR")[0].error == M.MAV_PARAM_ERROR_DOES_NOT_EXIST
    assert of_type(out, "PARAM_VALUE") == []
    out = cl.send(M.MAVLink_param_request_read_message(1, 1, b"", 999))
    assert of_type(out, "PARAM_ERROR")[0].param_index == 999
    assert core.rejections["param_rejected"] == 3 and core.rejections["unknown_param"] == 2


@pytest.mark.parametrize("name", ["MPC_THR_HOVER", "MPC_XY_VEL_MAX", "MC_ROLLRATE_P"])
def test_an_out_of_range_float_flies_on(name):
    """A stored out-of-range value never takes the vehicle down (the fuzz rule)."""
    core = make_core("iris_x")
    cl = Client(core)
    spec = core.params.spec(name)
    cl.set_param(name, spec.hi + 1, spec.type)
    assert core.params[name] == pytest.approx(spec.hi + 1)
    cl.command(400, 1)
    cl.command(22, 0, 0, 0, *([float("nan")] * 4))
    core.advance(3000)
    assert core.rejections["internal_error"] == 0 and core.rejections["physics_nan"] == 0
    assert np.all(np.isfinite(core.x))
