"""`mission-planner serve`: the daemon's process, from a config to a running node and back.

Opens the zenoh session (the config's [zenoh] table, endpoints from the command line replacing
its own), a MAVLink port per vessel, the plan log, the daemon and its node; runs until ``stop`` is
set (SIGTERM, SIGINT); then stops planning, lets every transfer in flight finish and be logged,
and closes everything in the reverse order.
"""

from __future__ import annotations

import json
import logging
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import zenoh

from mission_planner.mavlink import Transport
from mission_planner.service.config import PlannerConfig
from mission_planner.service.daemon import PlannerDaemon
from mission_planner.service.mavlink_port import open_ports
from mission_planner.service.mavlink_targets import MavlinkTarget, open_target_sources
from mission_planner.service.node import PlannerNode
from mission_planner.service.planlog import PlanLog
from protocol.messages import FormationPlan
from protocol.zenoh_config import zenoh_config

__all__ = ["JsonLinesFormatter", "configure_logging", "serve"]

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


def configure_logging(format_name: str, level: str) -> None:
    """Log lines on stderr: readable text, or JSON lines."""
    handler = logging.StreamHandler(sys.stderr)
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
    """
    conf = zenoh_config(
        mode=config.zenoh.mode,
        listen=list(listen) if listen else config.zenoh.listen,
        connect=list(connect) if connect else config.zenoh.connect,
        config_file=zenoh_config_file or config.zenoh.config_file,
    )
    with zenoh.open(conf) as session:
        ports, transports = open_ports(config, session)
        planlog = PlanLog(config.log.plan_log)
        nodes: list[PlannerNode] = []

        def publish(plan: FormationPlan) -> None:
            for node in nodes:
                node.publish_plan(plan)

        daemon = PlannerDaemon(config, ports, planlog, publish_plan=publish)
        targets: list[MavlinkTarget] = []
        target_transports: list[Transport] = []
        try:
            targets, target_transports = open_target_sources(
                config,
                session,
                daemon.ingest_estimate,
                daemon.rejected.reject,
                shared=transports,
            )
            with PlannerNode(session, daemon, namespace=config.zenoh.namespace) as node:
                nodes.append(node)
                daemon.start()
                log.info(
                    "planner up: %d vessels, %d targets, namespace %s, plan log %s",
                    len(config.vessels),
                    len(config.targets),
                    config.zenoh.namespace,
                    config.log.plan_log,
                )
                while not stop.wait(0.5):
                    pass
                log.info("shutting down: finishing the transfers in flight")
                started = time.monotonic()
                daemon.stop(config.execution.upload_timeout_s * 2.0)
                log.info("stopped in %.1f s", time.monotonic() - started)
        finally:
            for target in targets:
                target.close()
            for port in ports.values():
                port.close()
            for transport in [*target_transports, *transports.values()]:
                transport.close()
            planlog.close()
