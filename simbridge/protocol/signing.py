"""MAVLink 2 message signing, sans-IO: keys, signing timestamps, frame verification.

The MAVLink signing spec (https://mavlink.io/en/guide/message_signing.html): a signed
frame has ``MAVLINK_IFLAG_SIGNED`` in its incompat flags and ends in a 13-byte block
``link_id (1) | timestamp (6, little-endian) | signature (6)``, where the signature is the
first 48 bits of ``SHA-256(secret_key (32) + header + payload + CRC + link_id + timestamp)``.
The timestamp counts 10 microsecond units since 2015-01-01 00:00:00 UTC.

Outgoing frames are signed by pymavlink (``MAVLink.signing``); ``Signing.stamp()`` gives
the timestamp for the next frame: the wall clock or one more than the last one sent (or
accepted), whichever is larger, so it strictly increases even above 100 000 frames/s.

Incoming frames are checked by ``Signing.check`` rather than by pymavlink's
``check_signature``, which records a stream's timestamp *before* it has verified the
signature: one forged frame with a timestamp far in the future would then make every real
frame of that stream look replayed. Here a frame's signature is verified first and only an
authentic frame moves its stream's timestamp. Reasons a frame is refused (rejection kinds):

============== ==========================================================================
unsigned       no signature (MAVLink 1 frame, or MAVLink 2 without the signed flag)
bad_signature  a signature that does not match the key (a wrong key, a forged or altered
               frame)
replay         the timestamp is not above the last accepted one of its stream
               (sysid, compid, link_id): the same frame again, or one going backwards
old_timestamp  the first frame of a new stream, more than one minute (6 000 000 units)
               behind our own timestamp (the spec's rule against replaying old captures)
============== ==========================================================================

Nothing here reads a clock unless given one (``clock``: Unix seconds, ``time.time`` by
default); tests pass their own.
"""

from __future__ import annotations

import hashlib
import os
import time
from collections.abc import Callable, Mapping

from pymavlink.dialects.v20 import common as mavlink

KEY_LEN = 32
SIGNATURE_BLOCK_LEN = 13  # link_id 1 + timestamp 6 + signature 6
EPOCH_2015_UNIX_S = 1420070400  # 2015-01-01 00:00:00 UTC
UNITS_PER_S = 100_000  # the timestamp's unit is 10 us
NEW_STREAM_MAX_AGE = 60 * UNITS_PER_S  # the spec's one minute
TIMESTAMP_MAX = (1 << 48) - 1
REJECT_KINDS = ("unsigned", "bad_signature", "replay", "old_timestamp")
ENV_VAR = "QUATMPC_SIGNING_KEY"


class SigningKeyError(ValueError):
    """A key that cannot be read or is not 32 bytes; ``where`` names the file or variable."""

    def __init__(self, where: str, message: str):
        self.where, self.message = where, message
        super().__init__(f"{where}: {message}")


def parse_key(data: bytes, where: str) -> bytes:
    """32 raw bytes, or 64 hex digits (surrounding whitespace ignored)."""
    if len(data) == KEY_LEN:
        return bytes(data)
    text = data.strip()
    if len(text) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise SigningKeyError(
        where, f"a signing key must be 32 raw bytes or 64 hex digits (got {len(data)} bytes)"
    )


def load_key(
    path: str | None = None, env_name: str | None = None, environ: Mapping[str, str] | None = None
) -> bytes | None:
    """The key from ``path`` (a file), else from the environment variable ``env_name``, else
    from ``QUATMPC_SIGNING_KEY`` if set; None when none of them is given. Keys never come
    from the command line itself (``ps`` and shell histories show it to everyone)."""
    env = os.environ if environ is None else environ
    if path is not None:
        try:
            with open(path, "rb") as f:
                data = f.read(4 * KEY_LEN + 1)
        except OSError as e:
            raise SigningKeyError(path, f"cannot read signing key: {e.strerror or e}") from None
        return parse_key(data, path)
    if env_name is not None:
        if not env.get(env_name):
            raise SigningKeyError(
                f"${env_name}", "environment variable for the signing key is not set"
            )
        return parse_key(env[env_name].encode(), f"${env_name}")
    if env.get(ENV_VAR):
        return parse_key(env[ENV_VAR].encode(), f"${ENV_VAR}")
    return None


def timestamp_of_unix(unix_s: float) -> int:
    """Signing timestamp (10 us units since 2015-01-01 UTC) of a Unix time."""
    return max(0, int((unix_s - EPOCH_2015_UNIX_S) * UNITS_PER_S))


def frame_timestamp(frame: bytes) -> int:
    return int.from_bytes(frame[-12:-6], "little")


def signature(key: bytes, signed_part: bytes) -> bytes:
    """The 6-byte signature of everything in a frame before it."""
    return hashlib.sha256(key + signed_part).digest()[:6]


class Signing:
    """One endpoint's signing state on one link: what it sends from ``link_id`` and the
    timestamps of every stream it accepted."""

    def __init__(self, key: bytes, link_id: int = 0, clock: Callable[[], float] = time.time):
        if len(key) != KEY_LEN:
            raise SigningKeyError("key", f"a signing key must be {KEY_LEN} bytes, got {len(key)}")
        if not 0 <= link_id <= 255:
            raise ValueError(f"link_id {link_id} not in 0..255")
        self.key = bytes(key)
        self.link_id = link_id
        self.clock = clock
        self.timestamp = 0  # the last one sent or accepted
        self.streams: dict[
            tuple[int, int, int], int
        ] = {}  # (sysid, compid, link_id) -> last timestamp

    def now(self) -> int:
        """Our current timestamp: the clock, but never below what was sent or accepted."""
        return max(timestamp_of_unix(self.clock()), self.timestamp)

    def stamp(self) -> int:
        """The timestamp for the next frame we send (strictly increasing)."""
        self.timestamp = min(
            TIMESTAMP_MAX, max(timestamp_of_unix(self.clock()), self.timestamp + 1)
        )
        return self.timestamp

    def setup(self, mav: mavlink.MAVLink) -> None:
        """Make a pymavlink encoder sign what it packs (call ``prepare`` before each pack)."""
        mav.signing.secret_key = self.key
        mav.signing.link_id = self.link_id
        mav.signing.sign_outgoing = True

    def prepare(self, mav: mavlink.MAVLink) -> None:
        # pymavlink adds one per frame after signing; we set the value each time instead
        mav.signing.timestamp = self.stamp()

    def check(self, frame: bytes, src_system: int, src_component: int) -> str | None:
        """None if the frame is authentic and new, else its REJECT_KINDS reason."""
        signed_v2 = (
            len(frame) > SIGNATURE_BLOCK_LEN + 12
            and frame[0] == mavlink.PROTOCOL_MARKER_V2
            and frame[2] & mavlink.MAVLINK_IFLAG_SIGNED
        )
        if not signed_v2:
            return "unsigned"
        if signature(self.key, bytes(frame[:-6])) != bytes(frame[-6:]):
            return "bad_signature"  # verified before any state changes: forgeries move nothing
        ts = frame_timestamp(frame)
        stream = (src_system, src_component, frame[-13])
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                return "replay"
        elif ts + NEW_STREAM_MAX_AGE < self.now():
            return "old_timestamp"
        self.streams[stream] = ts
        self.timestamp = max(self.timestamp, ts)
        return None
