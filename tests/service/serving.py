"""A `mission-planner serve` process against scripted MAVLink vessels on loopback, for tests
and benches: its config, its start and its stop, and the estimate flood of issue 6."""

from __future__ import annotations

import contextlib
import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import zenoh

from mission_planner.service.bus import ask_replan, ask_status
from mission_planner.service.config import parse_config
from protocol.geo import Datum, enu2geodetic
from protocol.messages import ReplanRequest
from protocol.missions import deg_to_e7
from protocol.scenario import write_toml
from protocol.zenoh_config import zenoh_config
from tests.service.fakes import estimate_payload
from tests.support.hosts import UdpVessel
from tests.support.net import free_port, wait_for
from tests.support.vessel import ScriptedVessel

ROOT = Path(__file__).resolve().parents[2]

STARTS = {"asv1": (-20.0, -70.0), "asv2": (0.0, -80.0), "asv3": (20.0, -70.0)}
TARGETS = {"auv1": (-20.0, -20.0), "auv2": (10.0, -15.0), "auv3": (5.0, 25.0)}


def scripted_vessels(kind: type[ScriptedVessel] = ScriptedVessel) -> dict[str, ScriptedVessel]:
    """ArduPilot-like vessels at the paper-multi starts, heartbeat and position at 1 Hz."""
    vessels = {}
    for index, (vessel_id, (east, north)) in enumerate(STARTS.items()):
        lat, lon = enu2geodetic(east, north, Datum(47.0, 8.0))
        vessels[vessel_id] = kind(
            system_id=index + 1, position_e7=(deg_to_e7(float(lat)), deg_to_e7(float(lon)))
        )
    return vessels


POLICY = {"replan_threshold": 0.1, "min_interval_s": 0.0, "check_interval_s": 0.0}


def write_config(
    path: Path,
    ports: dict[str, int],
    endpoint: str,
    *,
    policy: dict[str, float] | None = None,
    starts: int = 4,
    area: list[list[float]] | None = None,
    limits: dict[str, float] | None = None,
    connect: list[str] | None = None,
    targets: dict[str, dict[str, object]] | None = None,
    plan_log: str = "plans.sqlite",
) -> Path:
    """A planner config for the scripted vessels on ``ports``, listening on ``endpoint`` (and
    connecting to ``connect``), ``targets`` giving some targets more keys, its plan log at
    ``plan_log`` (beside the config): built as the config model and written by the one writer
    of config files."""
    planner: dict[str, object] = {"starts": starts}
    if area is not None:
        planner["area"] = area
    config = parse_config(
        {
            "datum": {"lat": 47.0, "lon": 8.0},
            "planner": planner,
            "zenoh": {"listen": [endpoint], "connect": connect or []},
            "policy": {**POLICY, **(policy or {})},
            "limits": limits or {},
            "execution": {"upload_timeout_s": 5.0, "backoff_initial_s": 0.2, "backoff_max_s": 1.0},
            "log": {"plan_log": plan_log},
            "targets": [{"id": target, **(targets or {}).get(target, {})} for target in TARGETS],
            "vessels": [
                {"id": vessel, "sysid": index + 1, "connection": f"udpout:127.0.0.1:{port}"}
                for index, (vessel, port) in enumerate(ports.items())
            ],
        },
        source=str(path),
    )
    return write_toml(config, path)


def free_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"


class TimedVessel(ScriptedVessel):
    """A ScriptedVessel that notes when (time.monotonic()) it accepted each upload."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__(**kwargs)
        self.accepted_at: list[float] = []

    def on_item(self, gcs: tuple[int, int], msg: object, now: float) -> list:
        out = super().on_item(gcs, msg, now)
        if len(self.accepted_at) < self.uploads_accepted:
            self.accepted_at.append(time.monotonic())
        return out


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


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError("no VmRSS")


def flood(tmp_path, *, rate=10_000, seconds=10.0):
    """Run the flood against a serving daemon; the measurements, for the test and the bench."""
    vessels = scripted_vessels()
    endpoint = free_endpoint()
    with contextlib.ExitStack() as stack:
        hosts = {v: stack.enter_context(UdpVessel(vessel)) for v, vessel in vessels.items()}
        config = write_config(
            tmp_path / "planner.toml",
            {v: h.port for v, h in hosts.items()},
            endpoint,
            policy={"replan_threshold": 1000.0},  # hold the fleet still: the flood is the test
        )
        with (
            serving(config, tmp_path / "serve.log") as process,
            zenoh.open(zenoh_config(mode="peer", connect=[endpoint])) as session,
        ):

            def planned():
                assert process.poll() is None, (tmp_path / "serve.log").read_text()
                for target, (east, north) in TARGETS.items():
                    session.put(*estimate_payload(target, east, north))
                return all(v.uploads_accepted == 1 for v in vessels.values())

            assert wait_for(planned, timeout_s=60.0, poll_s=0.2)
            before = ask_status(session, "auvloc").rejected
            rss_before = rss_mb(process.pid)
            publisher = stack.enter_context(
                subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "tests.service.flood_publisher",
                        endpoint,
                        "--rate",
                        str(rate),
                        "--seconds",
                        str(seconds),
                    ],
                    cwd=ROOT,
                    stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE,
                    text=True,
                )
            )
            latencies, rss_peak = [], rss_before
            with selectors.DefaultSelector() as reported:
                reported.register(publisher.stdout, selectors.EVENT_READ)
                while not reported.select(timeout=0.0):
                    assert publisher.poll() is None, "the flood publisher exited without a report"
                    started = time.monotonic()
                    ask_status(session, "auvloc", timeout_s=1.0)
                    latencies.append(time.monotonic() - started)
                    rss_peak = max(rss_peak, rss_mb(process.pid))
                    time.sleep(0.1)
            report = json.loads(publisher.stdout.readline())
            malformed = {cause: n for cause, n in report["sent"].items() if cause != "valid"}

            def counted():
                by_cause = ask_status(session, "auvloc").rejected.by_cause
                return all(
                    by_cause.get(c, 0) - before.by_cause.get(c, 0) == n
                    for c, n in malformed.items()
                )

            # The publisher's session stays open (its queue still draining) until this is done.
            assert wait_for(counted, timeout_s=30.0), (
                ask_status(session, "auvloc").rejected,
                malformed,
                (tmp_path / "serve.log").read_text()[-2000:],
            )
            publisher.stdin.close()
            assert publisher.wait(30) == 0
            rejected = ask_status(session, "auvloc").rejected
            plan = ask_replan(session, "auvloc", ReplanRequest(reason="after flood", dry_run=True))
            return {
                "report": report,
                "malformed": malformed,
                "rejected": rejected,
                "plan": plan,
                "latencies": latencies,
                "rss_before": rss_before,
                "rss_peak": rss_peak,
                "rss_after": rss_mb(process.pid),
            }
