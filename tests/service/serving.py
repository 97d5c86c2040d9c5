"""A `mission-planner serve` process against scripted MAVLink vessels on loopback, for tests
and benches: its config, its start and its stop."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

from protocol.geo import Datum, enu2geodetic
from protocol.missions import deg_to_e7
from tests.support.hosts import free_port
from tests.support.vessel import ScriptedVessel

STARTS = {"asv1": (-20.0, -70.0), "asv2": (0.0, -80.0), "asv3": (20.0, -70.0)}
TARGETS = {"auv1": (-20.0, -20.0), "auv2": (10.0, -15.0), "auv3": (5.0, 25.0)}


def scripted_vessels() -> dict[str, ScriptedVessel]:
    """ArduPilot-like vessels at the paper-multi starts, heartbeat and position at 1 Hz."""
    vessels = {}
    for index, (vessel_id, (east, north)) in enumerate(STARTS.items()):
        lat, lon = enu2geodetic(east, north, Datum(47.0, 8.0))
        vessels[vessel_id] = ScriptedVessel(
            system_id=index + 1, position_e7=(deg_to_e7(float(lat)), deg_to_e7(float(lon)))
        )
    return vessels


def write_config(
    path: Path, ports: dict[str, int], endpoint: str, *, policy: str = "", planner: str = ""
) -> Path:
    vessels = "\n".join(
        f'[[vessels]]\nid = "{vessel}"\nsysid = {index + 1}\nconnection = "udpout:127.0.0.1:{port}"\n'
        for index, (vessel, port) in enumerate(ports.items())
    )
    targets = "\n".join(f'[[targets]]\nid = "{target}"\n' for target in TARGETS)
    path.write_text(
        f"""
[datum]
lat = 47.0
lon = 8.0

[planner]
starts = 4
{planner}

[zenoh]
listen = ["{endpoint}"]

[policy]
replan_threshold = 0.1
min_interval_s = 0.0
check_interval_s = 0.0
{policy}

[execution]
upload_timeout_s = 5.0
backoff_initial_s = 0.2
backoff_max_s = 1.0

[log]
plan_log = "plans.sqlite"

{targets}
{vessels}
"""
    )
    return path


def free_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"


@contextlib.contextmanager
def serving(config: Path, log_path: Path) -> Iterator[subprocess.Popen]:
    """`mission-planner serve --config CONFIG` until the block ends, then SIGTERM and wait."""
    with log_path.open("ab") as log:
        process = subprocess.Popen(
            [sys.executable, "-m", "mission_planner", "serve", "--config", str(config)],
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        try:
            yield process
        finally:
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
            try:
                process.wait(30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(10)
