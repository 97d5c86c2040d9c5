"""Simulator speed: 10 vessels x 10 AUVs, 1 Hz pings, 1000 simulated seconds at --speed max.

Two runs of the built-in fleet-10x10 (protocol/scenarios/fleet-10x10.toml), same seed:
- baseline: the world alone (sim.world.World.step in a loop: vessels, autopilots, acoustics, EKFs;
  no MAVLink, no zenoh);
- the command, twice: `mission-sim run fleet-10x10 --speed max --duration 1000`
  as a process, with its 10 MAVLink UDP endpoints open (no ground station attached), MAVLink over
  zenoh for all 10 vessels, ranges, estimates, truth and clock published on zenoh. This process
  listens as a planner would (estimates and clock: the ranges, the truth and the MAVLink over
  zenoh, which nobody subscribes to, are then neither built nor put), then to everything under the
  namespace (every telemetry frame framed and published, every range, all the truth), and counts
  what arrives. Timed from start to exit (start-up included) and between the first and the last
  clock sample (the run itself).
Prints each (medians and spreads of ROUNDS runs), the speed-up over real time, and the ratio to
the baseline (target: under 2 s from start to exit). The machine's load average is printed too:
the timings are only as good as the machine is quiet.

    python bench/sim.py [--rounds 3]
"""

from __future__ import annotations

import argparse
import os
import resource
import socket
import statistics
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

from protocol import keys  # noqa: E402
from protocol.messages import SimClock, decode  # noqa: E402
from protocol.scenario import load_scenario  # noqa: E402
from protocol.scenarios import scenario_dir  # noqa: E402
from protocol.zenoh_config import zenoh_config  # noqa: E402
from sim.world import World  # noqa: E402

SCENARIO = scenario_dir() / "fleet-10x10.toml"
DURATION_S = 1000.0
TARGET_WALL_S = 2.0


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


def command(keys: list[str]) -> tuple[float, tuple[float, float], Counter[str], float]:
    """`mission-sim run` with this process subscribed to ``keys``: wall seconds from start to exit;
    (sim s, wall s) between the first and the last clock sample; samples per kind; the CPU seconds
    the process used (less moved by a shared machine's load than its wall time)."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    counts: Counter[str] = Counter()
    clocks: list[tuple[float, float]] = []
    lock = threading.Lock()

    def count(sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).split("/")
        kind = "mavlink_raw/out" if parts[-2] == "mavlink_raw" else parts[1]
        with lock:
            counts[kind] += 1
            if parts[-1] == "clock":
                clocks.append((decode(SimClock, sample.payload.to_bytes()).time, time.monotonic()))

    executable = Path(sys.executable).parent / "mission-sim"
    with zenoh.open(zenoh_config(listen=[endpoint])) as session:
        subscribers = [session.declare_subscriber(key, count) for key in keys]
        started = time.perf_counter()
        cpu = resource.getrusage(resource.RUSAGE_CHILDREN)
        subprocess.run(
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
        used = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu_s = used.ru_utime + used.ru_stime - cpu.ru_utime - cpu.ru_stime
        for subscriber in subscribers:
            subscriber.undeclare()
    (first_sim, first_wall), (last_sim, last_wall) = clocks[0], clocks[-1]
    return wall, (last_sim - first_sim, last_wall - first_wall), counts, cpu_s


def spread(times: list[float]) -> str:
    return f"median {statistics.median(times):5.2f} s ({min(times):.2f}-{max(times):.2f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    rounds = parser.parse_args().rounds
    scenario = load_scenario(SCENARIO)
    print(
        f"simulator bench: {len(scenario.vessels)} vessels x {len(scenario.targets)} targets, "
        f"pings every {scenario.sim.ping_interval:g} s, {DURATION_S:g} sim s at --speed max; "
        f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores"
    )
    bare = [baseline() for _ in range(rounds)]
    base_s = statistics.median(b[0] for b in bare)
    print(
        f"  baseline, World.step alone (no MAVLink, no zenoh): {spread([b[0] for b in bare])} "
        f"wall ({bare[0][1]} ranges, {bare[0][2]} estimates)"
    )
    listeners = {
        "a planner listening (estimates, clock)": [
            keys.target_estimates_all("auvloc"),
            keys.sim_clock("auvloc"),
        ],
        "a listener to everything (auvloc/**)": ["auvloc/**"],
    }
    for name, subscribed in listeners.items():
        runs = [command(subscribed) for _ in range(rounds)]
        walls = [run[0] for run in runs]
        _, (ticking_sim_s, ticking_s), counts, _ = runs[-1]
        cpu = statistics.median(run[3] for run in runs)
        received = ", ".join(f"{kind} {n}" for kind, n in sorted(counts.items()))
        median = statistics.median(walls)
        verdict = "OK" if median < TARGET_WALL_S else "MISSED"
        print(
            f"  mission-sim run, {name}: {spread(walls)} from start to exit "
            f"(x{DURATION_S / median:.0f} real time, {median / base_s:.2f} x baseline)   "
            f"{verdict} (target: < {TARGET_WALL_S:g} s); {cpu:.2f} CPU s (median); the last run: "
            f"{ticking_sim_s:.0f} sim s "
            f"in {ticking_s:.2f} s between its first and last clock; received: {received}"
        )
    print(f"  load average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
