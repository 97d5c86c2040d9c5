"""`mission-planner serve`: the daemon's process, from a config to a running node and back.

Takes the plan log (one daemon per log), opens the zenoh session (the config's [zenoh] table,
endpoints from the command line replacing its own), makes sure no other daemon in the namespace
commands the same vessels (asked at start-up, then heard for :data:`RIVAL_WATCH_S` before the
daemon plans, and for as long as it runs), opens a MAVLink port per vessel, the daemon and its node; runs until
``stop`` is set (SIGTERM, SIGINT) or one of its threads dies; then stops planning, lets every
transfer in flight finish and be logged, and closes everything in the reverse order.
"""

from __future__ import annotations

import contextlib
import json
import logging
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TextIO

import zenoh

from mission_planner.service.config import PlannerConfig
from mission_planner.service.daemon import PlannerDaemon
from mission_planner.service.health import ThreadHealth
from mission_planner.service.mavlink_port import open_ports
from mission_planner.service.mavlink_targets import open_target_sources
from mission_planner.service.node import PlannerNode, rival_text
from mission_planner.service.planlog import PlanLog, PlanLogError
from protocol import keys
from protocol.console import FAILED
from protocol.messages import DecodeError, FormationPlan, PlannerStatus, decode
from protocol.zenoh_config import reached_nobody, session_endpoints, zenoh_config

__all__ = ["RIVAL_WATCH_S", "DaemonError", "JsonLinesFormatter", "configure_logging", "serve"]

RIVAL_WATCH_S = 2.0
"""Seconds a daemon listens to other daemons' statuses (each publishes one a second) before it
plans: a rival that the start-up query missed is heard before this one commands anything."""

log = logging.getLogger("auvloc.planner")


class JsonLinesFormatter(logging.Formatter):
    """One JSON object per log line: time (UNIX s), level, logger, message (and exception)."""

    def format(self, record: logging.LogRecord) -> str:
        document = {
            "time": record.created,
            "level": record.levelname.lower(),
            "logger": record.name,
            "message": record.getMessage(),
        }
        if record.exc_info:
            document["exception"] = self.formatException(record.exc_info)
        return json.dumps(document)


class _StderrHandler(logging.StreamHandler[TextIO]):
    """A StreamHandler on whatever ``sys.stderr`` is when a record is written, not the one of its
    set-up: a thread that outlives a redirection of stderr (a command run in-process) logs to
    the stderr restored after it, not to a closed stream."""

    @property
    def stream(self) -> TextIO:
        return sys.stderr

    @stream.setter
    def stream(self, _stream: TextIO) -> None:
        pass


def configure_logging(format_name: str, level: str) -> None:
    """Log lines on stderr: readable text, or JSON lines."""
    handler = _StderrHandler()
    if format_name == "json":
        handler.setFormatter(JsonLinesFormatter())
    else:
        handler.setFormatter(
            logging.Formatter("%(asctime)s %(levelname)-7s %(name)s: %(message)s", "%H:%M:%S")
        )
    root = logging.getLogger("auvloc")
    root.handlers[:] = [handler]
    root.setLevel(level.upper())
    root.propagate = False


class DaemonError(RuntimeError):
    """Why the daemon did not start, or stopped on its own, in one line; ``code`` the exit code
    (1: the job failed, 2: bad input)."""

    def __init__(self, message: str, code: int = FAILED) -> None:
        super().__init__(message)
        self.code = code


def _another_daemon(session: zenoh.Session, config: PlannerConfig) -> str | None:
    """Who else commands any of our vessels in our namespace (their status says), or None."""
    ours = {vessel.id for vessel in config.vessels}
    for reply in session.get(keys.planner_status(config.zenoh.namespace), timeout=1.0):
        if reply.ok is None:
            continue
        try:
            status = decode(PlannerStatus, reply.ok.payload.to_bytes())
        except DecodeError:
            continue
        shared = sorted(ours & {vessel.vessel for vessel in status.vessels})
        if shared:
            return rival_text(shared, status)
    return None


def _start(daemon: PlannerDaemon) -> None:
    """Start ``daemon`` (DaemonError: its plan log's last plan is unreadable)."""
    try:
        daemon.start()
    except PlanLogError as exc:
        raise DaemonError(str(exc), exc.code) from None


def _run(
    daemon: PlannerDaemon,
    config: PlannerConfig,
    stop: threading.Event,
    health: ThreadHealth,
    on_death: Callable[[str, str], None],
) -> None:
    """Watch the started ``daemon``'s threads until ``stop``, then stop it."""
    log.info(
        "planner up: %d vessels, %d targets, namespace %s, plan log %s",
        len(config.vessels),
        len(config.targets),
        config.zenoh.namespace,
        config.log.plan_log,
    )
    while not stop.wait(0.5):
        for name in health.dead():
            on_death(name, "it is no longer running")
    log.info("shutting down: finishing the transfers in flight")
    started = time.monotonic()
    daemon.stop(config.execution.upload_timeout_s * 2.0)
    log.info("stopped in %.1f s", time.monotonic() - started)


def serve(
    config: PlannerConfig,
    stop: threading.Event,
    *,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    zenoh_config_file: str | Path | None = None,
) -> None:
    """Run the planner daemon until ``stop`` is set (see the module docstring).

    ``listen``, ``connect`` and ``zenoh_config_file`` replace the config's [zenoh] settings.
    Raises ZenohConfigError for a bad zenoh config, and DaemonError when the plan log is held or
    unusable, another daemon commands the same vessels, or a thread of the daemon died (after a
    clean stop of the rest).
    """
    conf = zenoh_config(
        mode=config.zenoh.mode,
        listen=list(listen) if listen else config.zenoh.listen,
        connect=list(connect) if connect else config.zenoh.connect,
        config_file=zenoh_config_file or config.zenoh.config_file,
    )
    deaths: list[str] = []

    def on_death(name: str, why: str) -> None:
        deaths.append(f"thread {name} died: {why}")
        stop.set()

    health = ThreadHealth(on_death)
    previous_hook = threading.excepthook

    def unhandled(args: threading.ExceptHookArgs) -> None:
        previous_hook(args)
        name = args.thread.name if args.thread is not None else "?"
        on_death(name, f"{args.exc_type.__name__}: {args.exc_value}")

    try:
        planlog = PlanLog(config.log.plan_log)
    except PlanLogError as exc:
        raise DaemonError(str(exc), exc.code) from None
    started = False

    def let_go_of_the_log() -> None:
        # A daemon that never started (a rival, a port in use, stopped in the watch) leaves
        # nothing of the plan log it made: directories, database, lock.
        if started:
            planlog.close()
        else:
            planlog.discard()

    threading.excepthook = unhandled
    with contextlib.ExitStack() as stack:
        stack.callback(setattr, threading, "excepthook", previous_hook)
        stack.callback(let_go_of_the_log)
        session = stack.enter_context(zenoh.open(conf))
        endpoints = session_endpoints(conf)[2]
        if endpoints and reached_nobody(session):
            log.warning(
                "zenoh: reached none of %s: going on, and joining them when they come up",
                ", ".join(endpoints),
            )
        other = _another_daemon(session, config)
        if other is not None:
            raise DaemonError(other)
        ports, transports = open_ports(config, session)
        for transport in transports.values():
            stack.callback(transport.close)
            health.watch(f"mavlink-reader {transport.name}", transport.reader)
        for vessel_id, port in ports.items():
            stack.callback(port.close)
            health.watch(f"mavlink-{vessel_id}", port.pump)
        nodes: list[PlannerNode] = []

        def publish(plan: FormationPlan) -> None:
            for node in nodes:
                node.publish_plan(plan)

        daemon = PlannerDaemon(config, ports, planlog, publish_plan=publish, health=health)
        targets, target_transports = open_target_sources(
            config,
            session,
            daemon.ingest_estimate,
            daemon.rejected.reject,
            shared=transports,
        )
        for target_transport in target_transports:
            stack.callback(target_transport.close)
        for target in targets:
            stack.callback(target.close)
        rivals: list[str] = []

        def on_rival(message: str) -> None:
            rivals.append(message)
            stop.set()

        with PlannerNode(
            session, daemon, namespace=config.zenoh.namespace, on_rival=on_rival
        ) as node:
            nodes.append(node)
            # The start-up query can miss a daemon that zenoh's discovery had not reached yet;
            # its statuses, once a second, cannot be missed for this long: no plan before then.
            if not stop.wait(RIVAL_WATCH_S):
                _start(daemon)
                started = True
                _run(daemon, config, stop, health, on_death)
            else:  # stopped before it began: the node's threads end now by design
                health.stopping()
    if rivals:  # the cause, also of the node's threads that ended when it stopped
        raise DaemonError(f"{rivals[0]}; this one stopped")
    if deaths:
        raise DaemonError(f"{deaths[0]}; the daemon stopped")
