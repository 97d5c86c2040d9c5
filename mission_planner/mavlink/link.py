"""What the mission client needs from the world: a Link to one vessel and a Clock.

A Link carries decoded pymavlink messages: ``send`` packs and transmits one message (signed when
the link has a key), ``recv`` returns the next message from the vessel's system or None after
``timeout_s``. Every wait of the client is a ``recv``, so the Clock only tells the time; a test
passes a fake link whose ``recv`` advances a fake clock, and runs minutes of protocol timing in
milliseconds.
"""

from __future__ import annotations

import time
from typing import Any, Protocol

__all__ = ["Clock", "Link", "LinkClosedError", "Message", "MonotonicClock"]

Message = Any
"""A pymavlink message (pymavlink ships no type information)."""


class LinkClosedError(ConnectionError):
    """The link (or its transport) was closed."""


class Clock(Protocol):
    """Seconds on a clock that does not jump."""

    def now(self) -> float: ...


class MonotonicClock:
    """time.monotonic()."""

    now = staticmethod(time.monotonic)


class Link(Protocol):
    """Messages to and from one vessel's system, sent as ``source_system``/``source_component``."""

    source_system: int
    source_component: int

    def send(self, msg: Message) -> None: ...

    def recv(self, timeout_s: float) -> Message | None: ...
