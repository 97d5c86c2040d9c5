"""The console's app in-process on a free loopback port (no daemon, no bus), for the browser
tests that fold into its model what the daemon and the simulator would publish."""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

import uvicorn

from mission_planner.console.model import ConsoleModel
from mission_planner.console.server import Operator, console_app
from tests.support.net import free_port, wait_for


class NoDaemon:
    """An operator side that no test here asks."""

    def replan(self, request, *, timeout_s=30.0):
        raise AssertionError("not asked in this test")

    def control(self, control, request):
        raise AssertionError("not asked in this test")


@contextlib.contextmanager
def serving(model: ConsoleModel, operator: Operator | None = None) -> Iterator[str]:
    """The console's app over ``model`` served until the block ends; yields the page's URL."""
    port = free_port()
    server = uvicorn.Server(
        uvicorn.Config(
            console_app(model, operator or NoDaemon()),
            host="127.0.0.1",
            port=port,
            log_level="error",
        )
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        assert wait_for(lambda: server.started, timeout_s=10.0)
        yield f"http://127.0.0.1:{port}/"
    finally:
        server.should_exit = True
        thread.join(10.0)
