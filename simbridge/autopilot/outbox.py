"""What the vehicle sends, in order, and the rejection bookkeeping with its rate-limited
STATUSTEXT (a flood of bad input gives the operator one line per kind per interval, with the
count since the last line, not a line per datagram).

PX4 says why it refuses each user request (commander ``mavlink_log_critical``); we do too,
but at most ``TEXT_BURST`` at once per kind and then one per ``REFUSAL_TEXT_INTERVAL_US``.

Rejection kinds (``rejections``; the codec's frame kinds come in through ``bad_frame``):

====================== ================================================================
garbage, bad_crc,      datagrams the codec could not turn into a message (``codec``)
truncated, unknown_id,
malformed
unsigned,              with a signing key (``simbridge.protocol.signing``): a frame without a
bad_signature,         signature, with a wrong one, with a timestamp not above its stream's
replay, old_timestamp  last, or a new stream more than a minute old; the codec drops these
                       before the core, so they never act (HEARTBEAT included)
wrong_target           a command / setpoint / param message for another system/component
nan_setpoint           a setpoint with a non-finite field it uses
out_of_range           a setpoint beyond the plausibility bounds (``receiver.MAX_*``)
non_unit_quaternion    an attitude setpoint whose quaternion norm is not 1
empty_setpoint         a setpoint that ignores every field of an axis
unsupported_frame,     a setpoint this vehicle cannot follow (frames, force, groups)
unsupported_setpoint
bad_command_param      a command parameter that is non-finite or out of its domain
unsupported_command    a command this vehicle does not know (ACK UNSUPPORTED, no text)
unknown_mode           a mode request naming no PX4 mode
unknown_param,         PARAM_* for a name/index that does not exist, or a refused value
param_rejected
arming_denied,         user requests refused by PX4's rules (text on every request, as PX4,
disarming_denied,      but at most ``TEXT_BURST`` per kind and then one per second)
mode_rejected
internal_error         a handler raised (never expected)
====================== ================================================================
"""

from __future__ import annotations

from collections import Counter

from pymavlink.dialects.v20 import common as M

from .state import VehicleState

GCS, API = 0, 1
LINKS = (GCS, API)
LINK_NAMES = ("gcs", "api")

REJECT_TEXT_INTERVAL_US = 5_000_000
TEXT_BURST = 5
REFUSAL_TEXT_INTERVAL_US = 1_000_000


def text_bytes(s: str) -> bytes:
    return s.encode("ascii", "replace")


class Outbox:
    """Outgoing ``(link, message)`` pairs until ``drain()``; rejection counters per kind."""

    def __init__(self, clock: VehicleState):
        self._clock = clock
        self._out: list = []
        self.rejections: Counter = Counter()
        self.texts_suppressed: Counter = Counter()  # rejection STATUSTEXTs held back, per kind
        self.reported: set[str] = set()  # kinds reported at least once
        self._text_at_us: dict[str, int] = {}  # kind -> time of its last STATUSTEXT
        self._text_tokens: dict[str, float] = {}  # kind -> refusal texts left in the burst
        self._statustext_id = 0

    def drain(self) -> list:
        out, self._out = self._out, []
        return out

    def emit(self, link: int, msg) -> None:
        self._out.append((link, msg))

    def emit_all(self, msg) -> None:
        for link in LINKS:
            self._out.append((link, msg))

    def text(self, severity: int, text: str) -> None:
        """STATUSTEXT to both links, chunked at 50 characters as PX4 does."""
        self._statustext_id = (self._statustext_id + 1) % 65536 or 1
        data = text_bytes(text)
        chunks = [data[i : i + 50] for i in range(0, len(data), 50)] or [b""]
        for seq, chunk in enumerate(chunks):
            msg_id = self._statustext_id if len(chunks) > 1 else 0
            self.emit_all(M.MAVLink_statustext_message(severity, chunk, msg_id, seq))

    def reject(self, kind: str, text: str) -> None:
        """Count a rejection; STATUSTEXT for the first of each kind, then at most one per
        ``REJECT_TEXT_INTERVAL_US`` of simulated time, saying how many were held back."""
        self.rejections[kind] += 1
        now = self._clock.time_us
        last = self._text_at_us.get(kind)
        if last is not None and now - last < REJECT_TEXT_INTERVAL_US:
            self.texts_suppressed[kind] += 1
            return
        held = self.texts_suppressed.pop(kind, 0)
        self._text_at_us[kind] = now
        self.reported.add(kind)
        self.text(M.MAV_SEVERITY_WARNING, f"{text} (+{held} more)" if held else text)

    def refuse(self, kind: str, severity: int, text: str) -> None:
        """Count a refused user request and say why (a token bucket per kind)."""
        self.rejections[kind] += 1
        now = self._clock.time_us
        last = self._text_at_us.get(kind, now)
        tokens = min(
            float(TEXT_BURST),
            self._text_tokens.get(kind, float(TEXT_BURST))
            + (now - last) / REFUSAL_TEXT_INTERVAL_US,
        )
        self._text_at_us[kind] = now
        if tokens < 1.0:
            self._text_tokens[kind] = tokens
            self.texts_suppressed[kind] += 1
            return
        self._text_tokens[kind] = tokens - 1.0
        self.reported.add(kind)
        self.text(severity, text)
