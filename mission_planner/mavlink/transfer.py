"""Mission transfers as state machines: upload, download, clear, set current.

Shaped after MAVSDK's mission transfer client: one object per transfer, an explicit step, its own
retry counter and deadline, one result enum (MissionResult). The objects do no I/O and read no
clock; a driver (client.py) feeds them the vessel's messages and the time and sends what they
return::

    out = transfer.start(now)          # the first message
    out = transfer.handle(msg, now)    # a message from the vessel (the driver filtered its source)
    out = transfer.poll(now)           # at or past transfer.deadline: resend, or give up
    out = transfer.cancel()            # stop, telling the vessel where the protocol has a way
    transfer.outcome                   # None while running, then an Outcome

A transfer ends on the vessel's MISSION_ACK (upload, clear), on our own MISSION_ACK after the last
item (download), on MISSION_CURRENT naming the requested item (set current), or on giving up.

Timing (MAVLink mission protocol): 1500 ms to wait for an answer to MISSION_COUNT,
MISSION_REQUEST_LIST, MISSION_CLEAR_ALL and MISSION_SET_CURRENT, and 250 ms for an item asked
for; 5 retries. With a :class:`protocol.retransmit.RoundTripEstimator` (the client keeps one per
vessel) a mission transfer waits the retransmission timeout of the measured round trip instead,
doubled on each resend and never longer than the spec's: a lost message costs little more than a
round trip. In an upload the vessel drives the items (it re-requests on its own timeout), so
between items nothing is resent: the vessel is given up on after ``retries + 1`` periods of
1500 ms without a word from it. Once every item went out, the last one is resent every 250 ms
until the MISSION_ACK comes (a vessel still waiting for it takes it, one that already sent its
ACK ignores it). A download keeps up to ``window`` requests out (:class:`DownloadTransfer`).
``retries`` counts our own resends or quiet periods without hearing from the
vessel: any answer of the vessel that shows it is alive and still in the transfer (a request,
even a repeated one; an INVALID_SEQUENCE NACK) resets it. A vessel that keeps answering without
asking for a new item is given up on after MAX_ANSWERS_WITHOUT_PROGRESS such answers.

Upload rules: requests (MISSION_REQUEST_INT, or legacy MISSION_REQUEST: answered with
MISSION_ITEM_INT all the same) are answered in whatever order and as often as they come; a request
beyond the mission is a protocol error; MISSION_ACK ACCEPTED is success only once every item went
out at least once; MAV_MISSION_INVALID_SEQUENCE after items went out is what ArduPilot answers to a
duplicated item while it stays in the transfer (the spec: out-of-sequence items are recoverable),
so it does not end it; MAV_MISSION_ERROR once every item went out may be ArduPilot's answer to an
item after its upload ended (the last one resent, or duplicated by the link), so the end stays
uncertain (``ack_uncertain``); any other
MISSION_ACK ends it with its result. Messages of another mission_type belong to another transfer
and are ignored.

A cancel sends MISSION_ACK OPERATION_CANCELLED, as the spec has it; ArduPilot ignores it: the
items it got stay written over its old mission (cut to the new count at MISSION_COUNT), and it
keeps asking for the next one until 8 s without an item, refusing downloads meanwhile. A new
MISSION_COUNT from the same ground station starts its upload again (PARTIAL_MISSION says so in
the outcome).

References
----------
MAVLink mission protocol, https://mavlink.io/en/services/mission.html; MAVSDK
``mavlink_mission_transfer_client.cpp`` (shape); ArduPilot ``MissionItemProtocol.cpp`` (its
INVALID_SEQUENCE answer to an item it did not ask for).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum, auto
from typing import Generic, TypeVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink.link import Message
from mission_planner.mavlink.results import CommandResult, MissionResult, Outcome
from protocol.missions import MissionItem, item_from_message, item_message
from protocol.retransmit import RoundTripEstimator

__all__ = [
    "DEFAULT_ITEM_TIMEOUT_S",
    "DEFAULT_RETRIES",
    "DEFAULT_TIMEOUTS",
    "DEFAULT_TIMEOUT_S",
    "MAX_ANSWERS_WITHOUT_PROGRESS",
    "MAX_ITEMS",
    "MISSION_TYPES",
    "PARTIAL_MISSION",
    "UPLOAD_LEFT_OPEN_S",
    "ClearStep",
    "ClearTransfer",
    "DownloadStep",
    "DownloadTransfer",
    "MissionTypeTransfer",
    "SetCurrentStep",
    "SetCurrentTransfer",
    "Timeouts",
    "Transfer",
    "UploadStep",
    "UploadTransfer",
    "check_items",
    "items_named",
]

DEFAULT_TIMEOUT_S = 1.5
DEFAULT_ITEM_TIMEOUT_S = 0.25
DEFAULT_RETRIES = 5
MAX_ANSWERS_WITHOUT_PROGRESS = 40  # 10 s of answers at the 250 ms item timeout
MAX_ITEMS = 65535  # MISSION_COUNT.count is a uint16
PARTIAL_MISSION = (
    "the vessel may hold part of the new mission (ArduPilot cuts its mission to the new count "
    "and writes each item as it comes; a cancel does not stop it: it waits 8 s for the next item "
    "and refuses downloads meanwhile)"
)
"""What an upload that ended early may have left on the vessel."""
UPLOAD_LEFT_OPEN_S = 10.0
"""How long after an upload of ours ended early the vessel may still hold it open: ArduPilot
gives one up 8 s after its last item came (upload_timeout_ms), whatever we said; a margin for
what is still on its way."""
MISSION_TYPES = {
    mavlink.MAV_MISSION_TYPE_MISSION: "MISSION",
    mavlink.MAV_MISSION_TYPE_FENCE: "FENCE",
    mavlink.MAV_MISSION_TYPE_RALLY: "RALLY",
}
_INT32 = (-(2**31), 2**31 - 1)


@dataclass(frozen=True)
class Timeouts:
    """How long to wait for the vessel, and how often to resend before giving up.

    ``timeout_s`` for answers to MISSION_COUNT, MISSION_REQUEST_LIST, MISSION_CLEAR_ALL,
    MISSION_SET_CURRENT and COMMAND_LONG; ``item_timeout_s`` between mission items.
    """

    timeout_s: float = DEFAULT_TIMEOUT_S
    item_timeout_s: float = DEFAULT_ITEM_TIMEOUT_S
    retries: int = DEFAULT_RETRIES

    def __post_init__(self) -> None:
        if not (self.timeout_s > 0 and self.item_timeout_s > 0):
            raise ValueError(
                f"timeouts must be > 0 s, got timeout_s={self.timeout_s}, "
                f"item_timeout_s={self.item_timeout_s}"
            )
        if self.retries < 0:
            raise ValueError(f"retries must be >= 0, got {self.retries}")


DEFAULT_TIMEOUTS = Timeouts()


def _mission_type_error(mission_type: int) -> str | None:
    if mission_type in MISSION_TYPES:
        return None
    names = ", ".join(f"{name} ({code})" for code, name in MISSION_TYPES.items())
    return f"mission_type {mission_type} is not one of {names}"


def check_items(items: Sequence[MissionItem], mission_type: int) -> str | None:
    """None if ``items`` can go out as one ``mission_type`` upload, else what is wrong with them."""
    problem = _mission_type_error(mission_type)
    if problem is not None:
        return problem
    if len(items) > MAX_ITEMS:
        return f"{len(items)} items, at most {MAX_ITEMS} fit in one mission"
    for seq, item in enumerate(items):
        if item.mission_type != mission_type:
            return (
                f"item {seq} has mission_type {item.mission_type}, "
                f"the upload is for mission_type {mission_type}"
            )
        if not (_INT32[0] <= item.x <= _INT32[1] and _INT32[0] <= item.y <= _INT32[1]):
            return f"item {seq}: x/y ({item.x}, {item.y}) do not fit MISSION_ITEM_INT's int32"
        if not (0 <= item.command <= 0xFFFF and 0 <= item.frame <= 0xFF):
            return f"item {seq}: command {item.command} or frame {item.frame} out of range"
    return None


R = TypeVar("R", MissionResult, CommandResult)
S = TypeVar("S", bound=Enum)


class Transfer(ABC, Generic[R, S]):
    """What every transfer has: its step (an enum ``S``), its deadline and retries, and an
    outcome whose result is a member of its result enum ``R`` (``results``). The driver
    (client.py) calls only :meth:`start`, :meth:`handle`, :meth:`poll` and :meth:`cancel`, and
    reads ``outcome``, ``deadline``, ``step`` and ``progress``.

    Subclasses say what the first message is (:meth:`_first_messages`), what the vessel's answers
    do (:meth:`handle`) and how giving up reads (:meth:`_timed_out`); :meth:`_cancel_messages`
    tells the vessel of a cancel where the protocol has a way.
    """

    results: type[R]
    step: S

    def __init__(
        self,
        step: S,
        target_system: int,
        target_component: int,
        timeouts: Timeouts,
        rtt: RoundTripEstimator | None = None,
    ) -> None:
        self.step = step
        self.target_system = target_system
        self.target_component = target_component
        self.timeouts = timeouts
        self.rtt = rtt
        self.outcome: Outcome | None = None
        self.deadline = math.inf
        self._retries = 0
        self._resend: list[Message] = []
        self._ceiling_s = timeouts.timeout_s
        self._adaptive = True
        self._resends = 0
        self._sent_at = math.inf

    @property
    def progress(self) -> tuple[int, int]:
        """(items done, items in all); (0, 0) for transfers without items."""
        return (0, 0)

    def start(self, now: float) -> list[Message]:
        """The first message(s), waiting an answer timeout for the vessel; nothing if the
        transfer ended before it began (bad input)."""
        if self.outcome is not None:
            return []
        return self._expect(self._first_messages(), now, self.timeouts.timeout_s, alive=True)

    @abstractmethod
    def handle(self, msg: Message, now: float) -> list[Message]:
        """Take a message from the vessel (the driver filtered its source); what to send."""

    def poll(self, now: float) -> list[Message]:
        """At or past the deadline: resend what is unanswered, or give up with TIMEOUT."""
        if self.outcome is not None or now < self.deadline:
            return []
        if self._retries >= self.timeouts.retries:
            self._timed_out()
            return []
        self._retries += 1
        self._resends += 1
        self.deadline = now + self._wait_s(self._resends)
        return self._resend_messages()

    def cancel(self) -> list[Message]:
        """End the transfer as CANCELLED; returns what tells the vessel, if anything."""
        if self.outcome is not None:
            return []
        self._finish(self.results.CANCELLED, self._cancelled_detail())
        return self._cancel_messages()

    @abstractmethod
    def _first_messages(self) -> list[Message]:
        """What :meth:`start` sends."""

    @abstractmethod
    def _timed_out(self) -> None:
        """Give up (the retries are spent): finish with TIMEOUT and say where it stopped."""

    def _resend_messages(self) -> list[Message]:
        return list(self._resend)

    def _cancel_messages(self) -> list[Message]:
        return []

    def _cancelled_detail(self) -> str:
        return "cancelled by the caller"

    def _expect(
        self,
        messages: list[Message],
        now: float,
        ceiling_s: float,
        *,
        alive: bool,
        adaptive: bool = True,
    ) -> list[Message]:
        """Send ``messages`` and wait for an answer, resending them on timeout; ``alive``: the
        vessel just spoke. The wait is ``ceiling_s`` (the spec's timeout), or with a round-trip
        estimator and ``adaptive`` the retransmission timeout it gives (at most ``ceiling_s``)."""
        self._resend = messages
        self._ceiling_s = ceiling_s
        self._adaptive = adaptive
        self._resends = 0
        self._sent_at = now
        self.deadline = now + self._wait_s(0)
        if alive:
            self._retries = 0
        return messages

    def _wait_s(self, resends: int) -> float:
        if self.rtt is None or not self._adaptive:
            return self._ceiling_s
        return self.rtt.timeout_s(self._ceiling_s, resends)

    def _answered(self, now: float) -> None:
        """What :meth:`_expect` waited for came: a round trip, if it went out once (Karn's rule)."""
        if self.rtt is not None and self._resends == 0 and math.isfinite(self._sent_at):
            self.rtt.sample(now - self._sent_at)

    def _finish(self, result: R, detail: str, items: Sequence[MissionItem] = ()) -> None:
        self.outcome = Outcome(result, detail, self.step, tuple(items))
        self.deadline = math.inf

    def _ack(self, result: int, mission_type: int) -> Message:
        return mavlink.MAVLink_mission_ack_message(
            self.target_system, self.target_component, result, mission_type
        )


class MissionTypeTransfer(Transfer[MissionResult, S]):
    """A transfer of one ``mission_type``'s items (upload, download, clear): its type checked
    before anything is sent; with ``cancel_with_ack`` a cancel is told to the vessel as
    MISSION_ACK OPERATION_CANCELLED (the mission protocol's way to end an upload or a download)."""

    results = MissionResult
    cancel_with_ack = False

    def __init__(
        self,
        step: S,
        mission_type: int,
        target_system: int,
        target_component: int,
        timeouts: Timeouts,
        rtt: RoundTripEstimator | None = None,
    ) -> None:
        super().__init__(step, target_system, target_component, timeouts, rtt)
        self.mission_type = mission_type
        problem = _mission_type_error(mission_type)
        if problem is not None:
            self._finish(MissionResult.INVALID_INPUT, problem)

    def _cancel_messages(self) -> list[Message]:
        if not self.cancel_with_ack:
            return []
        return [self._ack(mavlink.MAV_MISSION_OPERATION_CANCELLED, self.mission_type)]


class UploadStep(Enum):
    """Where an upload is: waiting for the first request, answering requests, waiting for the ACK."""

    SEND_COUNT = auto()
    SEND_ITEMS = auto()
    AWAIT_ACK = auto()


class UploadTransfer(MissionTypeTransfer[UploadStep]):
    """MISSION_COUNT -> MISSION_REQUEST_INT / MISSION_ITEM_INT ... -> MISSION_ACK.

    ``items`` go out as they are, numbered from 0: the ArduPilot home placeholder, if wanted, is
    already among them (items.with_home_placeholder). Bad input ends the transfer at once with
    INVALID_INPUT, before anything is sent. ``after_open_upload``: an earlier upload of ours may
    still be open on the vessel (it ended early less than UPLOAD_LEFT_OPEN_S ago, and ArduPilot
    ignores a cancel); until the vessel asks for item 0, its requests for other items and its
    INVALID_SEQUENCE answers belong to that upload and are ignored.
    """

    cancel_with_ack = True

    def __init__(
        self,
        items: Sequence[MissionItem],
        *,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        target_system: int,
        target_component: int,
        timeouts: Timeouts = DEFAULT_TIMEOUTS,
        rtt: RoundTripEstimator | None = None,
        after_open_upload: bool = False,
    ) -> None:
        super().__init__(
            UploadStep.SEND_COUNT, mission_type, target_system, target_component, timeouts, rtt
        )
        self.after_open_upload = after_open_upload
        self._items = tuple(items)
        self._sent: set[int] = set()
        self._item_sends: dict[int, int] = {}
        self._answers_without_progress = 0
        self._last_seq: int | None = None
        self._nacked_sequence = False
        self._resent_last = False
        problem = check_items(self._items, mission_type)
        if problem is not None and self.outcome is None:
            self._finish(MissionResult.INVALID_INPUT, problem)

    @property
    def progress(self) -> tuple[int, int]:
        return (len(self._sent), len(self._items))

    def _cancelled_detail(self) -> str:
        return (
            f"cancelled by the caller after {len(self._sent)} of {len(self._items)} items went "
            f"out: {PARTIAL_MISSION}"
        )

    def _first_messages(self) -> list[Message]:
        count = mavlink.MAVLink_mission_count_message(
            self.target_system, self.target_component, len(self._items), self.mission_type
        )
        return [count]

    def handle(self, msg: Message, now: float) -> list[Message]:
        if self.outcome is not None or getattr(msg, "mission_type", None) != self.mission_type:
            return []
        kind = msg.get_type()
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return self._on_request(msg.seq, now)
        if kind == "MISSION_ACK":
            return self._on_ack(msg.type, now)
        return []

    def _on_request(self, seq: int, now: float) -> list[Message]:
        total = len(self._items)
        if self.after_open_upload and self.step is UploadStep.SEND_COUNT and seq != 0:
            # ArduPilot starts an upload at item 0: this asks for an item of the earlier upload
            # still open on it, which our MISSION_COUNT has not reached yet. Answered, it would
            # write our items into that upload.
            return []
        if seq >= total:
            self._finish(
                MissionResult.PROTOCOL_ERROR,
                f"vessel requested item {seq} of a {total}-item mission",
                self._items,
            )
            return [self._ack(mavlink.MAV_MISSION_INVALID_SEQUENCE, self.mission_type)]
        self._nacked_sequence = False
        self._resent_last = False  # what follows answers this request, not a resend
        item = item_message(
            self._items[seq], seq, self.target_system, self.target_component, current=seq == 0
        )
        if seq not in self._sent:
            if self.step is UploadStep.SEND_COUNT:
                self._answered(now)  # MISSION_COUNT -> the first request
            # An item -> the next request is no round trip to sample: that request may be the
            # vessel's own resend, after its timeout, of one that was lost.
            self._answers_without_progress = 0
            self._sent.add(seq)
            self._last_seq = seq
        elif self._stalled():
            return self._cancel_messages()
        self._item_sends[seq] = self._item_sends.get(seq, 0) + 1
        if len(self._sent) < total:
            # The vessel drives the items: it re-requests on its own timeout, and an item it did
            # not ask for is a duplicate to it (MAVSDK's server even stores it). Just wait, as
            # long as the spec says: the vessel's own timer, not the round trip, sets the pace.
            self.step = UploadStep.SEND_ITEMS
            self._expect([], now, self.timeouts.timeout_s, alive=True, adaptive=False)
        else:
            # All items went out. If the last one was lost, resend it: a vessel still waiting for
            # it takes it; one that has sent its ACK ignores it. The vessel may be committing the
            # mission before it answers, and an ACK that comes after a resend must be checked by
            # a download: the spec's wait, not the round trip's.
            self.step = UploadStep.AWAIT_ACK
            self._expect([item], now, self.timeouts.item_timeout_s, alive=True, adaptive=False)
        return [item]

    def _on_ack(self, code: int, now: float) -> list[Message]:
        result = MissionResult.from_mav(code)
        sent, total = len(self._sent), len(self._items)
        if result is MissionResult.SUCCESS:
            if sent == total:
                if self._item_sends.get(total - 1) == 1:
                    self._answered(now)  # the last item -> the ACK
                resent = (
                    ", but only after the last one was resent unasked" if self._resent_last else ""
                )
                self._finish(result, f"vessel accepted {total} items{resent}", self._items)
            else:
                self._finish(
                    MissionResult.PROTOCOL_ERROR,
                    f"MISSION_ACK ACCEPTED after {sent} of {total} items went out",
                    self._items,
                )
        elif result is MissionResult.ERROR and self.step is UploadStep.AWAIT_ACK:
            # ArduPilot answers an item that comes after its upload ended (ours resent, or the
            # link's duplicate) with ERROR: the ACK of an upload it completed may have been lost
            # (ack_uncertain).
            self._finish(
                result,
                f"vessel answered {result.value} after all {total} items went out",
                self._items,
            )
        elif (
            result is MissionResult.INVALID_SEQUENCE
            and self.step is UploadStep.SEND_COUNT
            and self.after_open_upload
        ):
            pass  # no item of ours went out yet: it answers one of the earlier upload
        elif result is MissionResult.INVALID_SEQUENCE and self.step is not UploadStep.SEND_COUNT:
            # The vessel got an item it did not ask for (a duplicate) and is still in the transfer.
            self._nacked_sequence = True
            if self._stalled():
                return self._cancel_messages()
            self._retries = 0
        else:
            self._finish(
                result, f"vessel answered {result.value} after {sent} of {total} items", self._items
            )
        return []

    @property
    def ack_uncertain(self) -> bool:
        """True if every item went out but no ACK surely answers the upload: none came, or
        ACCEPTED came after the last item was resent unasked (a vessel that rebooted may answer
        the stray item), or ERROR came once every item went out (ArduPilot's answer to an item
        after its upload ended).
        Only downloading the mission can tell whether the vessel holds it."""
        if self.outcome is None or self.step is not UploadStep.AWAIT_ACK:
            return False
        result = self.outcome.result
        return result in (MissionResult.TIMEOUT, MissionResult.ERROR) or (
            self.outcome.ok and self._resent_last
        )

    def _resend_messages(self) -> list[Message]:
        self._resent_last = self.step is UploadStep.AWAIT_ACK
        return super()._resend_messages()

    def _stalled(self) -> bool:
        """Count an answer that does not move the transfer on; True (and over) past the limit."""
        self._answers_without_progress += 1
        if self._answers_without_progress <= MAX_ANSWERS_WITHOUT_PROGRESS:
            return False
        self._finish(
            MissionResult.TIMEOUT,
            f"vessel answered {MAX_ANSWERS_WITHOUT_PROGRESS} times without asking for a new item "
            f"({len(self._sent)} of {len(self._items)} items sent)",
            self._items,
        )
        return True

    def _timed_out(self) -> None:
        sent, total = len(self._sent), len(self._items)
        attempts = self.timeouts.retries + 1
        if self.step is UploadStep.SEND_COUNT:
            detail = f"no MISSION_REQUEST after {attempts} MISSION_COUNT"
        elif self.step is UploadStep.SEND_ITEMS:
            quiet_s = attempts * self.timeouts.timeout_s
            detail = (
                f"no request for {quiet_s:g} s after item {self._last_seq} "
                f"({sent} of {total} items sent)"
            )
        else:
            detail = f"no MISSION_ACK after all {total} items went out"
        if self._nacked_sequence:
            detail += "; its last answer was MAV_MISSION_INVALID_SEQUENCE"
        self._finish(MissionResult.TIMEOUT, detail, self._items)


class DownloadStep(Enum):
    """Where a download is: waiting for MISSION_COUNT, or requesting the items."""

    REQUEST_LIST = auto()
    REQUEST_ITEMS = auto()


@dataclass
class _Request:
    """An item asked for and not yet received: when it was last asked for, how often resent."""

    sent_at: float
    resends: int = 0


class DownloadTransfer(MissionTypeTransfer[DownloadStep]):
    """MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT / MISSION_ITEM_INT ... -> our ACK.

    Items are requested in order, with up to ``window`` requests waiting for their item at a
    time (1: one item at a time, as the spec draws it); each is asked for again on its own
    timeout, at most ``timeouts.retries`` times. A vehicle whose download answers every request on
    its own (ArduPilot's does) can take a window of them; one that keeps a download's place
    (PX4) needs 1. An item not asked for, or already received (a late duplicate), is ignored.
    The outcome's ``items`` are the vessel's items (those received, in order, on failure).
    """

    cancel_with_ack = True

    def __init__(
        self,
        *,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        target_system: int,
        target_component: int,
        timeouts: Timeouts = DEFAULT_TIMEOUTS,
        rtt: RoundTripEstimator | None = None,
        window: int = 1,
    ) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        super().__init__(
            DownloadStep.REQUEST_LIST, mission_type, target_system, target_component, timeouts, rtt
        )
        self.window = window
        self._count: int | None = None
        self._received: dict[int, MissionItem] = {}
        self._requests: dict[int, _Request] = {}
        self._next_seq = 0

    @property
    def progress(self) -> tuple[int, int]:
        return (len(self._received), self._count or 0)

    def _first_messages(self) -> list[Message]:
        return [
            mavlink.MAVLink_mission_request_list_message(
                self.target_system, self.target_component, self.mission_type
            )
        ]

    def handle(self, msg: Message, now: float) -> list[Message]:
        if self.outcome is not None or getattr(msg, "mission_type", None) != self.mission_type:
            return []
        kind = msg.get_type()
        if kind == "MISSION_COUNT":
            return self._on_count(msg.count, now)
        if kind == "MISSION_ITEM_INT" and self.step is DownloadStep.REQUEST_ITEMS:
            return self._on_item(msg, now)
        if kind == "MISSION_ACK" and msg.type != mavlink.MAV_MISSION_ACCEPTED:
            result = MissionResult.from_mav(msg.type)
            self._finish(
                result,
                f"vessel answered {result.value} after {len(self._received)} items",
                self._items_in_order(),
            )
        return []

    def poll(self, now: float) -> list[Message]:
        """Resend each request whose timeout has come, or give up on an item asked for too often."""
        if self.step is DownloadStep.REQUEST_LIST:
            return super().poll(now)
        if self.outcome is not None or now < self.deadline:
            return []
        out: list[Message] = []
        for seq, request in self._requests.items():
            if now < request.sent_at + self._request_wait_s(request):
                continue
            if request.resends >= self.timeouts.retries:
                self._timed_out()
                return []
            request.resends += 1
            request.sent_at = now
            out.append(self._request_message(seq))
        self._set_deadline()
        return out

    def _on_count(self, count: int, now: float) -> list[Message]:
        if self._count is None:
            self._answered(now)
            self._count = count
            if count == 0:
                return self._done()
            self.step = DownloadStep.REQUEST_ITEMS
            return self._fill_window(now)
        if count != self._count:
            self._finish(
                MissionResult.PROTOCOL_ERROR,
                f"vessel announced {count} items after announcing {self._count}",
                self._items_in_order(),
            )
            return self._cancel_messages()
        return []

    def _on_item(self, msg: mavlink.MAVLink_mission_item_int_message, now: float) -> list[Message]:
        request = self._requests.pop(msg.seq, None)
        if request is None:
            return []
        if self.rtt is not None and request.resends == 0:
            self.rtt.sample(now - request.sent_at)  # Karn's rule: asked for once
        self._received[msg.seq] = item_from_message(msg)
        self._retries = 0
        if len(self._received) == self._count:
            return self._done()
        return self._fill_window(now)

    def _fill_window(self, now: float) -> list[Message]:
        """Ask for the next items until ``window`` requests wait for theirs."""
        assert self._count is not None
        out: list[Message] = []
        while len(self._requests) < self.window and self._next_seq < self._count:
            self._requests[self._next_seq] = _Request(now)
            out.append(self._request_message(self._next_seq))
            self._next_seq += 1
        self._set_deadline()
        return out

    def _request_wait_s(self, request: _Request) -> float:
        ceiling_s = self.timeouts.item_timeout_s
        return ceiling_s if self.rtt is None else self.rtt.timeout_s(ceiling_s, request.resends)

    def _set_deadline(self) -> None:
        self.deadline = min(
            (r.sent_at + self._request_wait_s(r) for r in self._requests.values()),
            default=math.inf,
        )

    def _request_message(self, seq: int) -> Message:
        return mavlink.MAVLink_mission_request_int_message(
            self.target_system, self.target_component, seq, self.mission_type
        )

    def _items_in_order(self) -> list[MissionItem]:
        """The items received without a gap from item 0."""
        items: list[MissionItem] = []
        while len(items) in self._received:
            items.append(self._received[len(items)])
        return items

    def _done(self) -> list[Message]:
        items = self._items_in_order()
        self._finish(MissionResult.SUCCESS, f"vessel holds {len(items)} items", items)
        return [self._ack(mavlink.MAV_MISSION_ACCEPTED, self.mission_type)]

    def _timed_out(self) -> None:
        attempts = self.timeouts.retries + 1
        if self.step is DownloadStep.REQUEST_LIST:
            detail = f"no MISSION_COUNT after {attempts} MISSION_REQUEST_LIST"
        else:
            missing = min(seq for seq, r in self._requests.items() if r.resends >= attempts - 1)
            detail = (
                f"no item {missing} after {attempts} requests "
                f"({len(self._received)} of {self._count} received)"
            )
        self._finish(MissionResult.TIMEOUT, detail, self._items_in_order())


class ClearStep(Enum):
    """A clear has one step: MISSION_CLEAR_ALL sent, waiting for the ACK."""

    SEND_CLEAR = auto()


class ClearTransfer(MissionTypeTransfer[ClearStep]):
    """MISSION_CLEAR_ALL -> MISSION_ACK."""

    def __init__(
        self,
        *,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        target_system: int,
        target_component: int,
        timeouts: Timeouts = DEFAULT_TIMEOUTS,
        rtt: RoundTripEstimator | None = None,
    ) -> None:
        super().__init__(
            ClearStep.SEND_CLEAR, mission_type, target_system, target_component, timeouts, rtt
        )

    def _first_messages(self) -> list[Message]:
        return [
            mavlink.MAVLink_mission_clear_all_message(
                self.target_system, self.target_component, self.mission_type
            )
        ]

    def handle(self, msg: Message, now: float) -> list[Message]:
        if (
            self.outcome is None
            and msg.get_type() == "MISSION_ACK"
            and msg.mission_type == self.mission_type
        ):
            self._answered(now)
            result = MissionResult.from_mav(msg.type)
            self._finish(result, f"vessel answered {result.value} to MISSION_CLEAR_ALL")
        return []

    def _timed_out(self) -> None:
        attempts = self.timeouts.retries + 1
        self._finish(MissionResult.TIMEOUT, f"no MISSION_ACK after {attempts} MISSION_CLEAR_ALL")


class SetCurrentStep(Enum):
    """Setting the current item has one step: waiting for MISSION_CURRENT to name it."""

    SEND_SET_CURRENT = auto()


class SetCurrentTransfer(Transfer[MissionResult, SetCurrentStep]):
    """MISSION_SET_CURRENT -> MISSION_CURRENT naming ``seq`` (ArduPilot echoes the seq asked for:
    GCS_MAVLINK::handle_mission_set_current) or one of ``reported`` (the items its stream may
    name then: protocol.missions.reported_current); other MISSION_CURRENT are ignored."""

    results = MissionResult

    def __init__(
        self,
        seq: int,
        *,
        reported: Sequence[int] = (),
        target_system: int,
        target_component: int,
        timeouts: Timeouts = DEFAULT_TIMEOUTS,
    ) -> None:
        super().__init__(SetCurrentStep.SEND_SET_CURRENT, target_system, target_component, timeouts)
        self.seq = seq
        self.reported = (seq, *(named for named in reported if named != seq))
        if not 0 <= seq < MAX_ITEMS:
            self._finish(MissionResult.INVALID_INPUT, f"item {seq} is not in 0..{MAX_ITEMS - 1}")

    def _first_messages(self) -> list[Message]:
        return [
            mavlink.MAVLink_mission_set_current_message(
                self.target_system, self.target_component, self.seq
            )
        ]

    def handle(self, msg: Message, now: float) -> list[Message]:
        if (
            self.outcome is None
            and msg.get_type() == "MISSION_CURRENT"
            and msg.seq in self.reported
        ):
            self._finish(MissionResult.SUCCESS, f"current item is {msg.seq}")
        return []

    def _timed_out(self) -> None:
        attempts = self.timeouts.retries + 1
        self._finish(
            MissionResult.TIMEOUT,
            f"no MISSION_CURRENT naming item {items_named(self.reported)} after {attempts} "
            "MISSION_SET_CURRENT",
        )


def items_named(seqs: Sequence[int]) -> str:
    """``1``, ``1 or 3``: the items a MISSION_CURRENT may name, for a message."""
    return " or ".join(str(seq) for seq in seqs)
