"""The operator's side of the bus: open a session, ask the daemon for its status, a replan, a
pause, a resume or a hold.

Every call is bounded by a timeout and raises :class:`BusError` with a message that says what to
check, so that the CLI answers within a few seconds when no daemon is there. zenoh answers a
query that the router's access control denies as one that no daemon serves: for a session that
:func:`open_session` opened with an identity (user and password, a TLS client certificate), the
message names both causes.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TypeVar

import zenoh

from protocol import keys
from protocol.messages import (
    ENCODING,
    ControlReply,
    ControlRequest,
    DecodeError,
    FormationPlan,
    Message,
    PlannerStatus,
    ReplanError,
    ReplanRequest,
    decode,
    encode,
)
from protocol.zenoh_config import (
    ZenohMode,
    session_endpoints,
    session_identity,
    zenoh_config,
    zenoh_reason,
)

__all__ = ["CONTROLS", "BusError", "ask_control", "ask_replan", "ask_status", "open_session"]

Answer = TypeVar("Answer", bound=Message)


class BusError(RuntimeError):
    """The bus or the daemon did not answer as expected; the message says what to check."""


# Whom each session that open_session has open authenticates as, by id(session) (zenoh's Session
# takes no attribute nor weak reference); an entry lives no longer than its session.
_IDENTITIES: dict[int, str] = {}


@contextmanager
def open_session(
    *,
    mode: ZenohMode | None = None,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: str | Path | None = None,
) -> Iterator[zenoh.Session]:
    """A zenoh session (scouting off), closed on exit; BusError if it cannot be opened.

    ``config_file`` is a zenoh JSON5 config (credentials, TLS) under the other settings. The mode
    defaults to the file's, else ``client``; a client with no endpoint connects to the default
    one (:data:`DEFAULT_ENDPOINT`). A bad file or endpoint raises ZenohConfigError (a ValueError).
    """
    conf = zenoh_config(
        mode=mode,
        listen=listen,
        connect=connect,
        config_file=config_file,
        default_mode="client",
        default_endpoints=True,
    )
    mode_used, listening, connecting = session_endpoints(conf)
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        where = ", ".join([*connecting, *listening]) or "no endpoint"
        raise BusError(
            f"cannot open a zenoh {mode_used} session at {where}: {zenoh_reason(exc)}"
        ) from None
    identity = session_identity(conf)
    with session:
        if identity is not None:
            _IDENTITIES[id(session)] = identity
        try:
            yield session
        finally:
            _IDENTITIES.pop(id(session), None)


_ZENOH_TIMEOUT = b"Timeout"  # the error zenoh itself replies with when a route gave no answer


def _route_timed_out(reply: zenoh.Reply) -> bool:
    return reply.err is not None and reply.err.payload.to_bytes() == _ZENOH_TIMEOUT


def _replies(session: zenoh.Session, key: str, payload: bytes | None, timeout_s: float) -> list:
    started = time.monotonic()
    replies = list(
        session.get(
            key,
            payload=payload,
            encoding=zenoh.Encoding(ENCODING) if payload is not None else None,
            timeout=timeout_s,
        )
    )
    # Over two routes (the daemon's own endpoint and a router that went down) one reply may be
    # zenoh's "Timeout" for the dead route: the daemon's answer is what counts.
    answers = [reply for reply in replies if not _route_timed_out(reply)]
    if not answers:
        # zenoh ends a query at once when no queryable on the bus matches it, and when the
        # router's access control lets this identity reach none: it cannot tell them apart.
        waited = time.monotonic() - started >= 0.5 * timeout_s
        identity = _IDENTITIES.get(id(session))
        if identity is None:
            why = f"within {timeout_s:g} s" if waited else "(none is on the bus)"
        else:
            denied = f"your identity, {identity}, may not ask it"
            why = (
                f"within {timeout_s:g} s (or {denied})"
                if waited
                else f"(none is on the bus, or {denied})"
            )
        raise BusError(
            f"no planner daemon answered on {key} {why} "
            "(is `mission-planner serve` running, and reachable through --connect?)"
        )
    return sorted(answers, key=lambda reply: reply.ok is None)  # answers before refusals


def ask_status(session: zenoh.Session, namespace: str, *, timeout_s: float = 3.0) -> PlannerStatus:
    """The daemon's PlannerStatus; BusError when none answers within ``timeout_s``."""
    key = keys.planner_status(namespace)
    reply = _replies(session, key, None, timeout_s)[0]
    return _answer(reply, PlannerStatus, "answer the status query", "status")


def _answer(reply: zenoh.Reply, model: type[Answer], asked: str, answer: str) -> Answer:
    """The ``model`` a request's reply carries; BusError saying that the planner did not do what
    was ``asked`` (its reason), or that its ``answer`` does not decode."""
    if reply.ok is None:
        assert reply.err is not None  # a reply is either a sample or an error
        raise BusError(f"the planner did not {asked}: {_refusal(reply.err.payload.to_bytes())}")
    try:
        return decode(model, reply.ok.payload.to_bytes())
    except DecodeError as exc:
        raise BusError(f"the planner's {answer} does not decode: {exc}") from None


def _refusal(raw: bytes) -> str:
    try:
        return decode(ReplanError, raw).error
    except DecodeError:
        return raw.decode(errors="replace")


def ask_replan(
    session: zenoh.Session,
    namespace: str,
    request: ReplanRequest,
    *,
    timeout_s: float = 30.0,
) -> FormationPlan:
    """Ask the daemon to replan now; the new FormationPlan, BusError with the daemon's reason."""
    reply = _replies(session, keys.planner_replan(namespace), encode(request), timeout_s)[0]
    return _answer(reply, FormationPlan, "replan", "plan")


CONTROLS = {"pause": keys.planner_pause, "resume": keys.planner_resume, "hold": keys.planner_hold}
"""The operator's controls of the daemon, by name, and the key of each."""


def ask_control(
    session: zenoh.Session,
    namespace: str,
    control: str,
    request: ControlRequest,
    *,
    timeout_s: float = 15.0,
) -> ControlReply:
    """Ask the daemon to pause, resume or hold (``control``); its ControlReply, BusError with
    the daemon's reason."""
    reply = _replies(session, CONTROLS[control](namespace), encode(request), timeout_s)[0]
    return _answer(reply, ControlReply, control, f"answer to {control}")
