"""The daemon's threads: each catches, counts and logs what it cannot handle and goes on; one that
dies anyway is reported at once, so that the daemon exits (non-zero) instead of staying up and
useless.

:class:`ThreadHealth` names every thread. A thread's loop wraps each unit of work in
``health.guard(name)``: an exception there is counted against the thread, logged (the first of a
kind at once, then that kind at most once a minute per thread) and swallowed. ``health.thread(name,
target)`` makes a thread whose death (an exception out of ``target``, or ``target`` returning
before :meth:`ThreadHealth.stopping`) calls ``on_death``; ``watch`` adds threads made elsewhere
(MAVLink readers and pumps), checked by :meth:`dead`.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from protocol.messages import ThreadStatus

__all__ = ["ThreadHealth"]

log = logging.getLogger("auvloc.planner")

_LOG_INTERVAL_S = 60.0


@dataclass
class _Entry:
    thread: threading.Thread | None = None
    errors: int = 0
    last_error: str | None = None
    logged_at: dict[str, float] = field(default_factory=dict)  # by the exception's type name
    died: str | None = None


class ThreadHealth:
    """Every thread of one daemon, by name (see the module docstring)."""

    def __init__(self, on_death: Callable[[str, str], None] = lambda name, why: None) -> None:
        self._on_death = on_death
        self._lock = threading.Lock()
        self._entries: dict[str, _Entry] = {}
        self._stopping = False

    def thread(self, name: str, target: Callable[[], None]) -> threading.Thread:
        """A daemon thread called ``name`` running ``target``, its death reported."""

        def run() -> None:
            try:
                target()
            except BaseException as exc:
                self._died(name, f"{type(exc).__name__}: {exc}", exc)
                return
            if not self._stopping:
                self._died(name, "its loop ended")

        made = threading.Thread(target=run, name=name, daemon=True)
        self.watch(name, made)
        return made

    def watch(self, name: str, thread: threading.Thread) -> None:
        """Show ``thread`` (made elsewhere) in :meth:`statuses` and check it in :meth:`dead`."""
        with self._lock:
            self._entries.setdefault(name, _Entry()).thread = thread

    @contextlib.contextmanager
    def guard(self, name: str) -> Iterator[None]:
        """Count, log and swallow an Exception raised in the block, against thread ``name``."""
        try:
            yield
        except Exception as exc:
            self.fault(name, exc)

    def fault(self, name: str, exc: BaseException) -> None:
        """Count one fault of thread ``name``, and log it: the first of its kind (its exception's
        type) at once, the same kind again at most once a minute (a new kind is never hidden
        behind a stream of an old one)."""
        now = time.monotonic()
        kind = type(exc).__name__
        with self._lock:
            entry = self._entries.setdefault(name, _Entry())
            entry.errors += 1
            entry.last_error = f"{kind}: {exc}"[:300]
            due = now - entry.logged_at.get(kind, -float("inf")) >= _LOG_INTERVAL_S
            if due:
                entry.logged_at[kind] = now
            errors = entry.errors
        if due:
            log.error(
                "%s: %s (carrying on; %d fault(s) so far)",
                name,
                entry.last_error,
                errors,
                exc_info=exc,
            )

    def stopping(self) -> None:
        """From now on a thread that ends is not a death (shutdown)."""
        self._stopping = True

    def dead(self) -> list[str]:
        """Names of the threads that are no longer alive, though the daemon is not stopping."""
        if self._stopping:
            return []
        with self._lock:
            return [
                name
                for name, entry in self._entries.items()
                if entry.thread is not None
                and entry.thread.ident is not None
                and not entry.thread.is_alive()
            ]

    def statuses(self) -> list[ThreadStatus]:
        """Each thread: alive, faults caught, the last one."""
        with self._lock:
            return [
                ThreadStatus(
                    name=name,
                    alive=entry.thread is not None and entry.thread.is_alive(),
                    errors=entry.errors,
                    last_error=entry.died or entry.last_error,
                )
                for name, entry in self._entries.items()
            ]

    def _died(self, name: str, why: str, exc: BaseException | None = None) -> None:
        with self._lock:
            self._entries.setdefault(name, _Entry()).died = f"died: {why}"[:300]
        log.critical("thread %s died: %s", name, why, exc_info=exc)
        self._on_death(name, why)
