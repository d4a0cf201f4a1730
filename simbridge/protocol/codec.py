"""MAVLink framing for one link, sans-IO: datagram bytes -> messages, messages -> bytes.

One ``LinkCodec`` per link keeps that link's outgoing sequence number. Every datagram is
parsed on its own (UDP keeps message boundaries; a truncated frame must not swallow the
start of the next datagram), and everything that is not a good frame is classified and
counted rather than raised:

============== ==========================================================
kind           meaning
============== ==========================================================
garbage        bytes that do not start a MAVLink frame (bad magic), an empty datagram
bad_crc        a complete frame whose checksum does not match
unknown_id     a well-formed frame of a message id this dialect lacks
truncated      a datagram ending inside a frame
malformed      anything else the decoder refused (bad length, flags)
============== ==========================================================

With a ``simbridge.protocol.signing.Signing`` (MAVLink 2 signing) every frame sent is signed and
every good frame received is checked; one that fails is not returned but counted as
``unsigned``, ``bad_signature``, ``replay`` or ``old_timestamp`` (``signing.REJECT_KINDS``).
Without one, signed frames are decoded as any other (their signature is not checked) and
counted in ``signed_seen``, so a client can tell that the vehicle signs.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from .signing import REJECT_KINDS, Signing

BAD_KINDS = ("garbage", "bad_crc", "unknown_id", "truncated", "malformed") + REJECT_KINDS
MAGIC_V2 = mavlink.PROTOCOL_MARKER_V2  # 0xFD
MAGIC_V1 = mavlink.PROTOCOL_MARKER_V1  # 0xFE


def classify_bad(reason: str) -> str:
    r = reason.lower()
    if "prefix" in r:
        return "garbage"
    if "crc" in r:
        return "bad_crc"
    if "unknown mavlink message id" in r:
        return "unknown_id"
    return "malformed"


@dataclass
class Decoded:
    messages: list = field(default_factory=list)
    errors: list[str] = field(default_factory=list)  # one BAD_KINDS entry per bad frame


class LinkCodec:
    """Frames for one link; all frames go out from (sysid, compid)."""

    def __init__(self, sysid: int, compid: int, signing: Signing | None = None):
        self._mav = mavlink.MAVLink(None, sysid, compid)
        self._mav.robust_parsing = True
        self._rx = mavlink.MAVLink(None, 0, 0)  # no key: pymavlink only parses, we verify
        self._rx.robust_parsing = True
        self.signing = signing
        self.signed_seen = 0  # good frames that carried a signature (checked or not)
        if signing is not None:
            signing.setup(self._mav)

    def encode(self, msg) -> bytes:
        if self.signing is not None:
            self.signing.prepare(self._mav)
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        return bytes(buf)

    def decode(self, data: bytes) -> Decoded:
        out = Decoded()
        if not data or (MAGIC_V2 not in data and MAGIC_V1 not in data):
            # no frame can start anywhere in it: what pymavlink would say, ~30x cheaper
            # (a flood of random bytes is mostly this)
            out.errors.append("garbage")
            return out
        msgs = self._decode_frames(data)
        truncated = False
        if msgs is None:  # anything irregular: pymavlink's parser classifies it
            msgs, truncated = self._parse_stream(data, out)
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                out.errors.append(classify_bad(str(getattr(m, "reason", ""))))
            elif isinstance(m, mavlink.MAVLink_unknown):  # an id this dialect lacks
                out.errors.append("unknown_id")
            else:
                buf = m.get_msgbuf()
                if buf[0] == MAGIC_V2 and buf[2] & mavlink.MAVLINK_IFLAG_SIGNED:
                    self.signed_seen += 1
                why = (
                    None
                    if self.signing is None
                    else self.signing.check(buf, m.get_srcSystem(), m.get_srcComponent())
                )
                if why is None:
                    out.messages.append(m)
                else:
                    out.errors.append(why)
        if truncated:
            out.errors.append("truncated")
        return out

    def _decode_frames(self, data: bytes) -> list | None:
        """The fast path for a datagram of whole, good MAVLink 2 frames (all of a lockstep
        flight): each frame's length is in its header, so each goes straight to pymavlink's
        ``MAVLink.decode`` (checksum and payload: pymavlink stays the codec) without its
        byte-stream parser, which costs about as much again (docs/benchmarks.md "Link
        cost"). None for anything else (garbage, MAVLink 1, a truncated or a bad frame, an
        unknown id): then ``_parse_stream`` decodes the whole datagram as before, so every
        error is classified exactly as pymavlink's parser classifies it (tests/test_codec_fast.py
        checks that the two paths agree)."""
        frames = []
        i, n = 0, len(data)
        while i < n:
            if n - i < 12 or data[i] != MAGIC_V2 or data[i + 2] & ~mavlink.MAVLINK_IFLAG_SIGNED:
                return None
            end = i + 12 + data[i + 1]
            if data[i + 2]:  # signed
                end += mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
            if end > n:
                return None
            frames.append(bytearray(data[i:end]))
            i = end
        decode = self._rx.decode
        msgs = []
        for f in frames:
            try:
                m = decode(f)
            except Exception:  # noqa: BLE001 - bad CRC and the like: the parser says which
                return None
            if isinstance(m, mavlink.MAVLink_unknown):
                return None
            msgs.append(m)
        return msgs

    def _parse_stream(self, data: bytes, out: Decoded) -> tuple[list, bool]:
        """pymavlink's byte-stream parser over one datagram: its messages and whether it ended
        inside a frame; then the parser is reset (the next datagram starts afresh)."""
        rx = self._rx
        try:
            msgs = rx.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - hostile input must never escape the codec
            msgs = []
            out.errors.append("malformed")
        truncated = rx.buf_len() > 0
        # drop any partial frame
        rx.buf = bytearray()
        rx.buf_index = 0
        rx.expected_length = mavlink.HEADER_LEN_V1 + 2
        rx.have_prefix_error = False
        return msgs, truncated


def payload_of(msg) -> bytes:
    """The raw (possibly zero-truncated) payload of a decoded MAVLink 2 message."""
    buf = msg.get_msgbuf()
    if not buf:
        return b""
    if buf[0] == mavlink.PROTOCOL_MARKER_V2:
        return bytes(buf[10 : 10 + buf[1]])
    return bytes(buf[6 : 6 + buf[1]])


def thrust_body_of(msg) -> tuple[float, float, float] | None:
    """SET_ATTITUDE_TARGET's ``thrust_body[3]`` extension (bytes 39..50 of the payload).

    pymavlink's bundled common.xml predates this extension and drops it on decode, so it
    is read from the raw payload; MAVLink 2 trims trailing zeros, hence the padding.
    Returns None when the sender did not include the extension at all.
    """
    p = payload_of(msg)
    if len(p) <= 39:
        return None
    p = p[39:51].ljust(12, b"\0")
    return struct.unpack("<3f", p)
