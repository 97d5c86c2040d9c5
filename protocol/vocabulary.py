"""The words both sides use, defined once: the planner's methods, criteria and modes, ArduPilot
Rover's custom modes, the health of a vessel's heartbeat, and MAVLink 2 signing.

The planner (mission_planner) and the simulator (sim) never import each other, so what they must
agree on lives here: a Rover mode number the planner sends is the one the simulated boat knows, a
signing timestamp the planner stamps is counted from the epoch the boat counts from.

References
----------
ArduPilot Rover flight modes (``mode.h``: MANUAL 0, HOLD 4, LOITER 5, AUTO 10, GUIDED 15);
MAVLink message signing, https://mavlink.io/en/guide/message_signing.html (the timestamp counts
10 microsecond units since 2015-01-01T00:00:00Z).
"""

from __future__ import annotations

import hashlib
import hmac
import time
from enum import IntEnum, StrEnum
from typing import Any, Literal, get_args

__all__ = [
    "CRITERIA",
    "METHODS",
    "PLAN_MODES",
    "SIGNING_EPOCH_UNIX_S",
    "SIGNING_TIMESTAMP_UNITS_PER_S",
    "Criterion",
    "LinkState",
    "Method",
    "PlanMode",
    "RoverMode",
    "enable_signing",
    "signing_timestamp",
]

Method = Literal["global", "paper"]
"""How a static formation is found: ``global`` (multi-start, the default) or ``paper`` (the
paper's recursive method)."""
METHODS: tuple[Method, ...] = get_args(Method)

Criterion = Literal["D", "A", "E"]
"""What F maximises: ``D`` ln det FIM, ``A`` -trace CRLB, ``E`` the smallest eigenvalue of the FIM
(docs/math.md, "The criteria")."""
CRITERIA: tuple[Criterion, ...] = get_args(Criterion)

PlanMode = Literal["static", "horizon"]
"""A plan of slots to hold (``static``) or of paths over the next minutes (``horizon``)."""
PLAN_MODES: tuple[PlanMode, ...] = get_args(PlanMode)


class RoverMode(IntEnum):
    """ArduPilot Rover custom mode numbers (HEARTBEAT.custom_mode, MAV_CMD_DO_SET_MODE)."""

    MANUAL = 0
    HOLD = 4
    LOITER = 5
    AUTO = 10
    GUIDED = 15


class LinkState(StrEnum):
    """How recently a vessel's autopilot sent a HEARTBEAT: online, stale (late), lost (long
    silent), or never heard (unknown). The values are what `mission-planner status` shows."""

    ONLINE = "online"
    STALE = "stale"
    LOST = "lost"
    UNKNOWN = "unknown"


SIGNING_EPOCH_UNIX_S = 1_420_070_400
"""2015-01-01T00:00:00Z, where MAVLink 2 signing timestamps count from."""
SIGNING_TIMESTAMP_UNITS_PER_S = 100_000


def signing_timestamp(unix_s: float) -> int:
    """The MAVLink 2 signing timestamp of UNIX time ``unix_s`` (10 us units since the epoch;
    0 for a clock set before it)."""
    elapsed_s = max(unix_s, SIGNING_EPOCH_UNIX_S) - SIGNING_EPOCH_UNIX_S
    return int(elapsed_s * SIGNING_TIMESTAMP_UNITS_PER_S)


def _accept_any(_mav: Any, _msg_id: int) -> bool:
    return True


def enable_signing(
    mav: Any, key: bytes, *, link_id: int = 0, accept_unsigned: bool = False
) -> None:
    """Sign every frame the pymavlink MAVLink object ``mav`` sends from now on with ``key`` and
    ``link_id``; with ``accept_unsigned`` it still takes unsigned frames in (a wrong signature is
    refused either way).

    Two mends of pymavlink's signing, as the MAVLink 2 signing spec has it: an incoming frame's
    signature is checked before its timestamp is taken as its stream's newest (pymavlink took it
    first, so one forged frame with any key and a timestamp ahead made every later genuine frame
    of that stream an "old timestamp": a boat deaf to its planner, Hold all included), and each
    frame sent is stamped at least with the wall clock (pymavlink added 10 us a frame to the
    time of its start, so a long-running sender fell behind and a boat that rebooted refused its
    stream as more than a minute old)."""
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.allow_unsigned_callback = _accept_any if accept_unsigned else None
    mav.signing.timestamp = signing_timestamp(time.time())
    check_timestamp = mav.check_signature
    send = mav.send

    def check_signature(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        expected = hashlib.sha256(mav.signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
            return False  # not ours: it leaves the stream's timestamp alone
        return bool(check_timestamp(msgbuf, src_system, src_component))

    def send_stamped(msg: Any, force_mavlink1: bool = False) -> None:
        mav.signing.timestamp = max(mav.signing.timestamp, signing_timestamp(time.time()))
        send(msg, force_mavlink1=force_mavlink1)

    mav.check_signature = check_signature
    mav.send = send_stamped
