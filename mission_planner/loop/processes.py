"""The closed loop's files, endpoints and child processes: `mission-sim run` and
`mission-planner serve` on loopback.

The simulator's embedded zenoh session listens on a free port, the daemon and the demo connect to
it (and the demo to the daemon's own endpoint), and every vessel speaks MAVLink over UDP (vessels
without a ``mavlink`` endpoint in the scenario get a free port). The scenario and the planner
config are built as their models and written by the one writer of those files
(:func:`protocol.scenario.write_toml`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from mission_planner.service.config import PlannerConfig, parse_config
from protocol.scenario import Scenario, ZenohTable, write_toml

__all__ = [
    "DemoError",
    "LoopFiles",
    "LoopProcesses",
    "free_port",
    "planner_connection",
    "write_loop_files",
]

LOOPBACK = "127.0.0.1"


class DemoError(RuntimeError):
    """The loop did not run as it should; the message says where to look."""


class DemoInputError(DemoError):
    """The loop cannot run as asked (a duration too short for it): nothing was started."""


def free_ports(count: int, kind: int = socket.SOCK_STREAM) -> list[int]:
    """``count`` different ports of 127.0.0.1 that were free a moment ago (TCP by default, or
    socket.SOCK_DGRAM). The probes stay bound until all are chosen: one at a time, the system
    can hand out the same port twice (two vessels of one run were given one)."""
    with contextlib.ExitStack() as stack:
        probes = [stack.enter_context(socket.socket(socket.AF_INET, kind)) for _ in range(count)]
        for probe in probes:
            probe.bind((LOOPBACK, 0))
        return [int(probe.getsockname()[1]) for probe in probes]


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port of 127.0.0.1 that was free a moment ago (TCP by default, or socket.SOCK_DGRAM)."""
    return free_ports(1, kind)[0]


def planner_connection(sim_endpoint: str) -> str:
    """The planner's side of a vessel's MAVLink endpoint in the simulator (udpin -> udpout,
    tcpin -> tcp)."""
    kind, _, address = sim_endpoint.partition(":")
    sides = {"udpin": "udpout", "tcpin": "tcp"}
    if kind not in sides:
        raise DemoError(f"vessel endpoint {sim_endpoint!r}: the demo needs udpin: or tcpin:")
    return f"{sides[kind]}:{address}"


@dataclass(frozen=True)
class LoopFiles:
    """What a closed-loop run needs on disk, and the endpoints it uses."""

    scenario: Path
    planner_config: Path
    plan_log: Path
    sim_endpoint: str
    demo_endpoint: str


def _fresh_plan_log(path: Path) -> Path:
    """``path`` for a new plan log: an earlier run's there (a --work-dir used again) is kept,
    renamed after its last change, so that this run's daemon does not resume that run's plan
    for vessels that start again from the beginning."""
    if path.exists():
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(path.stat().st_mtime))
        kept = path.with_name(f"{path.stem}-{stamp}{path.suffix}")
        copy = 1
        while kept.exists():  # two earlier runs that ended within one second: keep both
            copy += 1
            kept = path.with_name(f"{path.stem}-{stamp}-{copy}{path.suffix}")
        for suffix in ("", "-wal", "-shm"):  # SQLite's WAL files go with their database
            old = Path(f"{path}{suffix}")
            if old.exists():
                old.rename(Path(f"{kept}{suffix}"))
    return path


def write_loop_files(
    scenario: Scenario,
    work_dir: Path,
    *,
    policy: dict[str, object] | None = None,
    connections: dict[str, str] | None = None,
) -> LoopFiles:
    """The simulator's scenario (every vessel with a MAVLink endpoint) and the daemon's config.

    ``policy`` overrides keys of the daemon's [policy]; ``connections`` replaces the planner's
    side of some vessels' links (a proxy in between).
    """
    ports = iter(free_ports(len(scenario.vessels), socket.SOCK_DGRAM))
    vessels = [
        vessel
        if vessel.mavlink is not None
        else vessel.model_copy(update={"mavlink": f"udpin:{LOOPBACK}:{next(ports)}"})
        for vessel in scenario.vessels
    ]
    endpoints = {vessel.id: str(vessel.mavlink) for vessel in vessels}
    sim_endpoint, planner_endpoint, demo_endpoint = (
        f"tcp/{LOOPBACK}:{port}" for port in free_ports(3)
    )
    namespace = scenario.zenoh.namespace
    work_dir.mkdir(parents=True, exist_ok=True)
    run_scenario = write_toml(
        scenario.model_copy(
            update={"vessels": vessels, "zenoh": ZenohTable(mode="peer", namespace=namespace)}
        ),
        work_dir / "scenario.toml",
    )
    plan_log = _fresh_plan_log(work_dir / "planner.sqlite")
    config = _planner_config(
        scenario,
        endpoints,
        plan_log,
        # The daemon starts last: it connects to the peers already up, so that nothing it
        # publishes is missed (peers do not relay for each other).
        connect=[sim_endpoint, demo_endpoint],
        listen=[planner_endpoint],
        policy=policy or {},
        connections=connections or {},
    )
    planner_config = write_toml(config, work_dir / "planner.toml")
    return LoopFiles(run_scenario, planner_config, plan_log, sim_endpoint, demo_endpoint)


def _planner_config(
    scenario: Scenario,
    endpoints: dict[str, str],
    plan_log: Path,
    *,
    connect: list[str],
    listen: list[str],
    policy: dict[str, object],
    connections: dict[str, str],
) -> PlannerConfig:
    """The daemon's config for the loop: the scenario's datum, noise, planner, tracker (its
    pings and EKF), targets and vessels, each vessel reached at its simulator endpoint (or its entry in ``connections``)."""
    return parse_config(
        {
            "datum": scenario.datum.model_dump(),
            "noise": scenario.noise.model_dump(),
            "planner": scenario.planner.model_dump(exclude_none=True),
            "zenoh": {
                "mode": "peer",
                "namespace": scenario.zenoh.namespace,
                "connect": connect,
                "listen": listen,
            },
            "policy": {"replan_threshold": 0.1, "min_interval_s": 30.0, **policy},
            "tracker": {
                "ping_interval": scenario.sim.ping_interval,
                "process_noise": scenario.ekf.process_noise,
            },
            "execution": {"backoff_initial_s": 0.5, "backoff_max_s": 5.0},
            "log": {"plan_log": str(plan_log.resolve())},
            "targets": [{"id": t.id, "weight": t.weight} for t in scenario.targets],
            "vessels": [
                {
                    "id": v.id,
                    "sysid": v.sysid,
                    "compid": v.compid,
                    "max_speed": v.max_speed,
                    "loiter_radius": v.loiter_radius,
                    "connection": connections.get(v.id, planner_connection(endpoints[v.id])),
                    **({"signing_key": v.signing_key} if v.signing_key else {}),
                }
                for v in scenario.vessels
            ],
        },
        source="the demo's planner config",
    )


class LoopProcesses:
    """The simulator, the daemon and the operator console as child processes, each logging to a
    file of ``work_dir``; all stopped (SIGTERM, then a bounded wait) when the block ends."""

    def __init__(
        self,
        files: LoopFiles,
        work_dir: Path,
        *,
        speed: str,
        duration_s: float,
        waits: Sequence[tuple[float, str]] = (),
    ) -> None:
        self.files = files
        self.work_dir = work_dir
        self._speed = speed
        self._duration_s = duration_s
        self._waits = list(waits)
        self.sim: subprocess.Popen[bytes] | None = None
        self.planner: subprocess.Popen[bytes] | None = None
        self.console: subprocess.Popen[bytes] | None = None
        self._console_port: int | None = None
        self._logs: list[IO[bytes]] = []

    def _spawn(self, name: str, arguments: list[str]) -> subprocess.Popen[bytes]:
        log = (self.work_dir / f"{name}.log").open("ab")
        self._logs.append(log)
        return subprocess.Popen(
            [sys.executable, "-m", *arguments],
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )

    def start_sim(self) -> subprocess.Popen[bytes]:
        """`mission-sim run` on the loop's scenario, listening on the loop's zenoh endpoint,
        keeping to real time from each of ``waits`` (sim time, liveliness key) until that token
        is alive."""
        arguments = ["sim", "run", str(self.files.scenario), "--speed", self._speed]
        arguments += ["--duration", str(self._duration_s), "--listen", self.files.sim_endpoint]
        for at_s, key in self._waits:
            arguments += ["--wait-for", f"{at_s:g}:{key}"]
        self.sim = self._spawn("sim", arguments)
        return self.sim

    def start_planner(self) -> subprocess.Popen[bytes]:
        """`mission-planner serve` on the loop's config."""
        self.planner = self._spawn(
            "planner", ["mission_planner", "serve", "--config", str(self.files.planner_config)]
        )
        return self.planner

    def start_console(self, port: int) -> str:
        """`mission-planner console` on 127.0.0.1:``port``, a zenoh client of the simulator's
        peer; the page's URL."""
        self.console = self._spawn(
            "console",
            [
                "mission_planner",
                "console",
                "--connect",
                self.files.sim_endpoint,
                "--http",
                f"{LOOPBACK}:{port}",
            ],
        )
        self._console_port = port
        return f"http://{LOOPBACK}:{port}/"

    def console_serves(self) -> bool:
        """Whether the console started by :meth:`start_console` accepts connections yet (it
        takes a second or more to start: its URL given earlier is a "connection refused")."""
        if self._console_port is None:
            return False
        try:
            with socket.create_connection((LOOPBACK, self._console_port), timeout=0.5):
                return True
        except OSError:
            return False

    def log(self, name: str) -> str:
        """The last lines a child wrote, for error messages."""
        path = self.work_dir / f"{name}.log"
        return (
            "\n".join(path.read_text(errors="replace").splitlines()[-15:]) if path.exists() else ""
        )

    def check(self) -> None:
        """DemoError if a child ended with an error."""
        for name, process in (
            ("sim", self.sim),
            ("planner", self.planner),
            ("console", self.console),
        ):
            if process is not None and process.poll() not in (None, 0):
                raise DemoError(f"{name} exited with {process.returncode}:\n{self.log(name)}")

    def __enter__(self) -> LoopProcesses:
        return self

    def __exit__(self, *exc_info: object) -> None:
        for process in (self.console, self.planner, self.sim):
            if process is not None and process.poll() is None:
                process.send_signal(signal.SIGTERM)
        for process in (self.console, self.planner, self.sim):
            if process is None:
                continue
            try:
                process.wait(30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(10)
        for log in self._logs:
            log.close()
