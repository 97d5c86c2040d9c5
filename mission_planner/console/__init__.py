"""`mission-planner console`: the operator's live map in the browser, with re-place, pause, hold.

One process: a zenoh client of the planner daemon (:mod:`~mission_planner.console.bus`, the keys
and queryables of `status` and `replan`) feeding a model of the fleet
(:mod:`~mission_planner.console.model`), and a web server (Starlette on uvicorn,
:mod:`~mission_planner.console.server`) that serves the page from the package and pushes frames
to it over a WebSocket.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import socket
import stat
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

import uvicorn

from mission_planner.console.bus import ConsoleBus
from mission_planner.console.model import ConsoleModel
from mission_planner.console.server import Access, console_app, is_loopback
from protocol.console import BAD_INPUT, FAILED
from protocol.files import InputFileError, read_text
from protocol.zenoh_config import ZenohMode, zenoh_config

__all__ = ["ConsoleError", "HttpAddress", "parse_http", "read_token", "serve_console"]

log = logging.getLogger("auvloc.console")

MIN_TOKEN_CHARS = 16
MAX_TOKEN_BYTES = 1024


class ConsoleError(ValueError):
    """Bad console options (an address, a token file), ``code`` 2; or an address that cannot be
    listened on, ``code`` 1, as for the simulator and the router. The message says which and why."""

    def __init__(self, message: str, code: int = BAD_INPUT) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class HttpAddress:
    """Where the console's web server listens."""

    host: str
    port: int

    @property
    def url(self) -> str:
        """The page's address (IPv6 hosts in brackets; 0.0.0.0 and :: as this machine's)."""
        host = {"0.0.0.0": "127.0.0.1", "::": "::1"}.get(self.host, self.host)
        return f"http://[{host}]:{self.port}/" if ":" in host else f"http://{host}:{self.port}/"

    @property
    def loopback(self) -> bool:
        """True if only this machine can reach it (see :func:`is_loopback`)."""
        return is_loopback(self.host)


def parse_http(text: str) -> HttpAddress:
    """``HOST:PORT`` (``[V6]:PORT`` for IPv6) as an HttpAddress; ConsoleError if it is not."""
    if "://" in text:  # a URL pasted from the browser was read as host "http://127.0.0.1"
        raise ConsoleError(f"--http: {text!r} is a URL: give HOST:PORT (e.g. 127.0.0.1:8080)")
    host, sep, port = text.rpartition(":")
    host = host.strip("[]") if host.startswith("[") else host
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ConsoleError(f"--http: {text!r} is not HOST:PORT (e.g. 127.0.0.1:8080)")
    return HttpAddress(host, int(port))


def read_token(path: Path) -> str:
    """The access token in ``path`` (its first line, stripped); ConsoleError if there is none
    or it is too short to keep anyone out."""
    try:
        text = read_text(path, max_bytes=MAX_TOKEN_BYTES)
    except InputFileError as exc:
        raise ConsoleError(f"--token-file: {path}: {exc.reason}") from None
    lines = text.strip().splitlines()
    token = lines[0].strip() if lines else ""
    if len(token) < MIN_TOKEN_CHARS or not token.isprintable():
        raise ConsoleError(
            f"--token-file: {path} must hold a token of at least {MIN_TOKEN_CHARS} printable "
            f'characters on its first line (e.g. `python -c "import secrets; '
            f'print(secrets.token_urlsafe(24))" > {path}`)'
        )
    if path.stat().st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        log.warning("%s can be read by others than its owner (chmod 600 it)", path)
    return token


def _listening_socket(address: HttpAddress) -> socket.socket:
    family = socket.AF_INET6 if ":" in address.host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((address.host, address.port))
        sock.listen(128)
    except OSError as exc:
        sock.close()
        raise ConsoleError(
            f"--http: cannot listen on {address.host}:{address.port}: {exc.strerror}", FAILED
        ) from None
    sock.set_inheritable(True)
    return sock


def serve_console(
    address: HttpAddress,
    *,
    token: str | None = None,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    zenoh_config_file: Path | None = None,
    namespace: str = "auvloc",
    on_ready: Callable[[str], None] = lambda url: None,
    stop: threading.Event | None = None,
    push_interval_s: float = 0.25,
) -> None:
    """Run the console until SIGINT/SIGTERM (or ``stop``): the bus, the model, the web server.

    A bind off the loopback needs ``token`` (ConsoleError otherwise); the zenoh session is a
    client of ``connect`` (a peer with ``listen``) over ``zenoh_config_file``, as for the other
    operator commands. ``on_ready`` gets the page's URL once the server listens (port 0 picks a
    free one).
    """
    if token is None and not address.loopback:
        raise ConsoleError(
            f"--http {address.host}: only the loopback (127.0.0.1, localhost, ::1) is served "
            "without --token-file: anyone who can reach this address could drive the fleet"
        )
    mode: ZenohMode | None = "peer" if listen else None
    try:  # the options checked now: the session itself is opened (and retried) by the bus
        zenoh_config(
            mode=mode,
            listen=listen,
            connect=connect,
            config_file=zenoh_config_file,
            default_mode="client",
            default_endpoints=True,
        )
    except ValueError as exc:
        raise ConsoleError(f"zenoh: {exc}") from None
    sock = _listening_socket(address)
    bound = HttpAddress(address.host, sock.getsockname()[1])
    model = ConsoleModel()
    try:
        with ConsoleBus(
            model,
            namespace=namespace,
            mode=mode,
            connect=connect,
            listen=listen,
            config_file=zenoh_config_file,
        ) as bus:
            app = console_app(model, bus, access=Access(token), push_interval_s=push_interval_s)
            config = uvicorn.Config(
                app, log_config=None, access_log=False, ws_ping_interval=10.0, lifespan="off"
            )
            server = _ConsoleServer(config)
            if stop is not None:
                threading.Thread(
                    target=_exit_when_set, args=(stop, server), name="console-stop", daemon=True
                ).start()
            with _stopped_by_signals(server):
                on_ready(bound.url)
                server.run(sockets=[sock])
    finally:
        sock.close()


class _ConsoleServer(uvicorn.Server):
    """uvicorn's server without its own signal handling (:func:`_stopped_by_signals` has it):
    uvicorn raises a signal again once it has shut down, and the console exited 130 or 143, a
    failure to a supervisor or a script, where the other long-running commands exit 0."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


@contextlib.contextmanager
def _stopped_by_signals(server: uvicorn.Server) -> Iterator[None]:
    """SIGINT and SIGTERM end ``server`` while the console serves (a second Ctrl-C does not wait
    for the open connections); signals are the main thread's only."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_signal(sig: int, _frame: FrameType | None) -> None:
        if server.should_exit and sig == signal.SIGINT:
            server.force_exit = True
        server.should_exit = True

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _exit_when_set(stop: threading.Event, server: uvicorn.Server) -> None:
    stop.wait()
    server.should_exit = True
