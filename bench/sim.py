"""Simulator speed: 10 vessels x 10 AUVs, 1 Hz pings, 1000 simulated seconds at --speed max.

Two runs of scenarios/fleet-10x10.toml, same seed:
- baseline: the world alone (sim.world.World.step in a loop: vessels, autopilots, acoustics, EKFs;
  no MAVLink, no zenoh);
- the command: `mission-sim run scenarios/fleet-10x10.toml --speed max --duration 1000` as a
  process, wall time from start to exit (start-up included): its 10 MAVLink UDP endpoints open
  (no ground station attached), MAVLink over zenoh for all 10 vessels (every telemetry frame
  framed and published), ranges, estimates, truth and clock published on zenoh; this process
  subscribes to everything under the namespace and counts what arrives.
Prints both, the command's speed-up over real time, and its ratio to the baseline.

    python bench/sim.py
"""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

# Run as a script, this file's directory comes first on sys.path, and "sim" would import this file
# instead of the simulator package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import zenoh  # noqa: E402

from protocol.scenario import load_scenario  # noqa: E402
from protocol.zenoh_config import zenoh_config  # noqa: E402
from sim.world import World  # noqa: E402

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "fleet-10x10.toml"
DURATION_S = 1000.0
TARGET_WALL_S = 10.0


def free_tcp_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def baseline() -> tuple[float, int, int]:
    """Wall seconds of the bare world, and how many ranges and estimates it made."""
    world = World(load_scenario(SCENARIO))
    ranges = estimates = 0
    started = time.perf_counter()
    while world.time_s < DURATION_S - 1e-9:
        tick = world.step(time.monotonic())
        ranges += len(tick.ranges)
        estimates += len(tick.estimates)
    return time.perf_counter() - started, ranges, estimates


def command() -> tuple[float, Counter[str], str]:
    """Wall seconds of `mission-sim run`, the samples received per kind, its status line."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    counts: Counter[str] = Counter()
    lock = threading.Lock()

    def count(sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).split("/")
        kind = "mavlink_raw/out" if parts[-2] == "mavlink_raw" else parts[1]
        with lock:
            counts[kind] += 1

    executable = Path(sys.executable).parent / "mission-sim"
    with zenoh.open(zenoh_config(listen=[endpoint])) as session:
        subscriber = session.declare_subscriber("auvloc/**", count)
        started = time.perf_counter()
        result = subprocess.run(
            [
                str(executable),
                "run",
                str(SCENARIO),
                "--speed",
                "max",
                "--duration",
                str(DURATION_S),
                "--connect",
                endpoint,
            ],
            capture_output=True,
            text=True,
            check=True,
        )
        wall = time.perf_counter() - started
        subscriber.undeclare()
    status = " ".join(result.stderr.split())
    return wall, counts, status


def main() -> None:
    scenario = load_scenario(SCENARIO)
    print(
        f"simulator bench: {len(scenario.vessels)} vessels x {len(scenario.targets)} targets, "
        f"pings every {scenario.sim.ping_interval:g} s, {DURATION_S:g} sim s at --speed max"
    )
    base_s, ranges, estimates = baseline()
    print(
        f"  baseline (World.step alone, no I/O)      : {base_s:7.2f} s wall  "
        f"({ranges} ranges, {estimates} estimates)"
    )
    run_s, counts, status = command()
    print(
        f"  mission-sim run (UDP endpoints, MAVLink over zenoh, zenoh publishing, start-up): "
        f"{run_s:7.2f} s wall"
    )
    received = ", ".join(f"{kind} {n}" for kind, n in sorted(counts.items()))
    print(f"    received on zenoh by this process: {received}")
    print(f"    its last status line: {status}")
    verdict = "under" if run_s < TARGET_WALL_S else "OVER"
    print(
        f"  speed-up over real time: x{DURATION_S / run_s:.0f}; ratio to baseline: "
        f"{run_s / base_s:.2f}; {verdict} the {TARGET_WALL_S:g} s target"
    )


if __name__ == "__main__":
    main()
