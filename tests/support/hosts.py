"""Test fixtures on real sockets (127.0.0.1 only): ScriptedVessels behind UDP, TCP or zenoh, a
lossy UDP proxy, and a pair of zenoh peers.

Hosts and the proxy run one thread each, started and stopped by ``with``; their loops wake at
least every _WAKE_S and end by themselves on exit.
"""

from __future__ import annotations

import contextlib
import queue
import random
import select
import socket
import threading
import time
from collections.abc import Iterator

import zenoh
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink.signing import Signing, apply_signing
from protocol import keys
from protocol.zenoh_config import zenoh_config
from tests.support.net import free_port
from tests.support.vessel import ScriptedVessel

_WAKE_S = 0.02
_MAX_DATAGRAM = 65535


def _udp_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    return sock


class VesselHost:
    """``vessels`` behind one frame pipe (as a radio or router carries several systems), in a
    thread. Every frame goes to every vessel; each answers what is its. Subclasses provide
    ``_receive(wait_s) -> bytes | None`` (and learn where to answer), ``_transmit(frame)`` and
    ``_close()``.

    With ``signing_key``, the vessels sign what they send and drop every frame that is not
    signed with that key (``rejected`` counts them), as vessels with signing required do.
    """

    def __init__(self, *vessels: ScriptedVessel, signing_key: bytes | None = None) -> None:
        self.vessels = vessels
        self._signing = Signing(signing_key, accept_unsigned=False) if signing_key else None
        self._rx = mavlink.MAVLink(None)
        self._rx.robust_parsing = True
        if self._signing is not None:
            apply_signing(self._rx, self._signing)
        self._tx: dict[tuple[int, int], mavlink.MAVLink] = {}
        self.rejected = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="vessel-host", daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stop.set()
        self._thread.join()
        self._close()

    def _loop(self) -> None:
        while not self._stop.is_set():
            wake = min(vessel.next_wakeup() for vessel in self.vessels)
            data = self._receive(min(max(wake - time.monotonic(), 0.0), _WAKE_S))
            for msg in self._rx.parse_buffer(data or b"") or []:
                if msg.get_type() == "BAD_DATA":
                    self.rejected += "signature" in msg.reason
                else:
                    for vessel in self.vessels:
                        self._send(vessel, vessel.on_message(msg, time.monotonic()))
            for vessel in self.vessels:
                if time.monotonic() >= vessel.next_wakeup():
                    self._send(vessel, vessel.on_time(time.monotonic()))

    def _send(self, vessel: ScriptedVessel, messages: list) -> None:
        key = (vessel.system_id, vessel.component_id)
        mav = self._tx.get(key)
        if mav is None:
            mav = self._tx[key] = mavlink.MAVLink(None, *key)
            if self._signing is not None:
                apply_signing(mav, self._signing)
        for msg in messages:
            frame = msg.pack(mav)
            mav.seq = (mav.seq + 1) % 256
            self._transmit(frame)

    def _receive(self, wait_s: float) -> bytes | None:
        raise NotImplementedError

    def _transmit(self, frame: bytes) -> None:
        raise NotImplementedError

    def _close(self) -> None:
        raise NotImplementedError


class UdpVessel(VesselHost):
    """Vessels on a UDP port of 127.0.0.1 (``port``), answering whoever last sent to it."""

    def __init__(self, *vessels: ScriptedVessel, signing_key: bytes | None = None) -> None:
        super().__init__(*vessels, signing_key=signing_key)
        self._sock = _udp_socket()
        self.port = self._sock.getsockname()[1]
        self._peer: tuple[str, int] | None = None

    def _receive(self, wait_s: float) -> bytes | None:
        readable, _, _ = select.select([self._sock], [], [], wait_s)
        if not readable:
            return None
        data, sender = self._sock.recvfrom(_MAX_DATAGRAM)
        if sender != self._peer:
            # A vessel streams telemetry all along; these start when they learn where to.
            self._peer = sender
            for vessel in self.vessels:
                self._send(vessel, vessel.telemetry())
        return data

    def _transmit(self, frame: bytes) -> None:
        if self._peer is not None:
            self._sock.sendto(frame, self._peer)

    def _close(self) -> None:
        self._sock.close()


class TcpVessel(VesselHost):
    """Vessels on a TCP port of 127.0.0.1 (``port``), one client at a time, as ArduPilot SITL serves
    MAVLink. Each frame goes out in two writes, so that the client gets the stream in pieces."""

    def __init__(self, *vessels: ScriptedVessel, signing_key: bytes | None = None) -> None:
        super().__init__(*vessels, signing_key=signing_key)
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.bind(("127.0.0.1", 0))
        self._listener.listen(1)
        self.port = self._listener.getsockname()[1]
        self._conn: socket.socket | None = None

    def _receive(self, wait_s: float) -> bytes | None:
        sock = self._conn or self._listener
        readable, _, _ = select.select([sock], [], [], wait_s)
        if not readable:
            return None
        if self._conn is None:
            self._conn, _ = self._listener.accept()
            self._conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            for vessel in self.vessels:
                self._send(vessel, vessel.telemetry())
            return None
        try:
            data = self._conn.recv(_MAX_DATAGRAM)
        except OSError:
            data = b""
        if not data:  # the client left: wait for the next one
            self._drop()
        return data

    def _transmit(self, frame: bytes) -> None:
        if self._conn is None:
            return
        half = len(frame) // 2
        try:
            self._conn.sendall(frame[:half])
            self._conn.sendall(frame[half:])
        except OSError:  # the client left while we wrote
            self._drop()

    def _drop(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def _close(self) -> None:
        self._drop()
        self._listener.close()


class LossyUdpProxy:
    """A UDP relay from ``port`` (clients) to ``server_port`` that loses and repeats datagrams.

    Each datagram, in each direction, is dropped with probability ``drop`` and otherwise sent,
    then sent once more with probability ``duplicate``; one seeded RNG per direction.
    """

    def __init__(self, server_port: int, *, drop: float, duplicate: float, seed: int) -> None:
        self.server = ("127.0.0.1", server_port)
        self.drop = drop
        self.duplicate = duplicate
        self.counts = {"up": [0, 0, 0], "down": [0, 0, 0]}  # seen, dropped, duplicated
        self._rng = {"up": random.Random(seed), "down": random.Random(seed + 1)}
        self._front = _udp_socket()
        self._back = _udp_socket()
        self.port = self._front.getsockname()[1]
        self._client: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="lossy-proxy", daemon=True)

    def __enter__(self) -> LossyUdpProxy:
        self._thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stop.set()
        self._thread.join()
        self._front.close()
        self._back.close()

    def _loop(self) -> None:
        while not self._stop.is_set():
            readable, _, _ = select.select([self._front, self._back], [], [], _WAKE_S)
            for sock in readable:
                data, sender = sock.recvfrom(_MAX_DATAGRAM)
                if sock is self._front:
                    self._client = sender
                    self._relay("up", self._back, data, self.server)
                elif self._client is not None:
                    self._relay("down", self._front, data, self._client)

    def _relay(self, direction: str, sock: socket.socket, data: bytes, to: tuple) -> None:
        rng, counts = self._rng[direction], self.counts[direction]
        counts[0] += 1
        if rng.random() < self.drop:
            counts[1] += 1
            return
        sock.sendto(data, to)
        if rng.random() < self.duplicate:
            counts[2] += 1
            sock.sendto(data, to)


class ZenohVessel(VesselHost):
    """Vessels behind MAVLink over zenoh under ``prefix`` (BlueOS mavlink-server convention): frames
    to them arrive on ``{prefix}/mavlink_raw/in``, theirs go out on ``{prefix}/mavlink_raw/out``.
    """

    def __init__(
        self, session: zenoh.Session, prefix: str, *vessels: ScriptedVessel, **kwargs: object
    ) -> None:
        super().__init__(*vessels, **kwargs)
        self._inbox: queue.Queue[bytes] = queue.Queue()
        self._publisher = session.declare_publisher(keys.mavlink_raw_out(prefix), express=True)
        self._subscriber = session.declare_subscriber(
            keys.mavlink_raw_in(prefix), lambda sample: self._inbox.put(sample.payload.to_bytes())
        )
        self._started = False

    def _receive(self, wait_s: float) -> bytes | None:
        if not self._started:
            self._started = True
            for vessel in self.vessels:
                self._send(vessel, vessel.telemetry())
        try:
            return self._inbox.get(timeout=wait_s)
        except queue.Empty:
            return None

    def _transmit(self, frame: bytes) -> None:
        self._publisher.put(bytes(frame))

    def _close(self) -> None:
        self._subscriber.undeclare()
        self._publisher.undeclare()


@contextlib.contextmanager
def zenoh_pair() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """Two zenoh peers on loopback, one listening and one connecting, multicast scouting off."""
    endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    with (
        zenoh.open(zenoh_config(listen=[endpoint])) as listener,
        zenoh.open(zenoh_config(connect=[endpoint])) as connector,
    ):
        yield listener, connector
