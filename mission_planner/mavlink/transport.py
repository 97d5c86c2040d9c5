"""Transports: one MAVLink connection shared by the vessels on it, one Link per vessel.

A transport reads frames in one thread, drops what does not decode (counted in ``bad_frames``),
and hands each message to the links of its source system: several vessels on one connection are
kept apart by ``msg.get_srcSystem()``, never by pymavlink's ``target_system`` (which it locks onto
the first heartbeat it hears). It sends a GCS HEARTBEAT every ``heartbeat_period_s`` as a ground
station should, as system ``source_system`` (255), component ``source_component``
(190, MAV_COMP_ID_MISSIONPLANNER).

- ConnectionTransport: any pymavlink connection string (``udpin:HOST:PORT``,
  ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``, a serial device ``/dev/ttyUSB0``
  with ``baud``), through ``mavutil.mavlink_connection``.
- ZenohTransport: MAVLink over zenoh as BlueOS's mavlink-server does it: raw frames towards the
  vessel are put on ``{prefix}/mavlink_raw/in``, frames from it arrive on
  ``{prefix}/mavlink_raw/out`` (protocol.keys.mavlink_raw_in / _out). A sample's payload is the
  bytes of one or more whole MAVLink frames. The prefix is per vessel; by default
  protocol.keys.vessel_prefix(namespace, vessel_id), e.g. ``auvloc/vessels/asv1``.

``open_transport(connection)`` takes ``zenoh:PREFIX[@ENDPOINT]`` (a zenoh peer that connects to
ENDPOINT, by default protocol.zenoh_config.DEFAULT_ENDPOINT ``tcp/127.0.0.1:7447``, multicast
scouting off), or else a pymavlink connection string.

A transport's links queue at most LINK_QUEUE_SIZE messages; when full, the oldest go.

Trust, per source system (``frame_counts``): with a signing key, a frame whose signature fails
(another key, a replayed timestamp) is dropped and counted, and for a system given to
``require_signed`` so is every unsigned frame: neither ever reaches a link. A ``udpout`` (and
``tcp``) connection takes datagrams only from the address it sends to; others are dropped and
counted in ``foreign_datagrams``.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import math
import queue
import socket
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import zenoh
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink.link import LinkClosedError, Message
from mission_planner.mavlink.signing import Signing, apply_signing
from protocol import keys
from protocol.connections import check_connection, refuse_shared_udp_port
from protocol.zenoh_config import (
    DEFAULT_ENDPOINT,
    reached_nobody,
    session_endpoints,
    zenoh_config,
    zenoh_reason,
)

__all__ = [
    "DEFAULT_SOURCE_COMPONENT",
    "DEFAULT_SOURCE_SYSTEM",
    "GCS_HEARTBEAT_PERIOD_S",
    "LINK_QUEUE_SIZE",
    "ConnectionTransport",
    "FrameCounts",
    "Transport",
    "TransportLink",
    "ZenohTransport",
    "open_transport",
]

log = logging.getLogger("auvloc.mavlink")

DEFAULT_SOURCE_SYSTEM = 255
DEFAULT_SOURCE_COMPONENT = mavlink.MAV_COMP_ID_MISSIONPLANNER
GCS_HEARTBEAT_PERIOD_S = 1.0
LINK_QUEUE_SIZE = 1000
_CHECKSUM_LEN = 2
_READ_CHUNK = 4096  # bytes, at most, of one read from a stream connection
_UDP_MAX = 65535
_READ_WAIT_S = 0.05  # longest blocking read, so that close() is noticed promptly
_LINKS_QUIET_AFTER_S = 2 * _READ_WAIT_S  # no link has taken a turn for this long: none waits


@dataclass
class FrameCounts:
    """What one source system sent us, by how far it could be trusted."""

    accepted: int = 0
    signed: int = 0  # accepted with a good signature
    bad_signature: int = 0  # dropped: signed, but not with our key (or replayed)
    unsigned_dropped: int = 0  # dropped: unsigned from a system that must sign
    signed_unchecked: int = 0  # accepted signed frames we have no key to check

    @property
    def rejected(self) -> int:
        """Frames dropped for their signature."""
        return self.bad_signature + self.unsigned_dropped


def _is_one_frame(data: bytes) -> bool:
    """True if ``data`` is, by its header, exactly one MAVLink 2 frame (signed or not)."""
    return (
        len(data) > 2
        and data[0] == mavlink.PROTOCOL_MARKER_V2
        and data[2] in (0, mavlink.MAVLINK_IFLAG_SIGNED)
        and len(data)
        == mavlink.HEADER_LEN_V2
        + data[1]
        + _CHECKSUM_LEN
        + (mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if data[2] else 0)
    )


def _parse(mav: mavlink.MAVLink, data: bytes) -> list[Message]:
    """The messages in ``data`` (whole frames, and the rest of any frame begun earlier).

    A datagram that is one whole frame (the usual case on UDP and zenoh) goes straight to
    pymavlink's decode, which checks its length, CRC and signature, without a pass through the
    stream parser; anything else goes through the stream parser. Either way what does not
    decode comes back as BAD_DATA (pymavlink's receive counters, which nothing here reads, count
    only what went through the stream parser).
    """
    if not data:
        return []
    if not mav.buf_len() and _is_one_frame(data):
        try:
            return [mav.decode(bytearray(data))]
        except mavlink.MAVError as exc:
            return [mavlink.MAVLink_bad_data(data, exc.message)]
    msg = mav.parse_char(data)
    if msg is None:
        return []
    messages = [msg]
    while mav.buf_len() and (msg := mav.parse_char(b"")) is not None:
        messages.append(msg)
    return messages


class TransportLink:
    """A Link to one system id on a shared transport (mavlink/link.py, Link).

    It speaks to the transport only through the transport's public side: ``send``, ``closed``,
    ``take_turn`` (read for the links, or wait for whoever reads) and ``detach``; the transport
    hands it messages through ``deliver``.
    """

    def __init__(self, transport: Transport, system_id: int) -> None:
        self.system_id = system_id
        self.source_system = transport.source_system
        self.source_component = transport.source_component
        self._transport = transport
        # Appended by the reading thread, popped only by this link's user; full: oldest go.
        self._queue: deque[Message] = deque(maxlen=LINK_QUEUE_SIZE)
        self.deliver: Callable[[Message], None] = self._queue.append
        """Queue one message from the vessel (called by the transport's reading thread)."""

    def send(self, msg: Message) -> None:
        self._transport.send(msg)

    def recv(self, timeout_s: float) -> Message | None:
        transport, queue = self._transport, self._queue
        end = time.monotonic() + timeout_s
        while not transport.closed:
            if queue:
                return queue.popleft()
            now = time.monotonic()
            if now >= end:
                return None
            transport.take_turn(min(end - now, _READ_WAIT_S))
        raise LinkClosedError("transport closed")

    def close(self) -> None:
        """Stop receiving; the transport stays open for its other links."""
        self._transport.detach(self)


class Transport(ABC):
    """The shared part: reading, routing by source system, GCS heartbeat, closing.

    One thread at a time reads the connection and hands what it read to every link's queue: a
    link waiting in ``recv`` reads itself if nobody else is (so that a transfer's answers reach
    it without a hop between threads), else it waits for the reader's next round. The background
    thread reads only while no link waits or has just waited, so that telemetry keeps flowing
    between transfers.

    Subclasses provide :meth:`_read`, :meth:`_write` and :meth:`_close_io`, and call
    ``_start()`` once they can read.
    """

    def __init__(
        self,
        *,
        source_system: int = DEFAULT_SOURCE_SYSTEM,
        source_component: int = DEFAULT_SOURCE_COMPONENT,
        heartbeat_period_s: float | None = GCS_HEARTBEAT_PERIOD_S,
    ) -> None:
        self.source_system = source_system
        self.source_component = source_component
        self.heartbeat_period_s = heartbeat_period_s
        self.name = "mavlink"  # what it connects to, for logs
        self.bad_frames = 0
        self.foreign_datagrams = 0
        self.read_faults = 0
        self._checks_signatures = False
        self._require_all_signed = False
        self._require_signed: set[int] = set()
        self._counts: dict[int, FrameCounts] = {}
        # Tuples replaced whole under the lock, so that the reader iterates them without it.
        self._links: dict[int, tuple[TransportLink, ...]] = {}
        self._links_lock = threading.Lock()
        self._send_lock = threading.Lock()
        # Held by the one thread that reads the connection. Threads that find it taken wait on
        # _round_ended, notified only when someone waits, so that a lone reader pays two C calls.
        self._read_turn = threading.Lock()
        self._round_ended = threading.Condition(threading.Lock())
        self._turn_waiters = 0
        # When a link last took or waited for a turn: a plain store, so that links pay no lock
        # for it (a race only lets the background thread read a round, a hop, never a loss).
        self._link_read_at = -math.inf
        self._stop = threading.Event()
        self._closed = False  # _stop as a plain attribute, for the per-message checks
        self._reader = threading.Thread(target=self._read_loop, name="mavlink-reader", daemon=True)

    @property
    def closed(self) -> bool:
        """True once :meth:`close` was called."""
        return self._closed

    @property
    def reader(self) -> threading.Thread:
        """The background reading thread (to watch its health)."""
        return self._reader

    def link(self, system_id: int) -> TransportLink:
        """A new Link that receives the messages of system ``system_id``."""
        link = TransportLink(self, system_id)
        with self._links_lock:
            self._links[system_id] = (*self._links.get(system_id, ()), link)
        return link

    def require_signed(self, system_id: int) -> None:
        """From now on drop (and count) every unsigned frame of ``system_id``."""
        if not self._checks_signatures:
            raise ValueError(f"system {system_id}: require_signed needs a signing key")
        self._require_signed.add(system_id)

    def frame_counts(self, system_id: int) -> FrameCounts:
        """The counts of ``system_id``'s frames so far (a copy)."""
        return replace(self._counts.get(system_id) or FrameCounts())

    def heard_systems(self) -> list[int]:
        """The systems any frame came from so far, trusted or not, in order."""
        return sorted(self._counts)

    def unreached(self) -> str | None:
        """Why this transport can hear no vessel at all, if it can tell (None: it cannot)."""
        return None

    def signing_problem(self, system_id: int) -> str | None:
        """Why ``system_id`` may not be hearing us or we it, by its frames' signatures."""
        counts = self._counts.get(system_id)
        if counts is None:
            return None
        if counts.bad_signature and not counts.signed:
            return (
                f"system {system_id} signs with another key: {counts.bad_signature} of its "
                "frames failed our signature check"
            )
        if counts.unsigned_dropped and not counts.accepted:
            return (
                f"system {system_id} does not sign its frames: {counts.unsigned_dropped} "
                "unsigned frames dropped"
            )
        if counts.signed_unchecked and not self._checks_signatures:
            return (
                f"system {system_id} signs its frames and we have no key: a signing vessel "
                "ignores unsigned commands: give the signing key"
            )
        return None

    def send(self, msg: Message) -> None:
        """Pack (and sign) ``msg`` as this ground station and send it."""
        if self._closed:
            raise LinkClosedError("transport closed")
        with self._send_lock:
            self._write(msg)

    def close(self) -> None:
        """Stop the reader and release the connection. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._reader.is_alive() and self._reader is not threading.current_thread():
            self._reader.join()
        self._close_io()

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _start(self) -> None:
        self._reader.start()

    def _apply_signing(self, mav: mavlink.MAVLink, signing: Signing | None) -> None:
        """Sign what ``mav`` sends; let every incoming frame through pymavlink, to be judged by
        its source system in ``_trusted``."""
        if signing is None:
            return
        self._checks_signatures = True
        self._require_all_signed = not signing.accept_unsigned
        apply_signing(mav, replace(signing, accept_unsigned=True))

    def _trusted(self, msg: Message) -> bool:
        """Count ``msg`` for its source system; False if it must be dropped for its signature."""
        system_id = msg.get_srcSystem()
        counts = self._counts.get(system_id)
        if counts is None:
            counts = self._counts[system_id] = FrameCounts()
        buffer = msg.get_msgbuf()
        carries_signature = (
            buffer[0] == mavlink.PROTOCOL_MARKER_V2 and buffer[2] & mavlink.MAVLINK_IFLAG_SIGNED
        )
        if msg.get_signed():
            counts.signed += 1
        elif carries_signature and self._checks_signatures:
            counts.bad_signature += 1
            return False
        elif carries_signature:
            counts.signed_unchecked += 1
        elif self._require_all_signed or system_id in self._require_signed:
            counts.unsigned_dropped += 1
            return False
        counts.accepted += 1
        return True

    def take_turn(self, wait_s: float) -> None:
        """For a link waiting in ``recv``: read for up to ``wait_s`` and hand out what came, or,
        while another thread reads, wait for its round to end. The background reader leaves the
        reading to links while they take turns."""
        self._link_read_at = time.monotonic()
        self._read_or_wait(wait_s)

    def detach(self, link: TransportLink) -> None:
        """Hand ``link`` nothing more (its close)."""
        with self._links_lock:
            links = self._links.get(link.system_id, ())
            self._links[link.system_id] = tuple(other for other in links if other is not link)

    def _heartbeat(self) -> mavlink.MAVLink_heartbeat_message:
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
        )

    def _read_loop(self) -> None:
        next_heartbeat = 0.0
        while not self._stop.is_set():
            if self.heartbeat_period_s is not None and time.monotonic() >= next_heartbeat:
                next_heartbeat = time.monotonic() + self.heartbeat_period_s
                # The link may come back (udpin before the vessel speaks, serial unplugged).
                with contextlib.suppress(OSError):
                    self.send(self._heartbeat())
            # Leave the reading to links that wait, or have just waited (a transfer between two
            # of its recv calls), so that their answers need no hop between threads. A waiting
            # link takes a turn at least every _READ_WAIT_S.
            if time.monotonic() - self._link_read_at < _LINKS_QUIET_AFTER_S:
                self._stop.wait(_READ_WAIT_S)
                continue
            try:
                self._read_or_wait(_READ_WAIT_S)
            except OSError:
                self._stop.wait(_READ_WAIT_S)
            except Exception:  # a frame pymavlink cannot take: counted, and reading goes on
                self.read_faults += 1
                if self.read_faults == 1 or self.read_faults % 1000 == 0:
                    log.exception("mavlink reader: fault %d; carrying on", self.read_faults)
                self._stop.wait(_READ_WAIT_S)

    def _read_or_wait(self, wait_s: float) -> None:
        """Read for up to ``wait_s`` and dispatch, or, while another thread reads, wait for its
        round to end."""
        if not self._read_turn.acquire(blocking=False):
            with self._round_ended:
                self._turn_waiters += 1
                try:
                    if self._read_turn.locked():
                        self._round_ended.wait(wait_s)
                finally:
                    self._turn_waiters -= 1
            return
        try:
            links = self._links
            for msg in self._read(wait_s):
                if msg.get_type() == "BAD_DATA":
                    self.bad_frames += 1
                    continue
                if not self._trusted(msg):
                    continue
                for link in links.get(msg.get_srcSystem(), ()):
                    link.deliver(msg)
        finally:
            self._read_turn.release()
            if self._turn_waiters:
                with self._round_ended:
                    self._round_ended.notify_all()

    @abstractmethod
    def _read(self, timeout_s: float) -> list[Message]:
        """The messages read within ``timeout_s`` (BAD_DATA for frames that do not decode)."""

    @abstractmethod
    def _write(self, msg: Message) -> None:
        """Pack (and sign) ``msg`` and put it on the connection."""

    @abstractmethod
    def _close_io(self) -> None:
        """Release the connection."""


class ConnectionTransport(Transport):
    """MAVLink over a pymavlink connection string (UDP, TCP, serial)."""

    def __init__(
        self,
        connection: str,
        *,
        signing: Signing | None = None,
        baud: int = 115200,
        source_system: int = DEFAULT_SOURCE_SYSTEM,
        source_component: int = DEFAULT_SOURCE_COMPONENT,
        heartbeat_period_s: float | None = GCS_HEARTBEAT_PERIOD_S,
    ) -> None:
        super().__init__(
            source_system=source_system,
            source_component=source_component,
            heartbeat_period_s=heartbeat_period_s,
        )
        self.connection = self.name = check_connection(connection)
        refuse_shared_udp_port(connection)
        device, comma, baud_text = connection.partition(",")
        # pymavlink prints each retry of a TCP connect on stdout, which is the commands' output
        # (`--json`): its reason comes back in the error raised all the same
        with contextlib.redirect_stdout(io.StringIO()):
            self._conn = mavutil.mavlink_connection(
                device,
                baud=int(baud_text) if comma else baud,
                source_system=source_system,
                source_component=source_component,
                dialect="ardupilotmega",
            )
        self._apply_signing(self._conn.mav, signing)
        # udpout: the one address we send to is the one we hear from (pymavlink takes anyone's).
        self._peer: tuple[str, int] | None = None
        if isinstance(self._conn, mavutil.mavudp) and not self._conn.udp_server:
            host, port = self._conn.destination_addr
            self._peer = (socket.gethostbyname(host), port)
        self._start()

    def _read(self, timeout_s: float) -> list[Message]:
        # The connection's bytes, parsed here: mavutil's recv_msg/recv_match would add per-message
        # bookkeeping we do not use (and recv_match hides BAD_DATA, which bad_frames counts).
        # What has come already needs no select: a vessel on loopback often answers while our
        # frame is still being sent. A UDP read takes one datagram whatever the size; a stream
        # (TCP, serial) read takes what is there up to _READ_CHUNK, not a frame in two reads.
        conn = self._conn
        receive = conn.recv if self._peer is None else self._recv_from_peer
        data = receive(_READ_CHUNK)
        if not data and conn.select(timeout_s):
            data = receive(_READ_CHUNK)
        return _parse(conn.mav, data)

    def _recv_from_peer(self, _size: int) -> bytes:
        try:
            data, address = self._conn.port.recvfrom(_UDP_MAX)
        except (BlockingIOError, ConnectionRefusedError):
            return b""
        if address != self._peer:
            self.foreign_datagrams += 1
            return b""
        return data

    def _write(self, msg: Message) -> None:
        self._conn.mav.send(msg)

    def _close_io(self) -> None:
        self._conn.close()


class _Publication:
    """The file-like end of a MAVLink object: each packed frame is one zenoh put."""

    def __init__(self, publisher: zenoh.Publisher) -> None:
        self._publisher = publisher

    def write(self, frame: bytes) -> None:
        self._publisher.put(bytes(frame))


class ZenohTransport(Transport):
    """MAVLink over zenoh under one vessel prefix (BlueOS mavlink-server convention).

    ``session`` is the caller's and stays open after close(), unless ``owns_session``.
    """

    def __init__(
        self,
        session: zenoh.Session,
        prefix: str,
        *,
        signing: Signing | None = None,
        owns_session: bool = False,
        source_system: int = DEFAULT_SOURCE_SYSTEM,
        source_component: int = DEFAULT_SOURCE_COMPONENT,
        heartbeat_period_s: float | None = GCS_HEARTBEAT_PERIOD_S,
    ) -> None:
        super().__init__(
            source_system=source_system,
            source_component=source_component,
            heartbeat_period_s=heartbeat_period_s,
        )
        self.prefix = prefix
        self.name = f"zenoh:{prefix}"
        self._session = session
        self._owns_session = owns_session
        self._inbox: queue.Queue[bytes] = queue.Queue()
        self._publisher = session.declare_publisher(keys.mavlink_raw_in(prefix), express=True)
        self._mav = mavlink.MAVLink(
            _Publication(self._publisher), srcSystem=source_system, srcComponent=source_component
        )
        self._mav.robust_parsing = True
        self._apply_signing(self._mav, signing)
        # The callback runs on a zenoh thread: it only queues the bytes (never block zenoh).
        self._subscriber = session.declare_subscriber(
            keys.mavlink_raw_out(prefix),
            lambda sample: self._inbox.put_nowait(sample.payload.to_bytes()),
        )
        self._start()

    def unreached(self) -> str | None:
        """The session has no router or peer to hear frames from."""
        return (
            "the zenoh session reached no router or peer" if reached_nobody(self._session) else None
        )

    def _read(self, timeout_s: float) -> list[Message]:
        try:
            payload = self._inbox.get(timeout=timeout_s)
        except queue.Empty:
            return []
        return _parse(self._mav, payload)

    def _write(self, msg: Message) -> None:
        self._mav.send(msg)

    def _close_io(self) -> None:
        self._subscriber.undeclare()
        self._publisher.undeclare()
        if self._owns_session:
            self._session.close()


def open_transport(
    connection: str,
    *,
    signing: Signing | None = None,
    zenoh_config_file: str | Path | None = None,
) -> Transport:
    """A transport for ``connection``: ``zenoh:PREFIX[@ENDPOINT]`` or a pymavlink string.

    A zenoh connection's session is a peer (or what ``zenoh_config_file`` says) that connects to
    ENDPOINT, else to the file's endpoints, else to DEFAULT_ENDPOINT.
    """
    if connection.startswith("zenoh:"):
        prefix, _, endpoint = connection.removeprefix("zenoh:").partition("@")
        if not prefix:
            raise ValueError(f"{connection!r}: no key prefix after 'zenoh:'")
        conf = zenoh_config(connect=[endpoint] if endpoint else [], config_file=zenoh_config_file)
        if not session_endpoints(conf)[2]:
            conf.insert_json5("connect/endpoints", json.dumps([DEFAULT_ENDPOINT]))
        try:
            session = zenoh.open(conf)
        except zenoh.ZError as exc:
            raise OSError(f"cannot open a zenoh session: {zenoh_reason(exc)}") from None
        try:
            return ZenohTransport(session, prefix, signing=signing, owns_session=True)
        except Exception:
            session.close()
            raise
    return ConnectionTransport(connection, signing=signing)
