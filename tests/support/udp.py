"""Test fixtures on real sockets (127.0.0.1 only): a ScriptedVessel behind UDP, and a lossy proxy.

Both run one thread each, started and stopped by ``with``; their loops wake at least every
_WAKE_S and end by themselves on exit.
"""

from __future__ import annotations

import random
import select
import socket
import threading
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink.signing import Signing, apply_signing
from tests.support.vessel import ScriptedVessel

_WAKE_S = 0.02
_MAX_DATAGRAM = 65535


def _udp_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    return sock


class UdpVessel:
    """``vessels`` behind one UDP port of 127.0.0.1 (as a radio or router carries several systems),
    answering whoever last sent to it. Every frame goes to every vessel; each answers what is its.

    With ``signing_key``, it signs what it sends and drops every frame that is not signed with
    that key (``rejected`` counts them), as a vessel with signing required does.
    """

    def __init__(self, *vessels: ScriptedVessel, signing_key: bytes | None = None) -> None:
        self.vessels = vessels
        self._signing = Signing(signing_key, accept_unsigned=False) if signing_key else None
        self._sock = _udp_socket()
        self.port = self._sock.getsockname()[1]
        self._rx = mavlink.MAVLink(None)
        self._rx.robust_parsing = True
        if self._signing is not None:
            apply_signing(self._rx, self._signing)
        self._tx: dict[tuple[int, int], mavlink.MAVLink] = {}
        self._peer: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="udp-vessel", daemon=True)

    @property
    def rejected(self) -> int:
        """Frames dropped for a missing or wrong signature."""
        return self._rx.signing.reject_count

    def __enter__(self) -> UdpVessel:
        self._thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stop.set()
        self._thread.join()
        self._sock.close()

    def _loop(self) -> None:
        while not self._stop.is_set():
            wake = min(vessel.next_wakeup() for vessel in self.vessels)
            wait_s = min(max(wake - time.monotonic(), 0.0), _WAKE_S)
            readable, _, _ = select.select([self._sock], [], [], wait_s)
            if readable:
                data, sender = self._sock.recvfrom(_MAX_DATAGRAM)
                if sender != self._peer:
                    # A vessel streams telemetry all along; these start when they learn where to.
                    self._peer = sender
                    for vessel in self.vessels:
                        self._send(vessel, vessel.telemetry())
                for msg in self._rx.parse_buffer(data) or []:
                    if msg.get_type() != "BAD_DATA":
                        for vessel in self.vessels:
                            self._send(vessel, vessel.on_message(msg, time.monotonic()))
            for vessel in self.vessels:
                if time.monotonic() >= vessel.next_wakeup():
                    self._send(vessel, vessel.on_time(time.monotonic()))

    def _send(self, vessel: ScriptedVessel, messages: list) -> None:
        if self._peer is None:
            return
        key = (vessel.system_id, vessel.component_id)
        mav = self._tx.get(key)
        if mav is None:
            mav = self._tx[key] = mavlink.MAVLink(None, *key)
            if self._signing is not None:
                apply_signing(mav, self._signing)
        for msg in messages:
            frame = msg.pack(mav)
            mav.seq = (mav.seq + 1) % 256
            self._sock.sendto(frame, self._peer)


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
