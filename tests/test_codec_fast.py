"""The codec's fast path (whole MAVLink 2 frames straight to ``MAVLink.decode``) against
pymavlink's byte-stream parser, which the codec used for every datagram before: same
messages, byte for byte, and the same error kinds, in the same order, for any datagram.
And the lockstep datagram batch: frames joined in order, never split, under the size limit."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v10 import common as M1
from pymavlink.dialects.v20 import common as M

from simbridge.protocol.codec import Decoded, LinkCodec
from simbridge.protocol.signing import Signing
from simbridge.udp import MAX_DATAGRAM_BYTES, pack_datagrams

KEY = bytes(range(32))
MESSAGES = [
    M.MAVLink_heartbeat_message(2, 12, 157, 0x0406_0000, 4, 3),
    M.MAVLink_odometry_message(
        1,
        1,
        0,
        0.1,
        0.2,
        -1.0,
        [1, 0, 0, 0],
        0.1,
        0.2,
        0.3,
        0.01,
        0.02,
        0.03,
        [float("nan")] * 21,
        [float("nan")] * 21,
        0,
        0,
        0,
    ),  # fmt: skip
    M.MAVLink_timesync_message(123456789, 42),
    M.MAVLink_statustext_message(4, b"Arming denied: takeoff first"),
    M.MAVLink_set_attitude_target_message(0, 1, 1, 0x80, [1, 0, 0, 0], 0.1, 0.0, 0.0, 0.5),
    M.MAVLink_param_value_message(b"MPC_THR_HOVER", 0.5, M.MAV_PARAM_TYPE_REAL32, 900, 3),
]


def frames_of(sign: bool) -> list[bytes]:
    c = LinkCodec(1, 1, Signing(KEY, link_id=1, clock=lambda: 1.8e9) if sign else None)
    return [c.encode(m) for m in MESSAGES]


FRAMES = frames_of(False) + frames_of(True)
V1 = bytes(M1.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(
    M1.MAVLink(None, 255, 190)
))  # fmt: skip


def slow(codec: LinkCodec, data: bytes) -> Decoded:
    """The codec as it was: every datagram through pymavlink's parser."""
    fast = codec._decode_frames
    codec._decode_frames = lambda data: None
    try:
        return codec.decode(data)
    finally:
        codec._decode_frames = fast


def summary(dec: Decoded) -> tuple:
    # repr: NaN fields compare equal
    msgs = [(m.get_type(), bytes(m.get_msgbuf()), repr(m.to_dict())) for m in dec.messages]
    return msgs, dec.errors


@st.composite
def datagram(draw):
    frames = draw(st.lists(st.sampled_from([*FRAMES, V1]), min_size=1, max_size=6))
    data = bytearray(b"".join(frames))
    for _ in range(draw(st.integers(0, 3))):  # flipped bytes, anywhere (headers included)
        i = draw(st.integers(0, len(data) - 1))
        data[i] ^= draw(st.integers(1, 255))
    cut = draw(st.integers(0, 3))
    if cut:  # truncated by 0..40 bytes at the end
        data = data[: max(1, len(data) - draw(st.integers(1, 40)))]
    return bytes(data)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=datagram(), signing=st.booleans())
def test_the_fast_path_agrees_with_the_parser_on_any_datagram(data, signing):
    def codec():
        return LinkCodec(1, 1, Signing(KEY, link_id=0, clock=lambda: 1.8e9) if signing else None)

    a, b = codec(), codec()
    assert summary(a.decode(data)) == summary(slow(b, data))
    assert a.signed_seen == b.signed_seen


def test_good_frames_take_the_fast_path_and_broken_ones_the_parser():
    data = b"".join(FRAMES)
    c = LinkCodec(1, 1)
    msgs = c._decode_frames(data)
    assert [m.get_type() for m in msgs] == [m.get_type() for m in MESSAGES] * 2
    bad = bytearray(FRAMES[1])
    bad[-1] ^= 1  # CRC
    assert c._decode_frames(bytes(bad)) is None
    assert c.decode(bytes(bad)).errors == ["bad_crc"]
    assert c._decode_frames(FRAMES[0][:-3]) is None  # truncated
    assert c.decode(FRAMES[0] + FRAMES[2][:-3]).errors == ["truncated"]
    assert c._decode_frames(V1) is None and c.decode(V1).messages[0].command == 400
    unknown = FRAMES[2][:7] + (54321).to_bytes(3, "little") + FRAMES[2][10:]
    assert c._decode_frames(unknown) is None and c.decode(unknown).errors == ["unknown_id"]


def test_lockstep_datagrams_join_frames_in_order_under_the_limit():
    frames = [f for f in FRAMES for _ in range(3)]
    out = pack_datagrams(frames)
    assert b"".join(out) == b"".join(frames)  # order kept, nothing lost or split
    assert len(out) > 1 and all(len(d) <= MAX_DATAGRAM_BYTES for d in out)
    # each datagram holds whole frames: it decodes on its own to the frames it was made of
    c = LinkCodec(1, 1)
    got = [bytes(m.get_msgbuf()) for d in out for m in c.decode(d).messages]
    assert got == frames
    assert pack_datagrams([]) == []
    big = FRAMES[1] * 2
    assert pack_datagrams([big, FRAMES[0]], limit=len(big) - 1) == [big, FRAMES[0]]
    # sizes: a tick's usual answer is one datagram
    assert len(pack_datagrams(frames_of(False)[:3])) == 1
