"""MAVLink FTP (FILE_TRANSFER_PROTOCOL, msg 110) as a vehicle with an empty file system answers
it (PX4 ``src/modules/mavlink/mavlink_ftp.cpp``, ``MavlinkFTP::_process_request``).

Why simbridge answers at all: ground stations try FTP first and fall back only on a NAK or a
timeout. MAVProxy's ``param fetch`` opens ``@PARAM/param.pck`` (ArduPilot's packed parameter
file, which PX4 does not serve); QGC asks for ``mftp://etc/extras/component_general.json.xz``.
Silence costs each of them their retry timeouts (MAVProxy: ~10 s before its PARAM_REQUEST_LIST);
PX4 NAKs at once with ``kErrFileNotFound`` (its ``stat`` fails with ENOENT, which
``_process_request`` maps to ``kErrFileNotFound``), and so does this module: there are no
files. Pure: one request payload in, the reply payload (or None) out.

Payload layout (``mavlink_ftp.h`` ``PayloadHeader``): seq_number u16, session u8, opcode u8,
size u8, req_opcode u8, burst_complete u8, padding u8, offset u32, data[239]. A reply carries
seq_number + 1, ``req_opcode`` the request's opcode, ``opcode`` ACK (128) or NAK (129) with
the error code in data[0].
"""

from __future__ import annotations

import struct

HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst, pad, offset
PAYLOAD_LEN = 251
DATA_LEN = PAYLOAD_LEN - HEADER.size  # 239

# opcodes (mavlink_ftp.h Opcode)
TERMINATE_SESSION = 1
RESET_SESSIONS = 2
LIST_DIRECTORY = 3
OPEN_FILE_RO = 4
READ_FILE = 5
CREATE_FILE = 6
WRITE_FILE = 7
REMOVE_FILE = 8
CREATE_DIRECTORY = 9
REMOVE_DIRECTORY = 10
OPEN_FILE_WO = 11
TRUNCATE_FILE = 12
RENAME = 13
CALC_FILE_CRC32 = 14
BURST_READ_FILE = 15
ACK = 128
NAK = 129

# error codes (mavlink_ftp.h ErrorCode)
ERR_INVALID_SESSION = 4
ERR_UNKNOWN_COMMAND = 7
ERR_FILE_NOT_FOUND = 10

# what each request gets from an empty file system with no open session: (opcode, error)
ANSWERS: dict[int, tuple[int, int]] = {
    TERMINATE_SESSION: (ACK, 0),  # PX4 ACKs closing any session
    RESET_SESSIONS: (ACK, 0),
    LIST_DIRECTORY: (NAK, ERR_FILE_NOT_FOUND),  # opendir: ENOENT
    OPEN_FILE_RO: (NAK, ERR_FILE_NOT_FOUND),  # stat: ENOENT
    CREATE_FILE: (NAK, ERR_FILE_NOT_FOUND),  # simbridge stores no files: no directory exists
    OPEN_FILE_WO: (NAK, ERR_FILE_NOT_FOUND),
    REMOVE_FILE: (NAK, ERR_FILE_NOT_FOUND),
    CREATE_DIRECTORY: (NAK, ERR_FILE_NOT_FOUND),
    REMOVE_DIRECTORY: (NAK, ERR_FILE_NOT_FOUND),
    TRUNCATE_FILE: (NAK, ERR_FILE_NOT_FOUND),
    RENAME: (NAK, ERR_FILE_NOT_FOUND),
    CALC_FILE_CRC32: (NAK, ERR_FILE_NOT_FOUND),
    READ_FILE: (NAK, ERR_INVALID_SESSION),  # no session was ever opened
    BURST_READ_FILE: (NAK, ERR_INVALID_SESSION),
    WRITE_FILE: (NAK, ERR_INVALID_SESSION),
}


def reply(payload: bytes | list[int]) -> bytes | None:
    """The reply payload (251 bytes) to one request payload; None for a payload too short to
    hold the header, or for a reply (ACK/NAK) that came back to us. Unknown opcodes get
    ``kErrUnknownCommand``, as in PX4's ``_process_request`` default branch."""
    raw = bytes(payload)
    if len(raw) < HEADER.size:
        return None
    seq, session, opcode, _size, _req, _burst, _pad, offset = HEADER.unpack_from(raw)
    if opcode in (ACK, NAK):
        return None
    rsp, err = ANSWERS.get(opcode, (NAK, ERR_UNKNOWN_COMMAND))
    size = 1 if rsp == NAK else 0
    head = HEADER.pack((seq + 1) & 0xFFFF, session, rsp, size, opcode, 0, 0, offset)
    data = bytes([err]) if rsp == NAK else b""
    return (head + data).ljust(PAYLOAD_LEN, b"\0")


def decode(payload: bytes | list[int]) -> tuple[int, int, int, int, int]:
    """(seq_number, opcode, req_opcode, size, data[0]) of a payload: for tests and clients."""
    raw = bytes(payload)
    seq, _session, opcode, size, req, _b, _p, _o = HEADER.unpack_from(raw)
    return seq, opcode, req, size, raw[HEADER.size]


def request(seq: int, opcode: int, data: bytes = b"", session: int = 0) -> bytes:
    """A request payload (what a ground station sends), for tests."""
    head = HEADER.pack(seq & 0xFFFF, session, opcode, len(data), 0, 0, 0, 0)
    return (head + data).ljust(PAYLOAD_LEN, b"\0")
