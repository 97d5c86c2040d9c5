"""The planner daemon on the zenoh bus: the thin adapter between a session and PlannerDaemon.

- Estimates: a subscriber on ``{ns}/targets/*/estimate`` whose callback only copies the payload into
  a bounded queue (zenoh's rule: nothing blocks, nothing calls zenoh inside a callback); one ingest
  thread hands them to the daemon. A full queue counts as rejected input (cause ``overload``). The
  simulator's clock (``{ns}/sim/clock``) goes through the same queue, in order with the estimates:
  the daemon refuses estimates too far ahead of it.
- Queryables ``{ns}/planner/status`` and ``{ns}/planner/replan``: their callbacks queue the Query;
  one thread answers status, another replans (which may take a while), each on the queryable's
  concrete key, each Query released as soon as it is answered. ``{ns}/planner/pause``,
  ``.../resume`` and ``.../hold`` (ControlRequest -> ControlReply) share a third thread (a hold
  waits for every vessel's answer, within the upload timeout).
- Publications: every new FormationPlan on ``{ns}/planner/plan``, PlannerStatus on
  ``{ns}/planner/status`` once per ``status_period_s``; a liveliness token ``{ns}/alive/planner/{name}``.
- Other daemons' PlannerStatus publications, heard as they come (the status thread reads them):
  one that commands a vessel of ours and started first is a rival (:func:`rival`), and
  ``on_rival`` is told, once, so that this daemon stops. At start-up a peer may not yet reach
  the others (zenoh's discovery takes a moment): this catches what the first query missed.

Every thread is one of the daemon's ``health`` threads: a payload or query it cannot handle is
counted and logged, and the thread goes on with the next.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TypeVar

import zenoh

from mission_planner.service.daemon import PlannerDaemon
from protocol import keys
from protocol.messages import (
    ENCODING,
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

__all__ = ["REPLAN_TIMEOUT_S", "PlannerNode", "rival", "rival_text"]

Request = TypeVar("Request", bound=Message)

log = logging.getLogger("auvloc.planner.zenoh")

REPLAN_TIMEOUT_S = 20.0
_POLL_S = 0.1
_STATUSES_KEPT = 64  # other daemons' statuses waiting to be read (one a second each)
# Queries waiting for their thread: a flood beyond these is answered "overloaded" at once, not
# held open (each holds its asker waiting) and queued without bound.
_STATUS_QUERIES_KEPT = 256
_REQUESTS_KEPT = 32


def rival_text(shared: list[str], status: PlannerStatus) -> str:
    """What a daemon says when vessels ``shared`` are another daemon's (``status``)."""
    return (
        f"vessels {', '.join(shared)} are commanded by another planner daemon: process "
        f"{status.pid} on {status.host} (plan log {status.plan_log})"
    )


def rival(ours: PlannerStatus, theirs: PlannerStatus) -> str | None:
    """Why this daemon (``ours``) must stop for the one whose status is ``theirs``, or None:
    they share vessels and ``theirs`` started first (ties broken by host and process id; a
    daemon that does not say when it started counts as the first)."""
    if (theirs.pid, theirs.host, theirs.plan_log) == (ours.pid, ours.host, ours.plan_log):
        return None
    shared = sorted({v.vessel for v in ours.vessels} & {v.vessel for v in theirs.vessels})
    if not shared:
        return None
    if theirs.started_at is not None and _seniority(ours) < _seniority(theirs):
        return None  # this one came first: the other stops
    return rival_text(shared, theirs) + ", which started first"


def _seniority(status: PlannerStatus) -> tuple[float, str, int]:
    """Which of two daemons started first: the smaller."""
    return (status.started_at or 0.0, status.host or "", status.pid or 0)


class PlannerNode:
    """Serve ``daemon`` on ``session`` until :meth:`close`; use as a context manager.

    ``on_rival(message)`` is called (once, from the status thread) when another daemon that
    started first commands a vessel of ours (:func:`rival`)."""

    def __init__(
        self,
        session: zenoh.Session,
        daemon: PlannerDaemon,
        *,
        namespace: str,
        name: str = "planner",
        status_period_s: float = 1.0,
        inbox_capacity: int = 100_000,
        on_rival: Callable[[str], None] | None = None,
    ) -> None:
        self._session = session
        self._daemon = daemon
        self._namespace = namespace
        self._status_period_s = status_period_s
        self._stop = threading.Event()
        self._inbox: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=inbox_capacity)
        self._clock_key = keys.sim_clock(namespace)
        self._closing = threading.Lock()
        self._status_queries: queue.Queue[zenoh.Query] = queue.Queue(_STATUS_QUERIES_KEPT)
        self._replan_queries: queue.Queue[zenoh.Query] = queue.Queue(_REQUESTS_KEPT)
        self._control_queries: queue.Queue[tuple[str, zenoh.Query]] = queue.Queue(_REQUESTS_KEPT)
        self._encoding = zenoh.Encoding(ENCODING)
        self._plan_publisher = session.declare_publisher(keys.planner_plan(namespace))
        self._status_publisher = session.declare_publisher(keys.planner_status(namespace))
        self._on_rival = on_rival
        self._rival: str | None = None
        self._statuses: queue.Queue[bytes] = queue.Queue(maxsize=_STATUSES_KEPT)
        # Others' statuses only: this session's own would cost a status of ours every period.
        self._status_subscriber = session.declare_subscriber(
            keys.planner_status(namespace), self._on_status, allowed_origin=zenoh.Locality.REMOTE
        )
        self._subscriber = session.declare_subscriber(
            keys.target_estimates_all(namespace), self._on_estimate
        )
        self._clock_subscriber = session.declare_subscriber(self._clock_key, self._on_estimate)
        self._status_queryable = session.declare_queryable(
            keys.planner_status(namespace),
            functools.partial(self._enqueue, self._status_queries, "status"),
        )
        self._replan_queryable = session.declare_queryable(
            keys.planner_replan(namespace),
            functools.partial(self._enqueue, self._replan_queries, "replan"),
        )
        self._control_queryables = [
            session.declare_queryable(
                key(namespace),
                functools.partial(self._enqueue_control, control),
            )
            for control, key in (
                ("pause", keys.planner_pause),
                ("resume", keys.planner_resume),
                ("hold", keys.planner_hold),
            )
        ]
        self._token = session.liveliness().declare_token(keys.alive(namespace, "planner", name))
        health = daemon.health
        self._health = health
        self._threads = [
            health.thread("planner-ingest", self._ingest),
            health.thread("planner-status", self._serve_status),
            health.thread("planner-replan", self._serve_replans),
            health.thread("planner-control", self._serve_controls),
        ]
        for thread in self._threads:
            thread.start()

    def __enter__(self) -> PlannerNode:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _enqueue(self, pending: queue.Queue[zenoh.Query], what: str, query: zenoh.Query) -> None:
        try:
            pending.put_nowait(query)
        except queue.Full:
            self._overloaded(what, query)

    def _enqueue_control(self, control: str, query: zenoh.Query) -> None:
        try:
            self._control_queries.put_nowait((control, query))
        except queue.Full:
            self._overloaded(control, query)

    def _overloaded(self, what: str, query: zenoh.Query) -> None:
        self._daemon.rejected.reject("overload", f"{what} queries queued full; query refused")
        with query:
            query.reply_err(encode(ReplanError(error="the planner is overloaded: ask again")))

    def publish_plan(self, plan: FormationPlan) -> None:
        """Publish a new plan (called by the daemon's loop thread, never from a zenoh callback)."""
        self._plan_publisher.put(encode(plan), encoding=self._encoding)

    def close(self) -> None:
        """Stop the threads and undeclare everything (idempotent, from any thread)."""
        with self._closing:
            if self._stop.is_set():
                return
            self._stop.set()
        for thread in self._threads:
            thread.join(REPLAN_TIMEOUT_S + 5.0)
        for entity in (
            self._token,
            self._status_subscriber,
            self._subscriber,
            self._clock_subscriber,
            self._status_queryable,
            self._replan_queryable,
            self._plan_publisher,
            self._status_publisher,
        ):
            entity.undeclare()
        for queryable in self._control_queryables:
            queryable.undeclare()
        shutting_down = encode(ReplanError(error="the planner is shutting down"))
        for pending in (self._status_queries, self._replan_queries):
            while not pending.empty():
                with pending.get_nowait() as query:
                    query.reply_err(shutting_down)
        while not self._control_queries.empty():
            with self._control_queries.get_nowait()[1] as query:
                query.reply_err(shutting_down)

    # Callbacks: copy and queue, nothing else ---------------------------------------------------

    def _on_estimate(self, sample: zenoh.Sample) -> None:
        try:
            self._inbox.put_nowait((str(sample.key_expr), sample.payload.to_bytes()))
        except queue.Full:
            self._daemon.rejected.reject("overload", "estimate inbox full; payload dropped")

    def _on_status(self, sample: zenoh.Sample) -> None:
        with contextlib.suppress(queue.Full):  # a flood of statuses: the next ones will do
            self._statuses.put_nowait(sample.payload.to_bytes())

    # Threads -----------------------------------------------------------------------------------

    def _ingest(self) -> None:
        while not self._stop.is_set():
            try:
                key, payload = self._inbox.get(timeout=_POLL_S)
            except queue.Empty:
                continue
            with self._health.guard("planner-ingest"):
                if key == self._clock_key:
                    self._daemon.ingest_clock(payload)
                else:
                    self._daemon.ingest_estimate(key, payload)

    @contextmanager
    def _next_query(
        self, pending: queue.Queue[zenoh.Query], timeout_s: float
    ) -> Iterator[zenoh.Query | None]:
        try:
            query = pending.get(timeout=timeout_s)
        except queue.Empty:
            yield None
            return
        with query:
            yield query

    def _serve_status(self) -> None:
        key = keys.planner_status(self._namespace)
        next_publication = time.monotonic()
        while not self._stop.is_set():
            wait_s = min(_POLL_S, max(next_publication - time.monotonic(), 0.0))
            with (
                self._health.guard("planner-status"),
                self._next_query(self._status_queries, wait_s) as query,
            ):
                if query is not None:
                    query.reply(key, encode(self._daemon.status()), encoding=self._encoding)
            if time.monotonic() >= next_publication:
                next_publication = time.monotonic() + self._status_period_s
                with self._health.guard("planner-status"):
                    self._status_publisher.put(
                        encode(self._daemon.status()), encoding=self._encoding
                    )
            with self._health.guard("planner-status"):
                self._check_rivals()

    def _check_rivals(self) -> None:
        """Read the statuses heard; tell ``on_rival`` of the first daemon this one yields to."""
        ours: PlannerStatus | None = None
        while not self._statuses.empty():
            payload = self._statuses.get_nowait()
            if self._rival is not None:
                continue
            try:
                theirs = decode(PlannerStatus, payload)
            except DecodeError:
                continue  # a stranger's payload: the status queryable's answers are ours
            ours = ours or self._daemon.status()
            self._rival = rival(ours, theirs)
            if self._rival is not None:
                log.error("%s: stopping", self._rival)
                if self._on_rival is not None:
                    self._on_rival(self._rival)

    def _serve_replans(self) -> None:
        while not self._stop.is_set():
            with (
                self._health.guard("planner-replan"),
                self._next_query(self._replan_queries, _POLL_S) as query,
            ):
                if query is not None:
                    self._answer_replan(query)

    def _request(self, query: zenoh.Query, model: type[Request], what: str) -> Request | None:
        """The ``model`` a query carries (its defaults when it carries nothing); None, counted
        and answered with the reason, when it does not decode."""
        try:
            raw = b"" if query.payload is None else query.payload.to_bytes()
            return decode(model, raw) if raw else model()
        except DecodeError as exc:
            self._daemon.rejected.reject(exc.cause, f"{what} request: {exc.detail}")
            query.reply_err(encode(ReplanError(error=f"bad {what} request: {exc}"[:1000])))
            return None

    def _answer_replan(self, query: zenoh.Query) -> None:
        request = self._request(query, ReplanRequest, "replan")
        if request is None:
            return
        answer = self._daemon.request_replan(request, timeout_s=REPLAN_TIMEOUT_S)
        if isinstance(answer, ReplanError):
            query.reply_err(encode(answer), encoding=self._encoding)
        else:
            query.reply(
                keys.planner_replan(self._namespace), encode(answer), encoding=self._encoding
            )

    def _serve_controls(self) -> None:
        while not self._stop.is_set():
            try:
                control, query = self._control_queries.get(timeout=_POLL_S)
            except queue.Empty:
                continue
            with self._health.guard("planner-control"), query:
                self._answer_control(control, query)

    def _answer_control(self, control: str, query: zenoh.Query) -> None:
        request = self._request(query, ControlRequest, control)
        if request is None:
            return
        act = {"pause": self._daemon.pause, "resume": self._daemon.resume}.get(
            control, self._daemon.hold
        )
        answer = act(request.reason)
        if isinstance(answer, ReplanError):
            query.reply_err(encode(answer), encoding=self._encoding)
        else:
            query.reply(str(query.key_expr), encode(answer), encoding=self._encoding)
