"""Test fixtures: a fake clock and an in-memory Link to a scripted peer, in fake time.

Frames go through real MAVLink 2 packing and parsing both ways (headers, float32 params, CRCs),
so that what the peer sees is what a vehicle would see. ``recv`` advances the fake clock: to the
next frame due, or through the peer's timers, or to the end of the wait. A test therefore runs
minutes of protocol timing in milliseconds and never sleeps.
"""

from __future__ import annotations

import heapq
import itertools
import math
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink import MissionClient

GCS_SYSTEM = 255
GCS_COMPONENT = mavlink.MAV_COMP_ID_MISSIONPLANNER


class FakeClock:
    """A clock that moves only when told to."""

    def __init__(self, start_s: float = 0.0) -> None:
        self.t = start_s

    def now(self) -> float:
        return self.t


class Peer(Protocol):
    """The other end of a FakeLink.

    ``on_message`` and ``on_time`` return what the peer sends: pymavlink messages (sent as the
    peer's own ``system_id``/``component_id``), ``(message, system, component)`` to send as
    someone else, or raw ``bytes`` (garbage, partial frames).
    """

    system_id: int
    component_id: int

    def on_message(self, msg: mavlink.MAVLink_message, now: float) -> list: ...

    def on_time(self, now: float) -> list: ...

    def next_wakeup(self) -> float: ...


class FakeLink:
    """The client's end of an in-memory link to ``peer``; ``sent`` holds what the peer received."""

    source_system = GCS_SYSTEM
    source_component = GCS_COMPONENT

    def __init__(self, peer: Peer, clock: FakeClock | None = None, *, latency_s: float = 0.0):
        self.peer = peer
        self.clock = clock if clock is not None else FakeClock()
        self.latency_s = latency_s
        self.sent: list[mavlink.MAVLink_message] = []
        self._gcs_tx = mavlink.MAVLink(None, GCS_SYSTEM, GCS_COMPONENT)
        self._peer_rx = mavlink.MAVLink(None)
        self._gcs_rx = mavlink.MAVLink(None)
        self._gcs_rx.robust_parsing = True
        self._peer_tx: dict[tuple[int, int], mavlink.MAVLink] = {}
        self._inbox: list[tuple[float, int, bytes]] = []
        self._order = itertools.count()

    def send(self, msg: mavlink.MAVLink_message) -> None:
        frame = msg.pack(self._gcs_tx)
        self._gcs_tx.seq = (self._gcs_tx.seq + 1) % 256
        for decoded in self._peer_rx.parse_buffer(frame) or []:
            self.sent.append(decoded)
            self._post(self.peer.on_message(decoded, self.clock.now()))

    def recv(self, timeout_s: float) -> mavlink.MAVLink_message | None:
        horizon = self.clock.now() + max(timeout_s, 0.0)
        while True:
            due = self._inbox[0][0] if self._inbox else math.inf
            wake = self.peer.next_wakeup()
            if min(due, wake) > horizon:
                self.clock.t = max(self.clock.t, horizon)
                return None
            if wake < due:
                self.clock.t = max(self.clock.t, wake)
                self._post(self.peer.on_time(self.clock.t))
                continue
            self.clock.t = max(self.clock.t, due)
            _, _, frame = heapq.heappop(self._inbox)
            for msg in self._gcs_rx.parse_buffer(frame) or []:
                if msg.get_type() != "BAD_DATA":
                    return msg

    def sent_of(self, kind: str) -> list[mavlink.MAVLink_message]:
        """What the client sent of one message type, in order."""
        return [msg for msg in self.sent if msg.get_type() == kind]

    def _post(self, outgoing: list) -> None:
        for entry in outgoing:
            if isinstance(entry, bytes | bytearray):
                frame = bytes(entry)
            else:
                msg, system, component = (
                    entry
                    if isinstance(entry, tuple)
                    else (entry, self.peer.system_id, self.peer.component_id)
                )
                mav = self._peer_tx.setdefault(
                    (system, component), mavlink.MAVLink(None, system, component)
                )
                frame = msg.pack(mav)
                mav.seq = (mav.seq + 1) % 256
            heapq.heappush(
                self._inbox, (self.clock.now() + self.latency_s, next(self._order), frame)
            )


def client_for(peer: Peer, **kwargs: object) -> tuple[MissionClient, FakeLink]:
    """A client of system ``peer.system_id`` over a FakeLink to ``peer``, in fake time."""
    link = FakeLink(peer)
    return MissionClient(link, peer.system_id, clock=link.clock, **kwargs), link
