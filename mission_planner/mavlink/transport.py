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
"""

from __future__ import annotations

import contextlib
import math
import queue
import threading
import time
from collections import deque

import zenoh
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink.link import LinkClosedError
from mission_planner.mavlink.signing import Signing, apply_signing
from protocol import keys
from protocol.zenoh_config import DEFAULT_ENDPOINT, zenoh_config

__all__ = [
    "DEFAULT_SOURCE_COMPONENT",
    "DEFAULT_SOURCE_SYSTEM",
    "GCS_HEARTBEAT_PERIOD_S",
    "LINK_QUEUE_SIZE",
    "ConnectionTransport",
    "Transport",
    "TransportLink",
    "ZenohTransport",
    "open_transport",
]

DEFAULT_SOURCE_SYSTEM = 255
DEFAULT_SOURCE_COMPONENT = mavlink.MAV_COMP_ID_MISSIONPLANNER
GCS_HEARTBEAT_PERIOD_S = 1.0
LINK_QUEUE_SIZE = 1000
_CHECKSUM_LEN = 2
_READ_CHUNK = 4096  # bytes, at most, of one read from a stream connection
_READ_WAIT_S = 0.05  # longest blocking read, so that close() is noticed promptly
_LINKS_QUIET_AFTER_S = 2 * _READ_WAIT_S  # no link has taken a turn for this long: none waits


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


def _parse(mav: mavlink.MAVLink, data: bytes) -> list[mavlink.MAVLink_message]:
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
    """A Link to one system id on a shared transport (mavlink/link.py, Link)."""

    def __init__(self, transport: Transport, system_id: int) -> None:
        self.system_id = system_id
        self.source_system = transport.source_system
        self.source_component = transport.source_component
        self._transport = transport
        # Appended by the reading thread, popped only by this link's user; full: oldest go.
        self._queue: deque[mavlink.MAVLink_message] = deque(maxlen=LINK_QUEUE_SIZE)

    def send(self, msg: mavlink.MAVLink_message) -> None:
        self._transport.send(msg)

    def recv(self, timeout_s: float) -> mavlink.MAVLink_message | None:
        transport, queue = self._transport, self._queue
        end = time.monotonic() + timeout_s
        while not transport._closed:
            if queue:
                return queue.popleft()
            now = time.monotonic()
            if now >= end:
                return None
            transport._link_read_at = now
            transport._read_or_wait(min(end - now, _READ_WAIT_S))
        raise LinkClosedError("transport closed")

    def close(self) -> None:
        """Stop receiving; the transport stays open for its other links."""
        self._transport._forget(self)


class Transport:
    """The shared part: reading, routing by source system, GCS heartbeat, closing.

    One thread at a time reads the connection and hands what it read to every link's queue: a
    link waiting in ``recv`` reads itself if nobody else is (so that a transfer's answers reach
    it without a hop between threads), else it waits for the reader's next round. The background
    thread reads only while no link waits or has just waited, so that telemetry keeps flowing
    between transfers.

    Subclasses provide ``_read(timeout_s) -> list of messages``, ``_write(msg)`` and ``_close_io()``,
    and call ``_start()`` once they can read.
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
        self.bad_frames = 0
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
        return self._closed

    def link(self, system_id: int) -> TransportLink:
        """A new Link that receives the messages of system ``system_id``."""
        link = TransportLink(self, system_id)
        with self._links_lock:
            self._links[system_id] = (*self._links.get(system_id, ()), link)
        return link

    def send(self, msg: mavlink.MAVLink_message) -> None:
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

    def _forget(self, link: TransportLink) -> None:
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
                for link in links.get(msg.get_srcSystem(), ()):
                    link._queue.append(msg)
        finally:
            self._read_turn.release()
            if self._turn_waiters:
                with self._round_ended:
                    self._round_ended.notify_all()

    def _read(self, timeout_s: float) -> list[mavlink.MAVLink_message]:
        raise NotImplementedError

    def _write(self, msg: mavlink.MAVLink_message) -> None:
        raise NotImplementedError

    def _close_io(self) -> None:
        raise NotImplementedError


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
        self.connection = connection
        self._conn = mavutil.mavlink_connection(
            connection,
            baud=baud,
            source_system=source_system,
            source_component=source_component,
            dialect="ardupilotmega",
        )
        if signing is not None:
            apply_signing(self._conn.mav, signing)
        self._start()

    def _read(self, timeout_s: float) -> list[mavlink.MAVLink_message]:
        # The connection's bytes, parsed here: mavutil's recv_msg/recv_match would add per-message
        # bookkeeping we do not use (and recv_match hides BAD_DATA, which bad_frames counts).
        # What has come already needs no select: a vessel on loopback often answers while our
        # frame is still being sent. A UDP read takes one datagram whatever the size; a stream
        # (TCP, serial) read takes what is there up to _READ_CHUNK, not a frame in two reads.
        conn = self._conn
        data = conn.recv(_READ_CHUNK)
        if not data and conn.select(timeout_s):
            data = conn.recv(_READ_CHUNK)
        return _parse(conn.mav, data)

    def _write(self, msg: mavlink.MAVLink_message) -> None:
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
        self._session = session
        self._owns_session = owns_session
        self._inbox: queue.Queue[bytes] = queue.Queue()
        self._publisher = session.declare_publisher(keys.mavlink_raw_in(prefix), express=True)
        self._mav = mavlink.MAVLink(
            _Publication(self._publisher), srcSystem=source_system, srcComponent=source_component
        )
        self._mav.robust_parsing = True
        if signing is not None:
            apply_signing(self._mav, signing)
        # The callback runs on a zenoh thread: it only queues the bytes (never block zenoh).
        self._subscriber = session.declare_subscriber(
            keys.mavlink_raw_out(prefix),
            lambda sample: self._inbox.put_nowait(sample.payload.to_bytes()),
        )
        self._start()

    def _read(self, timeout_s: float) -> list[mavlink.MAVLink_message]:
        try:
            payload = self._inbox.get(timeout=timeout_s)
        except queue.Empty:
            return []
        return _parse(self._mav, payload)

    def _write(self, msg: mavlink.MAVLink_message) -> None:
        self._mav.send(msg)

    def _close_io(self) -> None:
        self._subscriber.undeclare()
        self._publisher.undeclare()
        if self._owns_session:
            self._session.close()


def open_transport(connection: str, *, signing: Signing | None = None) -> Transport:
    """A transport for ``connection``: ``zenoh:PREFIX[@ENDPOINT]`` or a pymavlink string."""
    if connection.startswith("zenoh:"):
        prefix, _, endpoint = connection.removeprefix("zenoh:").partition("@")
        if not prefix:
            raise ValueError(f"{connection!r}: no key prefix after 'zenoh:'")
        session = zenoh.open(zenoh_config(connect=[endpoint or DEFAULT_ENDPOINT]))
        try:
            return ZenohTransport(session, prefix, signing=signing, owns_session=True)
        except Exception:
            session.close()
            raise
    return ConnectionTransport(connection, signing=signing)
