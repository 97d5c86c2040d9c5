"""The planner's solve service, started by the study as its own process and asked over zenoh.

`sim` never imports `mission_planner` (docs/design.md, "Packages and what each may import").
The policy study reaches the planner through the stateless ``{ns}/planner/solve`` queryable:
:class:`SolverProcess` opens a zenoh peer on a free loopback port, starts ``python -m
mission_planner solver`` connected to it (in a namespace of its own, so that it never answers
anyone else), waits for its liveliness token, and asks it one SolveRequest at a time
(:meth:`SolverProcess.ask`); on exit it stops the process (SIGTERM, then SIGKILL) and closes the
session.
"""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import TracebackType

import zenoh

from protocol import keys
from protocol.messages import (
    ENCODING,
    MAX_SOLVE_PAYLOAD_BYTES,
    DecodeError,
    ReplanError,
    SolveReply,
    SolveRequest,
    decode,
    encode,
)
from protocol.zenoh_config import zenoh_config, zenoh_reason

__all__ = ["SOLVE_TIMEOUT_S", "START_TIMEOUT_S", "SolverError", "SolverProcess"]

START_TIMEOUT_S = 60.0
"""How long the solver may take to come up (its workers import the planner)."""

SOLVE_TIMEOUT_S = 1800.0
"""How long one request may take (the cases of a request are solved one after another per
worker: a thousand global plans take minutes)."""

_POLL_S = 0.1
_STOP_TIMEOUT_S = 10.0
_LOOPBACK = "127.0.0.1"


class SolverError(RuntimeError):
    """The solver did not start, died, refused a request or did not answer in time; the message
    says which, with the last lines it wrote."""


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind((_LOOPBACK, 0))
        return int(probe.getsockname()[1])


class SolverProcess:
    """`mission-planner solver` on loopback for as long as the ``with`` block lasts.

    ``workers`` is its ``--workers`` (default: the cores).
    """

    def __init__(self, *, workers: int | None = None) -> None:
        self.workers = workers
        self.namespace = f"study-{os.getpid()}-{time.monotonic_ns()}"
        self._stack = contextlib.ExitStack()
        self._session: zenoh.Session | None = None
        self._process: subprocess.Popen[bytes] | None = None
        self._log: Path | None = None

    def __enter__(self) -> SolverProcess:
        try:
            self._start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def _start(self) -> None:
        endpoint = f"tcp/{_LOOPBACK}:{_free_port()}"
        try:
            self._session = self._stack.enter_context(
                zenoh.open(zenoh_config(mode="peer", listen=[endpoint]))
            )
        except zenoh.ZError as exc:
            raise SolverError(
                f"cannot open a zenoh session on {endpoint}: {zenoh_reason(exc)}"
            ) from None
        command = [sys.executable, "-m", "mission_planner", "solver", "--connect", endpoint]
        command += ["--namespace", self.namespace]
        if self.workers is not None:
            command += ["--workers", str(self.workers)]
        self._log = Path(self._stack.enter_context(tempfile.TemporaryDirectory())) / "solver.log"
        log = self._stack.enter_context(self._log.open("wb"))
        self._process = subprocess.Popen(
            command, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT
        )
        self._stack.callback(self._stop, self._process)
        token = keys.alive(self.namespace, "planner", "solver")
        deadline = time.monotonic() + START_TIMEOUT_S
        while not any(reply.ok is not None for reply in self._session.liveliness().get(token)):
            self._check_alive("did not start")
            if time.monotonic() > deadline:
                raise SolverError(
                    f"`mission-planner solver` did not come up within {START_TIMEOUT_S:g} s"
                    f"{self._last_lines()}"
                )
            time.sleep(_POLL_S)

    def _last_lines(self) -> str:
        if self._log is None:
            return ""
        lines = self._log.read_text(errors="replace").strip().splitlines()[-5:]
        return (": " + " | ".join(lines)) if lines else ""

    def _check_alive(self, what: str) -> None:
        assert self._process is not None
        code = self._process.poll()
        if code is not None:
            raise SolverError(f"`mission-planner solver` {what}: exit {code}{self._last_lines()}")

    def ask(self, request: SolveRequest) -> SolveReply:
        """The solver's answer to ``request``; SolverError if it refuses, dies or takes longer
        than SOLVE_TIMEOUT_S."""
        assert self._session is not None, "use SolverProcess in a with block"
        replies: queue.Queue[zenoh.Reply | None] = queue.Queue()
        self._session.get(
            keys.planner_solve(self.namespace),
            zenoh.handlers.Callback(replies.put, lambda: replies.put(None)),
            payload=encode(request),
            encoding=zenoh.Encoding(ENCODING),
            timeout=SOLVE_TIMEOUT_S,
        )
        while True:
            try:
                reply = replies.get(timeout=_POLL_S)
            except queue.Empty:
                self._check_alive("died while solving")
                continue
            if reply is None:
                self._check_alive("died while solving")
                raise SolverError(
                    f"`mission-planner solver` gave no answer within {SOLVE_TIMEOUT_S:g} s"
                )
            return self._decoded(reply)

    @staticmethod
    def _decoded(reply: zenoh.Reply) -> SolveReply:
        if reply.ok is None:
            raw = b"" if reply.err is None else reply.err.payload.to_bytes()
            try:
                reason = decode(ReplanError, raw).error
            except DecodeError:
                reason = raw.decode(errors="replace")
            raise SolverError(f"the solver refused the request: {reason}")
        try:
            return decode(
                SolveReply, reply.ok.payload.to_bytes(), max_bytes=MAX_SOLVE_PAYLOAD_BYTES
            )
        except DecodeError as exc:
            raise SolverError(f"the solver's answer does not decode: {exc}") from None

    @staticmethod
    def _stop(process: subprocess.Popen[bytes]) -> None:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(_STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()

    def close(self) -> None:
        """Stop the solver (SIGTERM, then SIGKILL), close the session (idempotent)."""
        self._stack.close()
        self._session = self._process = self._log = None
