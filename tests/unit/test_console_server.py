"""The console's web side in-process (Starlette's test client): access, the stream, the actions.

The browser tests (tests/console/) drive the same app through a real Chromium against a real
daemon; these pin down the rules, one case each.
"""

import logging
import os
import re
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from starlette.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from mission_planner.console import (
    ConsoleError,
    HttpAddress,
    parse_http,
    read_token,
    serve_console,
)
from mission_planner.console.model import ConsoleModel
from mission_planner.console.server import Access, console_app, is_loopback
from mission_planner.service.bus import BusError
from protocol.messages import (
    ControlReply,
    FormationPlan,
    PlannerStatus,
    SlotAssignment,
    TargetBound,
    VesselStatus,
)

TOKEN = "s3cret-token-of-the-fleet"
WS = "ws://127.0.0.1:8080/ws"


class FakeOperator:
    """Answers like the daemon; records what it was asked."""

    def __init__(self) -> None:
        self.requests = []
        self.refuse: str | None = None

    def replan(self, request, *, timeout_s=30.0):
        self.requests.append(("replan", request))
        if self.refuse:
            raise BusError(self.refuse)
        return FormationPlan(
            plan_id="dry1" if request.dry_run else "p2",
            time=0.0,
            objective=7.0,
            objective_before=5.0,
            method="global",
            reason="operator: console",
            slots=[SlotAssignment(vessel="asv1", east=1.0, north=2.0, lat=47, lon=8, travel=3)],
            targets=[TargetBound(id="auv1", east=0.0, north=0.0, depth=50.0, crlb_rmse=0.5)],
        )

    def control(self, control, request):
        self.requests.append((control, request))
        return ControlReply(paused=control != "resume", vessels={"asv1": "ok"})


# Starlette's test client runs the app on an asyncio loop, whose wake-up pipe is a socket pair.
IN_PROCESS_SERVER = pytest.mark.io


def make_client(token=None, host="127.0.0.1"):
    model = ConsoleModel()
    model.fold_status(
        PlannerStatus(
            time=0.0,
            state="waiting",
            vessels=[VesselStatus(vessel="asv1", online="online", east=1.0, north=2.0)],
        )
    )
    operator = FakeOperator()
    app = console_app(model, operator, access=Access(token), push_interval_s=0.05)
    return TestClient(app, base_url=f"http://{host}:8080"), operator, model


def bearer(token):
    return {"Authorization": f"Bearer {token}"}


@pytest.mark.parametrize(
    ("host", "loopback"),
    [
        ("127.0.0.1", True),
        ("localhost", True),
        ("::1", True),
        ("[::1]", True),
        ("127.0.0.2", True),
        ("0.0.0.0", False),
        ("::", False),
        ("192.0.2.10", False),
        ("field-laptop", False),
    ],
)
def test_only_loopback_addresses_count_as_loopback(host, loopback):
    assert is_loopback(host) is loopback


def test_off_the_loopback_the_console_does_not_start_without_a_token():
    with pytest.raises(ConsoleError, match=r"--http 0\.0\.0\.0: only the loopback"):
        serve_console(HttpAddress("0.0.0.0", 0))


@pytest.mark.io
def test_a_port_in_use_exits_1_as_for_the_simulator_and_the_router():
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen(1)
    try:
        port = taken.getsockname()[1]
        result = subprocess.run(  # its own process: the command sets up logging
            [sys.executable, "-m", "mission_planner", "console", "--http", f"127.0.0.1:{port}"],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
    finally:
        taken.close()
    assert result.returncode == 1  # not bad input: the same command runs once the port is free
    assert result.stderr.startswith(f"--http: cannot listen on 127.0.0.1:{port}: ")


@pytest.mark.parametrize(
    ("text", "host", "port"),
    [
        ("127.0.0.1:8080", "127.0.0.1", 8080),
        ("[::1]:9000", "::1", 9000),
        ("0.0.0.0:0", "0.0.0.0", 0),
    ],
)
def test_http_addresses(text, host, port):
    assert parse_http(text) == HttpAddress(host, port)


@pytest.mark.parametrize("text", ["8080", "127.0.0.1", "127.0.0.1:http", ":8080", "h:70000"])
def test_bad_http_addresses_are_one_clear_error(text):
    with pytest.raises(ConsoleError, match="is not HOST:PORT"):
        parse_http(text)


def test_a_pasted_url_is_named_as_one():
    message = "'http://127.0.0.1:8080/' is a URL: give HOST:PORT"
    with pytest.raises(ConsoleError, match=re.escape(message)):
        parse_http("http://127.0.0.1:8080/")


def test_token_files(tmp_path: Path):
    good = tmp_path / "token"
    good.write_text(TOKEN + "\n")
    os.chmod(good, 0o600)
    assert read_token(good) == TOKEN
    short = tmp_path / "short"
    short.write_text("abc\n")
    with pytest.raises(ConsoleError, match="at least 16 printable characters"):
        read_token(short)
    with pytest.raises(ConsoleError, match="no such file"):
        read_token(tmp_path / "missing")
    with pytest.raises(ConsoleError, match="not a regular file"):
        read_token(tmp_path)
    large = tmp_path / "large"
    large.write_text("x" * 2000)
    with pytest.raises(ConsoleError, match="more than the 1024 allowed"):
        read_token(large)


@IN_PROCESS_SERVER
def test_without_a_token_on_the_loopback_the_stream_flows_and_actions_work():
    client, operator, _ = make_client()
    assert client.get("/api/access").json() == {"token_required": False}
    assert "auvloc console" in client.get("/").text
    with client.websocket_connect(WS) as ws:
        ws.send_json({"token": None})
        frame = ws.receive_json()
    assert frame["type"] == "frame" and frame["reset"]
    assert frame["vessels"][0]["id"] == "asv1"
    answer = client.post("/api/hold", json={})
    assert answer.status_code == 200 and answer.json()["vessels"] == {"asv1": "ok"}
    assert [name for name, _ in operator.requests] == ["hold"]


@IN_PROCESS_SERVER
def test_without_a_token_a_page_from_another_host_name_is_refused():
    client, operator, _ = make_client(host="evil.example")  # DNS rebinding onto 127.0.0.1
    assert client.post("/api/hold", json={}).status_code == 401
    assert operator.requests == []


@IN_PROCESS_SERVER
def test_a_request_from_another_origin_is_refused_even_with_the_token():
    client, operator, _ = make_client(token=TOKEN)
    answer = client.post(
        "/api/hold", json={}, headers={**bearer(TOKEN), "Origin": "http://evil.example"}
    )
    assert answer.status_code == 401
    assert operator.requests == []


@IN_PROCESS_SERVER
def test_with_a_token_every_action_needs_it_and_refusals_are_logged(caplog):
    client, operator, _ = make_client(token=TOKEN, host="192.0.2.10")
    assert client.get("/api/access").json() == {"token_required": True}
    caplog.set_level(logging.WARNING, logger="auvloc")
    for action in ("replan", "pause", "resume", "hold"):
        assert client.post(f"/api/{action}", json={}).status_code == 401
        assert client.post(f"/api/{action}", json={}, headers=bearer("wrong")).status_code == 401
    assert operator.requests == []
    assert "bad_token" in caplog.text and "/api/replan" in caplog.text
    answer = client.post("/api/pause", json={}, headers=bearer(TOKEN))
    assert answer.status_code == 200 and answer.json()["paused"] is True
    assert [name for name, _ in operator.requests] == ["pause"]


@IN_PROCESS_SERVER
def test_with_a_token_the_stream_is_refused_without_it(caplog):
    client, _, _ = make_client(token=TOKEN)
    caplog.set_level(logging.WARNING, logger="auvloc")
    with client.websocket_connect(WS) as ws:
        ws.send_json({"token": "wrong"})
        assert ws.receive_json() == {"type": "refused"}
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
    assert closed.value.code == 4401
    assert "bad_token" in caplog.text and "/ws" in caplog.text
    with client.websocket_connect(WS) as ws:
        ws.send_json({"token": TOKEN})
        assert ws.receive_json()["type"] == "frame"


@IN_PROCESS_SERVER
def test_the_stream_sends_what_is_new_after_the_first_frame():
    client, _, model = make_client()
    with client.websocket_connect(WS) as ws:
        ws.send_json({})
        first = ws.receive_json()
        model.fold_status(
            PlannerStatus(
                time=1.0,
                state="waiting",
                vessels=[VesselStatus(vessel="asv1", online="stale", east=5.0, north=2.0)],
            )
        )
        later = ws.receive_json()
        while later["version"] == first["version"]:  # a keep-alive came first
            later = ws.receive_json()
    assert not later["reset"]
    assert later["tracks"] == {"vessel/asv1": [[5.0, 2.0]]}
    assert later["vessels"][0]["link"] == "stale"


@IN_PROCESS_SERVER
def test_keep_alives_carry_the_time_now_so_a_silent_daemons_status_ages():
    # A console on the daemon's endpoint with the daemon gone: nothing changes its model, and
    # only the keep-alives' time tells the page (5 s: stale) how old the status is.
    now = [1000.0]
    model = ConsoleModel(clock=lambda: now[0])
    model.fold_status(PlannerStatus(time=0.0, state="planning"))
    client = TestClient(console_app(model, FakeOperator(), push_interval_s=0.05))
    with client.websocket_connect(WS) as ws:
        ws.send_json({})
        first = ws.receive_json()
        now[0] = 1003.0
        second = ws.receive_json()
        now[0] = 1007.0
        third = ws.receive_json()  # built from the second's cached text before the fix
    assert first["version"] == second["version"] == third["version"]
    assert first["planner"]["received"] == 1000.0
    assert [first["time"], second["time"], third["time"]] == [1000.0, 1003.0, 1007.0]
    assert third["planner"]["received"] == 1000.0 and third["planner"]["state"] == "planning"


@IN_PROCESS_SERVER
def test_replan_previews_then_commits_what_was_shown():
    client, operator, _ = make_client()
    preview = client.post("/api/replan", json={"dry_run": True}).json()
    committed = client.post("/api/replan", json={"commit": preview["plan_id"]}).json()
    (_, dry), (_, commit) = operator.requests
    assert dry.dry_run and dry.commit is None and dry.reason == "console"
    assert not commit.dry_run and commit.commit == "dry1"
    assert committed["plan_id"] == "p2"


@IN_PROCESS_SERVER
def test_the_daemons_refusal_reaches_the_page():
    client, operator, _ = make_client()
    operator.refuse = "the planner did not replan: planning is paused"
    answer = client.post("/api/replan", json={"dry_run": True})
    assert answer.status_code == 503
    assert answer.json() == {"error": "the planner did not replan: planning is paused"}


@IN_PROCESS_SERVER
@pytest.mark.parametrize(
    ("body", "kwargs", "status"),
    [
        ("{}", {"headers": {"Content-Type": "text/plain"}}, 415),
        ("not json", {"headers": {"Content-Type": "application/json"}}, 400),
        ("[1]", {"headers": {"Content-Type": "application/json"}}, 400),
        # json's own ValueError and RecursionError: a 500 and a traceback, once
        ('{"a": ' + "1" * 5000 + "}", {"headers": {"Content-Type": "application/json"}}, 400),
        ("[" * 100_000, {"headers": {"Content-Type": "application/json"}}, 400),
    ],
    ids=["not declared JSON", "not JSON", "not an object", "5000 digits", "nested deep"],
)
def test_actions_are_json_objects(body, kwargs, status):
    client, operator, _ = make_client()
    assert client.post("/api/hold", content=body, **kwargs).status_code == status
    assert operator.requests == []


@IN_PROCESS_SERVER
@pytest.mark.parametrize(
    ("body", "error"),
    [
        ({"dry_run": "false"}, "dry_run: true or false"),
        ({"commit": "not an id!"}, "commit: String should match pattern"),
    ],
    ids=["dry-run-string", "bad-commit"],
)
def test_a_bad_replan_field_is_one_line_naming_it(body, error):
    client, operator, _ = make_client()
    answer = client.post("/api/replan", json=body)
    assert answer.status_code == 400
    assert answer.json()["error"].startswith(error)
    assert "\n" not in answer.json()["error"]
    assert operator.requests == []


@IN_PROCESS_SERVER
def test_an_unknown_action_is_refused():
    client, operator, _ = make_client()
    assert client.post("/api/launch", json={}).status_code == 400
    assert operator.requests == []


@pytest.mark.io
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_the_console_stops_on_ctrl_c_and_sigterm_with_exit_0(signum):
    # uvicorn raises the signal again after its shutdown: the console exited 130 or 143.
    command = [sys.executable, "-m", "mission_planner", "console", "--http", "127.0.0.1:0"]
    console = subprocess.Popen(
        [*command, "--connect", "tcp/127.0.0.1:9"], stderr=subprocess.PIPE, text=True
    )
    try:
        while "console at http://127.0.0.1:" not in (line := console.stderr.readline()):
            assert line, "the console ended before it served"
        console.send_signal(signum)
        _, err = console.communicate(timeout=30)
    finally:
        console.kill()
    assert console.returncode == 0, err
    assert "Traceback" not in err
