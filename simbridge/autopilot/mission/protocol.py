"""The MAVLink mission microservice of one link, as PX4's ``MavlinkMissionManager``
(``src/modules/mavlink/mavlink_mission.cpp``) answers it: upload (MISSION_COUNT ->
MISSION_REQUEST_INT* -> MISSION_ACK), download (MISSION_REQUEST_LIST -> MISSION_COUNT ->
MISSION_ITEM_INT* <- MISSION_ACK), clear (MISSION_CLEAR_ALL, or an upload of count 0),
MISSION_SET_CURRENT, retries and timeouts, for the mission, fence and rally lists.

Sans-IO: ``handle(msg, now_us)`` and ``tick(now_us)`` return the messages to send on this
link; refusals also go to the outbox as STATUSTEXT (PX4's ``send_statustext_critical`` words,
with the reason added). The state machine is data: ``TRANSITIONS`` maps (state, message type)
to the handler; a pair that is not there is one PX4 ignores.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as M

from ..mission_item import MISSION, MISSION_TYPES, MissionItem
from ..outbox import Outbox
from . import items as itemcodec
from .store import MAX_COUNT, MissionStore

IDLE, SENDLIST, GETLIST = "idle", "sendlist", "getlist"  # MAVLINK_WPM_STATE_*
# mavlink_mission.h: give up a transfer after 5 s without a message from the partner;
# re-request the expected item after 0.5 s without it
PROTOCOL_TIMEOUT_US = 5_000_000
RETRY_TIMEOUT_US = 500_000
MAV_MISSION_TYPE_ALL = 255
MAV_COMP_ID_MISSIONPLANNER = 190
ITEM_TYPES = ("MISSION_ITEM_INT", "MISSION_ITEM")
REQUEST_TYPES = ("MISSION_REQUEST_INT", "MISSION_REQUEST")

# (state, message type) -> handler name; the message types PX4's handle_message dispatches
TRANSITIONS: dict[tuple[str, str], str] = {
    (IDLE, "MISSION_COUNT"): "_start_upload",
    (GETLIST, "MISSION_COUNT"): "_count_again",
    (SENDLIST, "MISSION_COUNT"): "_busy_count",
    (IDLE, "MISSION_REQUEST_LIST"): "_start_download",
    (SENDLIST, "MISSION_REQUEST_LIST"): "_start_download",
    (GETLIST, "MISSION_REQUEST_LIST"): "_busy_download",
    (SENDLIST, "MISSION_REQUEST_INT"): "_request",
    (SENDLIST, "MISSION_REQUEST"): "_request",
    (IDLE, "MISSION_REQUEST_INT"): "_request_idle",
    (IDLE, "MISSION_REQUEST"): "_request_idle",
    (GETLIST, "MISSION_REQUEST_INT"): "_busy_request",
    (GETLIST, "MISSION_REQUEST"): "_busy_request",
    (GETLIST, "MISSION_ITEM_INT"): "_item",
    (GETLIST, "MISSION_ITEM"): "_item",
    (IDLE, "MISSION_ITEM_INT"): "_item_idle",
    (IDLE, "MISSION_ITEM"): "_item_idle",
    (SENDLIST, "MISSION_ITEM_INT"): "_busy_item",
    (SENDLIST, "MISSION_ITEM"): "_busy_item",
    (SENDLIST, "MISSION_ACK"): "_download_acked",
    (GETLIST, "MISSION_ACK"): "_upload_acked",
    (IDLE, "MISSION_CLEAR_ALL"): "_clear",
    (SENDLIST, "MISSION_CLEAR_ALL"): "_busy_clear",
    (GETLIST, "MISSION_CLEAR_ALL"): "_busy_clear",
    (IDLE, "MISSION_SET_CURRENT"): "_set_current",
    (SENDLIST, "MISSION_SET_CURRENT"): "_busy_set_current",
    (GETLIST, "MISSION_SET_CURRENT"): "_busy_set_current",
}
MESSAGE_TYPES = frozenset(t for _, t in TRANSITIONS)
REFUSED = "mission_refused"  # the outbox rejection kind of every refusal here


@dataclass
class Transfer:
    """PX4's ``_transfer_*`` members: what the current (or last) transfer is."""

    mission_type: int = MISSION
    seq: int = 0  # the item expected next (upload) / requested next (download)
    count: int = 0
    partner: tuple[int, int] = (0, 0)
    int_mode: bool = True
    current_seq: int = -1
    staged: list[MissionItem] = field(default_factory=list)
    last_recv_us: int = 0
    last_sent_us: int = 0


class MissionProtocol:
    """One link's mission manager over the shared ``store``. ``set_current(seq)`` makes a
    mission item current (MISSION_SET_CURRENT; the executor's), ``current_seq()`` is the
    current one (the ``current`` flag of downloaded items)."""

    def __init__(
        self,
        store: MissionStore,
        outbox: Outbox,
        sysid: int,
        compid: int,
        set_current: Callable[[int], None],
        current_seq: Callable[[], int],
    ):
        self.store, self.outbox = store, outbox
        self.sysid, self.compid = sysid, compid
        self.set_current, self.current_seq = set_current, current_seq
        self.state = IDLE
        self.t = Transfer()
        self._out: list = []
        self._now = 0

    # ------------------------------------------------------------------ the I/O-free API
    def handle(self, msg, now_us: int) -> list:
        """One mission message from a client; returns the messages to send on this link."""
        self._now = now_us
        if not self._for_me(msg):
            self.outbox.reject(
                "wrong_target",
                f"ignored {msg.get_type()} for {msg.target_system}/{msg.target_component}",
            )
            return []
        name = TRANSITIONS.get((self.state, msg.get_type()))
        if name is not None:
            getattr(self, name)(msg)
        else:  # PX4 ignores it (e.g. a MISSION_ACK with no transfer)
            self.outbox.rejections["mission_ignored"] += 1
        return self._drain()

    def tick(self, now_us: int) -> list:
        """Retries and timeouts (PX4 ``MavlinkMissionManager::send``, every mavlink cycle)."""
        self._now = now_us
        t = self.t
        if self.state == GETLIST and now_us - t.last_sent_us > RETRY_TIMEOUT_US:
            self._send_request()
        elif self.state != IDLE and now_us - t.last_recv_us > PROTOCOL_TIMEOUT_US:
            self._refuse("Operation timeout")
            self._to_idle()
        return self._drain()

    # ------------------------------------------------------------------ helpers
    def _drain(self) -> list:
        out, self._out = self._out, []
        return out

    def _for_me(self, msg) -> bool:
        """CHECK_SYSID_COMPID_MISSION: our sysid, and our compid, the mission planner or all."""
        return msg.target_system == self.sysid and msg.target_component in (
            self.compid,
            MAV_COMP_ID_MISSIONPLANNER,
            0,
        )

    def _refuse(self, text: str) -> None:
        self.outbox.refuse(REFUSED, M.MAV_SEVERITY_CRITICAL, text)

    def _ack(self, to: tuple[int, int], result: int, mission_type: int | None = None) -> None:
        mtype = self.t.mission_type if mission_type is None else mission_type
        self._out.append(M.MAVLink_mission_ack_message(to[0], to[1], result, mtype))

    def _to_idle(self) -> None:
        """switch_to_idle_state; a transfer this link started ends (``_transfer_in_progress``)."""
        if self.state == GETLIST:
            self.store.transfer_in_progress = False
        self.state = IDLE

    def _send_request(self) -> None:
        t = self.t
        t.last_sent_us = self._now
        cls = (
            M.MAVLink_mission_request_int_message
            if t.int_mode
            else M.MAVLink_mission_request_message
        )
        self._out.append(cls(t.partner[0], t.partner[1], t.seq, t.mission_type))

    def _stored(self, mission_type: int) -> tuple[MissionItem, ...]:
        """The list of a type; none for a type PX4 does not know (its count is 0 there)."""
        return self.store.items(mission_type) if mission_type in MISSION_TYPES else ()

    @staticmethod
    def _src(msg) -> tuple[int, int]:
        return (msg.get_srcSystem(), msg.get_srcComponent())

    # ------------------------------------------------------------------ upload
    def _start_upload(self, msg) -> None:
        src, mtype, count = self._src(msg), int(msg.mission_type), int(msg.count)
        if self.store.transfer_in_progress:  # another link is uploading
            self._refuse("WPM: IGN MISSION_COUNT: Busy (upload on another link)")
            self._ack(src, M.MAV_MISSION_ERROR, mtype)
            return
        if mtype not in MISSION_TYPES:
            self._refuse(f"WPM: IGN MISSION_COUNT: unknown mission type {mtype}")
            self._ack(src, M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        self.t.mission_type = mtype
        if count > MAX_COUNT[mtype]:
            self._refuse(f"WPM: MISSION_COUNT {count}: too many items, max {MAX_COUNT[mtype]}")
            self._ack(src, M.MAV_MISSION_NO_SPACE)
            return
        if count == 0:  # a clear: PX4 stores the empty list and stays idle
            self.store.replace(mtype, ())
            self.t.partner = src
            self._ack(src, M.MAV_MISSION_ACCEPTED)
            return
        self.t = Transfer(mtype, 0, count, src, True, -1, [], self._now, self._now)
        self.state = GETLIST
        self.store.transfer_in_progress = True
        self._send_request()

    def _count_again(self, msg) -> None:
        self.t.last_recv_us = self._now
        if self.t.seq == 0:  # our first MISSION_REQUEST was lost: ask again
            self._send_request()
            return
        self._refuse("WPM: REJ. CMD: Busy")
        self._ack(self.t.partner, M.MAV_MISSION_ERROR)

    def _busy_count(self, msg) -> None:
        self._refuse("WPM: IGN MISSION_COUNT: Busy")
        self._ack(self._src(msg), M.MAV_MISSION_ERROR, int(msg.mission_type))

    def _item(self, msg) -> None:
        t = self.t
        if int(msg.mission_type) != t.mission_type:
            self._refuse(f"WPM: unexpected mission type {msg.mission_type}")
            self._ack(t.partner, M.MAV_MISSION_ERROR)
            return
        t.last_recv_us = self._now
        if int(msg.seq) != t.seq:  # not the expected one: ignored (the retry asks again)
            self.outbox.rejections["mission_ignored"] += 1
            return
        t.int_mode = msg.get_type() == "MISSION_ITEM_INT"
        try:
            item = itemcodec.parse(msg, t.mission_type)
        except itemcodec.ItemRefused as e:
            self._refuse(f"IGN MISSION_ITEM {msg.seq}: {e.why}")
            self._ack(t.partner, e.result)
            self._to_idle()
            return
        t.staged.append(item)
        if msg.current:
            t.current_seq = item.seq
        t.seq += 1
        if t.seq < t.count:
            self._send_request()
            return
        self.store.replace(t.mission_type, t.staged, t.current_seq)
        self._to_idle()
        self._ack(t.partner, M.MAV_MISSION_ACCEPTED)

    def _item_idle(self, msg) -> None:
        t = self.t
        if t.seq == int(msg.seq) + 1 and t.partner == self._src(msg):
            # the last item again: the client missed our final ACK
            self._ack(t.partner, M.MAV_MISSION_ACCEPTED)
            return
        self._refuse("IGN MISSION_ITEM: No transfer")
        self._ack(self._src(msg), M.MAV_MISSION_ERROR, int(msg.mission_type))

    def _busy_item(self, msg) -> None:
        self._refuse("IGN MISSION_ITEM: Busy")
        self._ack(self._src(msg), M.MAV_MISSION_ERROR, int(msg.mission_type))

    def _upload_acked(self, msg) -> None:
        """A MISSION_ACK during our upload: the client cancels (or says it cannot do int)."""
        if self._src(msg) != self.t.partner:
            self._refuse("REJ. WP CMD: partner id mismatch")
            return
        if msg.type == M.MAV_MISSION_UNSUPPORTED:  # switch int <-> float and ask again
            self.t.int_mode = not self.t.int_mode
            self._send_request()
        elif msg.type == M.MAV_MISSION_OPERATION_CANCELLED:
            self._to_idle()

    # ------------------------------------------------------------------ download
    def _start_download(self, msg) -> None:
        t, mtype = self.t, int(msg.mission_type)
        if self.state == SENDLIST and mtype != t.mission_type:
            if t.seq != len(self._stored(t.mission_type)):
                self._busy_download(msg)
                return
        count = len(self._stored(mtype))
        self.t = Transfer(mtype, 0, count, self._src(msg), True, -1, [], self._now, self._now)
        self.state = SENDLIST
        self._out.append(M.MAVLink_mission_count_message(*self.t.partner, count, mtype))

    def _busy_download(self, msg) -> None:
        self.outbox.refuse(
            REFUSED, M.MAV_SEVERITY_INFO, "Mission download request ignored, already active"
        )

    def _request(self, msg) -> None:
        t = self.t
        if self._src(msg) != t.partner:
            self._refuse("WPM: REJ. CMD: partner id mismatch")
            return
        if int(msg.mission_type) != t.mission_type:
            self.outbox.rejections["mission_ignored"] += 1  # PX4 only warns in its console
            return
        t.last_recv_us = self._now
        seq = int(msg.seq)
        if seq == t.seq and t.seq < t.count:
            t.seq += 1
        elif seq != t.seq - 1:  # neither the next one nor the last one again
            self._to_idle()
            self._ack(t.partner, M.MAV_MISSION_ERROR)
            self._refuse(f"WPM: REJ. CMD: Req. WP was unexpected ({seq})")
            return
        t.int_mode = msg.get_type() == "MISSION_REQUEST_INT"
        stored = self._stored(t.mission_type)
        if seq >= len(stored):  # the list shrank meanwhile
            self._to_idle()
            self._ack(t.partner, M.MAV_MISSION_ERROR)
            self._refuse(f"WPM: REJ. CMD: Req. WP was unexpected ({seq})")
            return
        t.last_sent_us = self._now
        current = t.mission_type == MISSION and seq == self.current_seq()
        self._out.append(itemcodec.to_message(stored[seq], t.partner, current, t.int_mode))

    def _request_idle(self, msg) -> None:
        # PX4: "Silently ignore this as some OSDs have buggy mission protocol implementations"
        self.outbox.rejections["mission_ignored"] += 1

    def _busy_request(self, msg) -> None:
        self._refuse("WPM: REJ. CMD: Busy")

    def _download_acked(self, msg) -> None:
        if self._src(msg) != self.t.partner:
            self._refuse("REJ. WP CMD: partner id mismatch")
            return
        if int(msg.mission_type) == self.t.mission_type:
            self._to_idle()

    # ------------------------------------------------------------------ clear, current
    def _clear(self, msg) -> None:
        mtype = int(msg.mission_type)
        src = self._src(msg)
        if self.store.transfer_in_progress:
            self._refuse("WPM: IGN CLEAR CMD: Busy (upload on another link)")
            self._ack(src, M.MAV_MISSION_ERROR, mtype)
            return
        if mtype == MAV_MISSION_TYPE_ALL:
            for t in MISSION_TYPES:
                self.store.replace(t, ())
        elif mtype in MISSION_TYPES:
            self.store.replace(mtype, ())
        else:
            self._refuse(f"WPM: IGN CLEAR CMD: unknown mission type {mtype}")
            self._ack(src, M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        self.t.mission_type = mtype
        self._ack(src, M.MAV_MISSION_ACCEPTED, mtype)

    def _busy_clear(self, msg) -> None:
        self._refuse("WPM: IGN CLEAR CMD: Busy")

    def _set_current(self, msg) -> None:
        if int(msg.seq) < self.store.count(MISSION):
            self.set_current(int(msg.seq))
        else:
            self._refuse(f"WPM: WP CURR CMD: Not in list ({msg.seq})")

    def _busy_set_current(self, msg) -> None:
        self._refuse("WPM: IGN WP CURR CMD: Busy")
