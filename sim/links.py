"""MAVLink transports of a simulated vessel: a pymavlink connection, and MAVLink over zenoh.

Thin adapters: bytes in and out, framing and signing by pymavlink. A link parses what has arrived
(:meth:`receive`, never blocking), sends messages (:meth:`send`) and hands its buffered output over
(:meth:`flush`). What the messages mean is the autopilot's business (sim.autopilot).

MAVLink over zenoh follows the BlueOS mavlink-server convention: raw MAVLink frames towards the
vessel on ``{prefix}/mavlink_raw/in`` and from it on ``{prefix}/mavlink_raw/out``; one zenoh
sample carries the bytes of one or more whole frames. A link sends what one simulator tick
produced as one sample.

With a signing key, a link signs every frame it sends (MAVLink 2 signing) and drops every frame
that is not signed with that key.

References
----------
docs/design.md, "zenoh keys" and "Known pitfalls"; mavlink.io, "Message Signing".
"""

from __future__ import annotations

import itertools
import queue
import socket
from collections.abc import Callable
from typing import Any, Protocol

import zenoh
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol import keys
from protocol.connections import refuse_shared_udp_port
from protocol.vocabulary import enable_signing

__all__ = ["MavlinkLink", "PymavlinkLink", "ZenohMavlinkLink", "subscribed"]

_link_ids = itertools.count(1)


def subscribed(status: Any) -> bool:
    """Whether a zenoh publisher's matching status says that someone subscribes (zenoh-python's
    stub calls matching_status a bool; it is a MatchingStatus)."""
    return bool(status.matching)


def _sign(mav: Any, key: bytes) -> None:
    """Sign what ``mav`` sends, each link with its own link id; take only frames signed with
    ``key``."""
    enable_signing(mav, key, link_id=next(_link_ids) % 256, accept_unsigned=False)


class MavlinkLink(Protocol):
    """What the simulator needs of a transport."""

    name: str

    @property
    def heard(self) -> bool:
        """Whether what is sent can reach anyone now (a ground station, a subscriber)."""

    def fileno(self) -> int | None:
        """A descriptor that becomes readable when input arrives, or None."""

    def receive(self) -> list[Any]:
        """The messages that have arrived, without blocking (frames that fail checks dropped)."""

    def send(self, msg: Any) -> None:
        """Send (or buffer) one message."""

    def flush(self) -> None:
        """Hand buffered output to the transport."""

    def close(self) -> None:
        """Release the transport."""


class PymavlinkLink:
    """A pymavlink connection string (``udpin:127.0.0.1:14561``, ``tcpin:...``, a serial port)."""

    def __init__(
        self, connection: str, sysid: int, compid: int, *, signing_key: bytes | None = None
    ) -> None:
        self.name = connection
        refuse_shared_udp_port(connection)
        self.connection = mavutil.mavlink_connection(
            connection, source_system=sysid, source_component=compid
        )
        if signing_key is not None:
            _sign(self.connection.mav, signing_key)
        self.rejected = 0

    def fileno(self) -> int | None:
        """The socket's descriptor."""
        fd = getattr(self.connection, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    @property
    def heard(self) -> bool:
        """False on udpin until a ground station has sent to it (it knows nobody to send to)."""
        connection = self.connection
        return not (
            isinstance(connection, mavutil.mavudp)
            and connection.udp_server
            and not connection.clients
        )

    def receive(self) -> list[Any]:
        """Every message that has arrived (bad CRC, bad or missing signature: counted, dropped).

        On ``tcpin`` the descriptor changes: the listening socket's until a ground station
        connects, then the connection's (pymavlink accepts it in its first read), and the
        listening socket's again once that ground station hangs up, so that the next can
        connect (pymavlink reads a closed connection as no data, for ever).
        """
        messages = []
        while (msg := self.connection.recv_msg()) is not None:
            if msg.get_type() == "BAD_DATA":
                self.rejected += 1
            else:
                messages.append(msg)
        if isinstance(self.connection, mavutil.mavtcpin) and _hung_up(self.connection.port):
            self.connection.port.close()
            self.connection.port = None
            self.connection.fd = self.connection.listen.fileno()
        return messages

    def send(self, msg: Any) -> None:
        """Send one message now (nothing while no ground station has been heard on udpin)."""
        if self.heard:
            self.connection.mav.send(msg)

    def flush(self) -> None:
        """Nothing to flush: every message went out as it was sent."""

    def close(self) -> None:
        """Close the connection."""
        self.connection.close()


def _hung_up(port: socket.socket | None) -> bool:
    """Whether the peer of a connected TCP socket has closed it (what is left read already)."""
    if port is None:
        return False
    try:
        return port.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b""
    except BlockingIOError:
        return False
    except OSError:  # reset by the peer
        return True


class _Buffer:
    """The file pymavlink writes frames to: collects them for one zenoh sample."""

    def __init__(self) -> None:
        self.data = bytearray()

    def write(self, frame: bytes) -> None:
        self.data += frame


class ZenohMavlinkLink:
    """MAVLink over zenoh under a vessel's key prefix (BlueOS mavlink-server convention).

    The subscriber's callback only queues the payload and calls ``wakeup`` (it must not block);
    frames are parsed by :meth:`receive` on the caller's thread.
    """

    def __init__(
        self,
        session: zenoh.Session,
        prefix: str,
        sysid: int,
        compid: int,
        *,
        signing_key: bytes | None = None,
        wakeup: Callable[[], None] = lambda: None,
    ) -> None:
        self.name = f"zenoh:{prefix}"
        self._buffer = _Buffer()
        self.mav = mavlink.MAVLink(self._buffer, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        if signing_key is not None:
            _sign(self.mav, signing_key)
        self._inbox: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self._wakeup = wakeup
        self._publisher = session.declare_publisher(
            keys.mavlink_raw_out(prefix), congestion_control=zenoh.CongestionControl.DROP
        )
        self._heard = False
        self._matching = self._publisher.declare_matching_listener(self._on_matching)
        self._on_matching(self._publisher.matching_status)
        self._subscriber = session.declare_subscriber(keys.mavlink_raw_in(prefix), self._on_sample)
        self.rejected = 0

    def _on_matching(self, status: Any) -> None:
        self._heard = subscribed(status)

    @property
    def heard(self) -> bool:
        """True while someone subscribes to the vessel's output."""
        return self._heard

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._inbox.put(sample.payload.to_bytes())
        self._wakeup()

    def fileno(self) -> int | None:
        """None: input is signalled through ``wakeup``."""
        return None

    def receive(self) -> list[Any]:
        """Every whole frame that has arrived (frames that fail checks counted and dropped)."""
        messages: list[Any] = []
        while True:
            try:
                payload = self._inbox.get_nowait()
            except queue.Empty:
                return messages
            for msg in self.mav.parse_buffer(payload) or ():
                if msg.get_type() == "BAD_DATA":
                    self.rejected += 1
                else:
                    messages.append(msg)

    def send(self, msg: Any) -> None:
        """Frame ``msg`` into the sample being built (nothing while nobody subscribes to the
        vessel's output: framing is most of a fleet's MAVLink cost)."""
        if self._heard:
            self.mav.send(msg)

    def flush(self) -> None:
        """Publish the frames sent since the last flush as one sample."""
        if self._buffer.data:
            self._publisher.put(bytes(self._buffer.data))
            self._buffer.data.clear()

    def close(self) -> None:
        """Undeclare the subscriber, the publisher and its matching listener."""
        self._subscriber.undeclare()
        self._matching.undeclare()
        self._publisher.undeclare()
