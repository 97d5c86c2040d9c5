"""The console's web side: a Starlette app that serves the page, pushes frames, takes actions.

- ``GET /`` and ``/static/...``: the page (package data, no internet needed); ``GET /api/access``
  says whether the page must ask for a token. Neither carries any of the fleet's data.
- ``WS /ws``: the update stream. The page's first message is ``{"token": ...}``; then the console
  sends the model's full frame and, every ``push_interval_s`` while something changed (at least
  every second), a frame with what the page has not seen yet; each stamped with the console's
  time now, by which the page ages the planner's status.
- ``POST /api/replan`` (``{"dry_run": true}`` for a preview, ``{"commit": PLAN_ID}`` to carry it
  out), ``POST /api/pause``, ``/api/resume``, ``/api/hold``: the daemon's answer as JSON, or
  ``{"error": ...}`` with status 503 when it refused or did not answer.

Access (:class:`Access`): with a token, every request but the page's files needs it (an
``Authorization: Bearer`` header, or the stream's first message), compared in constant time; a
refused request is answered 401 (the stream: closed with code 4401) and logged. Without a token
(loopback only) the Host header must name the loopback, so that a web page elsewhere cannot reach
the console through a DNS name that resolves to 127.0.0.1. Always: a request with an Origin
header from another origin is refused (no other site's page may drive the fleet from the
operator's browser), and actions must be JSON (so that a browser asks before sending them
cross-origin, and is told no).
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import ipaddress
import json
import logging
from dataclasses import dataclass
from importlib import resources
from typing import Any, Protocol

from pydantic import ValidationError
from starlette.applications import Starlette
from starlette.requests import ClientDisconnect, HTTPConnection, Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from mission_planner.console.model import ConsoleModel
from mission_planner.service.bus import CONTROLS, BusError
from mission_planner.service.rejections import RejectionCounter
from protocol.messages import ControlReply, ControlRequest, FormationPlan, ReplanRequest
from protocol.scenario import validation_problems

__all__ = ["LOOPBACK_HOSTS", "Access", "Operator", "console_app", "is_loopback"]

log = logging.getLogger("auvloc.console")

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
"""The names a browser on this machine uses for the loopback (the Host header when no token)."""

_REFUSED_CLOSE_CODE = 4401
_AUTH_TIMEOUT_S = 10.0
_KEEPALIVE_S = 1.0
_REASON = "console"


def is_loopback(host: str) -> bool:
    """True if binding to ``host`` reaches only this machine: ``localhost`` or any address of
    127.0.0.0/8 or ::1. Anything else (0.0.0.0, a LAN address, a host name) may be reached by
    others, and needs a token."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


class Operator(Protocol):
    """What the console asks of the daemon (:class:`~mission_planner.console.bus.ConsoleBus`)."""

    def replan(self, request: ReplanRequest, *, timeout_s: float = 30.0) -> FormationPlan: ...

    def control(self, control: str, request: ControlRequest) -> ControlReply: ...


@dataclass(frozen=True)
class Access:
    """Who may use the console: anyone on the loopback (``token`` None), or whoever has the
    token."""

    token: str | None = None

    def allows(self, offered: str | None) -> bool:
        """True if ``offered`` is the token (or none is needed); constant time."""
        if self.token is None:
            return True
        return offered is not None and hmac.compare_digest(
            offered.encode("utf-8", "replace"), self.token.encode()
        )


def _same_origin(connection: HTTPConnection) -> bool:
    origin = connection.headers.get("origin")
    if origin is None:
        return True
    host = connection.headers.get("host", "")
    return origin.split("://", 1)[-1].rstrip("/") == host


def _loopback_host(connection: HTTPConnection) -> bool:
    host = connection.headers.get("host", "")
    name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
    return name.strip("[]") in LOOPBACK_HOSTS


def console_app(
    model: ConsoleModel,
    operator: Operator,
    *,
    access: Access | None = None,
    push_interval_s: float = 0.25,
) -> Starlette:
    """The console's ASGI app over ``model`` and ``operator`` (see the module docstring)."""
    access = access or Access()
    refused = RejectionCounter(logger=log, what="refused request")
    static = resources.files("mission_planner.console") / "static"
    encoded: dict[int, tuple[int, str]] = {}

    def frame_text(since: int) -> tuple[int, str]:
        """The frame after ``since`` as JSON: all but its ``time`` built once per model version
        for every page, ``time`` the console's clock now. A keep-alive of a model nothing has
        changed must still carry the time: the page ages the planner's status on it, and with
        the daemon gone (a console on the daemon's endpoint hears nothing else) the status
        would stay as fresh as when it came."""
        version = model.version
        cached = encoded.get(since)
        if cached is None or cached[0] != version:
            frame = model.frame(since)
            if len(encoded) > 64:
                encoded.clear()
            cached = encoded[since] = (frame.version, frame.model_dump_json(exclude={"time"}))
        return cached[0], f'{{"time":{json.dumps(round(model.now(), 3))},{cached[1][1:]}'

    def refuse(connection: HTTPConnection, cause: str) -> None:
        client = connection.client
        where = f"{client.host}:{client.port}" if client is not None else "?"
        refused.reject(cause, f"{connection.url.path} from {where}")

    def checked(connection: HTTPConnection) -> str | None:
        """Why ``connection`` is refused before any token is looked at, or None."""
        if not _same_origin(connection):
            return "foreign_origin"
        if access.token is None and not _loopback_host(connection):
            return "not_loopback_host"
        return None

    async def index(request: Request) -> Response:
        return FileResponse(str(static / "index.html"), media_type="text/html")

    async def access_info(request: Request) -> Response:
        return JSONResponse({"token_required": access.token is not None})

    async def action(request: Request) -> Response:
        cause = checked(request)
        if cause is None:
            header = request.headers.get("authorization", "")
            offered = header[len("Bearer ") :] if header.startswith("Bearer ") else None
            if not access.allows(offered):
                cause = "bad_token"
        if cause is not None:
            refuse(request, cause)
            return JSONResponse({"error": "refused"}, status_code=401)
        if request.headers.get("content-type", "").split(";")[0] != "application/json":
            return JSONResponse({"error": "actions are JSON"}, status_code=415)
        try:
            body = await request.json()
        except ClientDisconnect:  # gone before its body came: no one to answer
            return Response(status_code=400)
        except (ValueError, RecursionError):  # not JSON, 4300-digit numbers, nested too deep
            return JSONResponse({"error": "the body is not JSON"}, status_code=400)
        if not isinstance(body, dict):
            return JSONResponse({"error": "the body is not a JSON object"}, status_code=400)
        name = request.path_params["name"]
        try:
            answer = await asyncio.to_thread(_act, operator, name, body)
        except BusError as exc:
            log.warning("%s: %s", name, exc)
            return JSONResponse({"error": str(exc)}, status_code=503)
        except ValidationError as exc:
            key, message = validation_problems(exc)[0]
            return JSONResponse({"error": f"{key}: {message}"}, status_code=400)
        except ValueError as exc:
            return JSONResponse({"error": str(exc)}, status_code=400)
        log.info("operator %s from the console: %s", name, _summary(name, answer))
        return JSONResponse(answer.model_dump(mode="json", by_alias=True))

    async def stream(websocket: WebSocket) -> None:
        cause = checked(websocket)
        await websocket.accept()
        if cause is None:
            try:
                hello = await asyncio.wait_for(websocket.receive_json(), _AUTH_TIMEOUT_S)
            except (TimeoutError, ValueError, RecursionError, KeyError, WebSocketDisconnect):
                hello = None
            offered = hello.get("token") if isinstance(hello, dict) else None
            if not access.allows(offered if isinstance(offered, str) else None):
                cause = "bad_token"
        if cause is not None:
            refuse(websocket, cause)
            with contextlib.suppress(Exception):
                await websocket.send_json({"type": "refused"})
                await websocket.close(code=_REFUSED_CLOSE_CODE)
            return
        seen = 0
        waited = _KEEPALIVE_S
        try:
            while True:
                if model.version != seen or waited >= _KEEPALIVE_S:
                    seen, text = frame_text(seen)
                    await websocket.send_text(text)
                    waited = 0.0
                await asyncio.sleep(push_interval_s)
                waited += push_interval_s
        except (WebSocketDisconnect, RuntimeError):
            return

    return Starlette(
        routes=[
            Route("/", index),
            Route("/api/access", access_info),
            Route("/api/{name:str}", action, methods=["POST"]),
            WebSocketRoute("/ws", stream),
            Mount("/static", app=StaticFiles(directory=str(static)), name="static"),
        ]
    )


def _act(operator: Operator, name: str, body: dict[str, Any]) -> FormationPlan | ControlReply:
    """Carry out one action (in a worker thread: every call to the daemon blocks)."""
    if name == "replan":
        commit = body.get("commit")
        if commit is not None and not isinstance(commit, str):
            raise ValueError("commit: a plan id")
        dry_run = body.get("dry_run", False)
        if not isinstance(dry_run, bool):  # "false" is no false
            raise ValueError("dry_run: true or false")
        request = ReplanRequest(reason=_REASON, dry_run=dry_run, commit=commit)
        return operator.replan(request)
    if name in CONTROLS:
        return operator.control(name, ControlRequest(reason=_REASON))
    raise ValueError(f"no action {name!r}")


def _summary(name: str, answer: FormationPlan | ControlReply) -> str:
    if isinstance(answer, FormationPlan):
        return f"plan {answer.plan_id} ({answer.reason}), F {answer.objective}"
    held = ", ".join(f"{vessel} {result}" for vessel, result in sorted(answer.vessels.items()))
    return f"paused {answer.paused}" + (f"; {held}" if held else "")
