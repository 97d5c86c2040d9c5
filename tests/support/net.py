"""Loopback ports and bounded waits for tests that need a peer."""

from __future__ import annotations

import time
from collections.abc import Callable

from mission_planner.loop.processes import LOOPBACK, free_port, free_ports

__all__ = ["LOOPBACK", "free_port", "free_ports", "wait_for"]


def wait_for(condition: Callable[[], bool], timeout_s: float = 20.0, poll_s: float = 0.01) -> bool:
    """Poll ``condition`` until it holds (True) or ``timeout_s`` has passed (False)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(poll_s)
    return condition()
