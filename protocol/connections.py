"""MAVLink connection strings: the forms the project opens, checked before pymavlink sees them.

pymavlink takes almost any string and fails late or oddly (``bogus:::`` becomes a UDP socket
that raises ValueError, ``udpout:HOST:99999`` opens and then raises OverflowError on the first
send). :func:`check_connection` accepts exactly the forms the README documents and says, in one
line, what is wrong with anything else:

- ``udpin:HOST:PORT`` (listen; PORT 0 picks a free one), ``udpout:HOST:PORT`` (send to),
  ``udp:HOST:PORT`` (listen, pymavlink's default), ``udpbcast:HOST:PORT``;
- ``tcp:HOST:PORT`` (connect), ``tcpin:HOST:PORT`` (listen; PORT 0 picks a free one);
- a serial device, an absolute path (``/dev/ttyUSB0``) or ``COMn``, optionally ``,BAUD``.

References
----------
README.md, "`mission-planner upload`".
"""

from __future__ import annotations

import errno
import re
import socket

__all__ = ["ConnectionStringError", "check_connection", "refuse_shared_udp_port"]

_NETWORK = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin")
_LISTENING = ("udpin", "udp", "tcpin")
_HOST = re.compile(r"^[A-Za-z0-9_.\-]+$")
_SERIAL = re.compile(r"^(/[^,\s]+|COM[0-9]+)(,[0-9]+)?$")
_BAUD_RATES = range(50, 4_000_001)
_FORMS = (
    "udpin:HOST:PORT, udpout:HOST:PORT, udp:HOST:PORT, udpbcast:HOST:PORT, tcp:HOST:PORT, "
    "tcpin:HOST:PORT or a serial device (/dev/ttyUSB0[,BAUD])"
)


class ConnectionStringError(ValueError):
    """A MAVLink connection string that is not one of the documented forms; ``unknown_form``
    when it is none of them at all (not a form with a bad port, host or baud rate)."""

    def __init__(self, message: str, *, unknown_form: bool = False) -> None:
        super().__init__(message)
        self.unknown_form = unknown_form


def check_connection(connection: str) -> str:
    """``connection`` if it is a documented form (see the module docstring), else raise
    ConnectionStringError saying what is wrong."""
    scheme, colon, rest = connection.partition(":")
    if colon and scheme in _NETWORK:
        host, colon, port_text = rest.rpartition(":")
        if not colon or not host or not _HOST.match(host):
            raise ConnectionStringError(f"{connection!r}: expected {scheme}:HOST:PORT")
        if not port_text.isdigit():
            raise ConnectionStringError(f"{connection!r}: port {port_text!r} is not a number")
        port = int(port_text)
        lowest = 0 if scheme in _LISTENING else 1
        if not lowest <= port <= 65535:
            raise ConnectionStringError(f"{connection!r}: port {port} is not in {lowest}..65535")
        return connection
    match = _SERIAL.match(connection)
    if match is None:
        raise ConnectionStringError(
            f"{connection!r} is not a MAVLink connection: {_FORMS}", unknown_form=True
        )
    if match.group(2) is not None and int(match.group(2)[1:]) not in _BAUD_RATES:
        raise ConnectionStringError(
            f"{connection!r}: baud rate {match.group(2)[1:]} is not in 50..4000000"
        )
    return connection


def refuse_shared_udp_port(connection: str) -> None:
    """Raise OSError when ``connection`` listens on UDP (``udpin:``, ``udp:``) at an
    address another socket holds. pymavlink binds its UDP sockets with SO_REUSEADDR, which on
    Linux lets a second process bind the same port without a word; the kernel then hands each
    datagram to one of them (a second simulator took over a running daemon's links)."""
    scheme, _, rest = connection.partition(":")
    if scheme not in ("udpin", "udp"):
        return
    host, _, port_text = rest.rpartition(":")
    if int(port_text) == 0:
        return
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:  # no SO_REUSEADDR
        try:
            probe.bind((host, int(port_text)))
        except OSError as exc:
            if exc.errno != errno.EADDRINUSE:
                raise
            raise OSError(f"{host}:{port_text} is in use by another process") from None
