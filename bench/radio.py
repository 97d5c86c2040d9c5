"""Mission round trips over an emulated telemetry radio: our client beside MAVSDK's MissionRaw.

The vehicle is the simulator's boat (`mission-sim run`, one ArduPilot-like vessel at real-time
speed, streaming its telemetry: HEARTBEAT, SYS_STATUS, GLOBAL_POSITION_INT at 2 Hz,
MISSION_CURRENT), behind tests/support/radio.py's RadioLink: 57.6 kbit/s and 40 ms each way, the
given loss on each direction. A round trip is an upload of 50 items (ArduPilot's home placeholder
in front: 51 on the wire) and a download of them, the download compared item by item with what
went out; it succeeds when both calls succeed and every item came back.

Each ground station gets its own radio link (the same seeds, so the same loss pattern per frame
number), discovers the vehicle (not timed), then runs its round trips back to back. Ours:
mission_planner.mavlink.MissionClient (upload, then download); theirs: MAVSDK 4's
mission_raw.MissionRaw (upload_mission, then download_mission; its C++ core). Prints each round
trip, then per ground station and loss the successes, the median and the spread of the successful
round trips, and our median over MAVSDK's (target: <= 0.7 at 5 % loss; 20 of 20 of ours at 10 %).

    python bench/radio.py [--trips 10] [--trips-lossier 20]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository, for tests.*
os.environ.setdefault("MAVLINK20", "1")

import tomli_w  # noqa: E402
from mavsdk import ComponentType, Configuration, Mavsdk, log_subscribe  # noqa: E402
from mavsdk.plugins import mission_raw  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from mission_planner.mavlink import ConnectionTransport, MissionClient  # noqa: E402
from mission_planner.mavlink.items import first_difference, with_home_placeholder  # noqa: E402
from protocol.missions import MissionItem, item_from_message, slot_mission  # noqa: E402
from protocol.vocabulary import LinkState  # noqa: E402
from tests.support.mavsdk_items import as_mavsdk  # noqa: E402
from tests.support.net import free_port  # noqa: E402
from tests.support.radio import RadioLink  # noqa: E402

N_ITEMS = 50
BANDWIDTH_BPS = 57_600.0
DELAY_S = 0.04
LOSS = 0.05
LOSSIER = 0.10
TARGET_RATIO = 0.7
WAIT_S = 30.0
PAUSE_S = 1.0  # between round trips: the vehicle's last answers drain
SYSID = 1


def slot_items() -> list[MissionItem]:
    """25 slots, a waypoint and a loiter each, 10 m apart: 50 items."""
    return [item for k in range(N_ITEMS // 2) for item in slot_mission(47.0 + k * 1e-4, 8.0)]


@contextlib.contextmanager
def simulated_vessel() -> Iterator[int]:
    """`mission-sim run` with one vessel on a free UDP port of 127.0.0.1; yields the port."""
    port = free_port(socket.SOCK_DGRAM)
    scenario = {
        "datum": {"lat": 47.0, "lon": 8.0},
        "targets": [{"id": "auv1", "east": 0.0, "north": 0.0, "depth": 50.0}],
        "vessels": [
            {
                "id": "asv1",
                "sysid": SYSID,
                "east": -10.0,
                "north": -80.0,
                "mavlink": f"udpin:127.0.0.1:{port}",
            }
        ],
    }
    with tempfile.TemporaryDirectory() as scratch:
        path = Path(scratch) / "radio.toml"
        path.write_bytes(tomli_w.dumps(scenario).encode())
        command = [
            str(Path(sys.executable).parent / "mission-sim"),
            "run",
            str(path),
            "--listen",
            f"tcp/127.0.0.1:{free_port()}",
        ]
        log = (Path(scratch) / "sim.log").open("wb")
        process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=log)
        try:
            yield port
        finally:
            process.send_signal(signal.SIGINT)
            try:
                process.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
            log.close()


RoundTrip = Callable[[], str | None]
"""One upload and download: None when it succeeded, else why not."""


@contextlib.contextmanager
def ours(port: int) -> Iterator[RoundTrip]:
    items = slot_items()
    with ConnectionTransport(f"udpout:127.0.0.1:{port}") as transport:
        client = MissionClient(transport.link(SYSID), SYSID)
        deadline = time.monotonic() + WAIT_S
        while client.poll(0.1).link_status(time.monotonic()) is not LinkState.ONLINE:
            if time.monotonic() > deadline:
                raise SystemExit("ours: no heartbeat from the vessel over the radio")

        def round_trip() -> str | None:
            uploaded = client.upload(items)
            if not uploaded.ok:
                return f"upload: {uploaded}"
            downloaded = client.download()
            if not downloaded.ok:
                return f"download: {downloaded}"
            return first_difference(uploaded.items, downloaded.items, ardupilot=True)

        yield round_trip


@contextlib.contextmanager
def mavsdk(port: int) -> Iterator[RoundTrip]:
    wire = with_home_placeholder(slot_items(), autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    theirs = as_mavsdk(wire)
    ground = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        ground.add_any_connection(f"udpout://127.0.0.1:{port}")
        autopilot = ground.first_autopilot(WAIT_S)
        if autopilot is None:
            raise SystemExit("MAVSDK: no autopilot over the radio")
        client = mission_raw.MissionRaw(autopilot)

        def round_trip() -> str | None:
            try:
                client.upload_mission(theirs)
            except mission_raw.MissionRawError as exc:
                return f"upload: {exc.result.name}"
            try:
                downloaded = client.download_mission()
            except mission_raw.MissionRawError as exc:
                return f"download: {exc.result.name}"
            return first_difference(
                wire, [item_from_message(i) for i in downloaded], ardupilot=True
            )

        yield round_trip
    finally:
        ground.destroy()


def run(
    name: str,
    station: Callable[[int], contextlib.AbstractContextManager[RoundTrip]],
    vessel_port: int,
    loss: float,
    trips: int,
) -> tuple[list[float], list[str]]:
    """Seconds of each successful round trip, and why the others failed."""
    times, failures = [], []
    with (
        RadioLink(
            vessel_port, bandwidth_bps=BANDWIDTH_BPS, delay_s=DELAY_S, loss=loss, seed=17
        ) as radio,
        station(radio.port) as round_trip,
    ):
        for trip in range(trips):
            time.sleep(PAUSE_S)
            started = time.perf_counter()
            problem = round_trip()
            elapsed = time.perf_counter() - started
            if problem is None:
                times.append(elapsed)
            else:
                failures.append(problem)
            verdict = "ok" if problem is None else f"FAILED: {problem}"
            print(f"  {name:6} loss {loss:4.0%} trip {trip + 1:2}: {elapsed:6.2f} s  {verdict}")
        up, down = radio.up.counts, radio.down.counts
        print(
            f"  {name:6} loss {loss:4.0%} radio: up {up.frames} frames ({up.lost} lost, "
            f"{up.overflowed} overflowed), down {down.frames} frames ({down.lost} lost, "
            f"{down.overflowed} overflowed)"
        )
    return times, failures


def summary(name: str, loss: float, times: list[float], failures: list[str]) -> str:
    attempts = len(times) + len(failures)
    if not times:
        return f"  {name:6} loss {loss:4.0%}: 0 of {attempts} succeeded"
    return (
        f"  {name:6} loss {loss:4.0%}: {len(times)} of {attempts} succeeded; median "
        f"{statistics.median(times):6.2f} s, {min(times):.2f}-{max(times):.2f} s"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trips", type=int, default=10, help="round trips per station at 5 %%")
    parser.add_argument(
        "--trips-lossier", type=int, default=20, help="round trips of ours at 10 %% loss"
    )
    parser.add_argument(
        "--trips-lossier-mavsdk", type=int, default=5, help="round trips of MAVSDK's at 10 %%"
    )
    options = parser.parse_args()
    log_subscribe(lambda level, message, file, line: level < 3)  # MAVSDK: warnings and up only
    print(
        f"radio bench: {N_ITEMS} items up and down over {BANDWIDTH_BPS / 1000:g} kbit/s, "
        f"{DELAY_S * 1000:g} ms each way, to the simulator's boat; load average "
        f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} cores"
    )
    results = {}
    with simulated_vessel() as vessel_port:
        plan = [
            ("MAVSDK", mavsdk, LOSS, options.trips),
            ("ours", ours, LOSS, options.trips),
            ("MAVSDK", mavsdk, LOSSIER, options.trips_lossier_mavsdk),
            ("ours", ours, LOSSIER, options.trips_lossier),
        ]
        for name, station, loss, trips in plan:
            if trips > 0:
                results[name, loss] = run(name, station, vessel_port, loss, trips)
    for (name, loss), (times, failures) in results.items():
        print(summary(name, loss, times, failures))
    ours_times, _ = results.get(("ours", LOSS), ([], []))
    theirs_times, _ = results.get(("MAVSDK", LOSS), ([], []))
    if ours_times and theirs_times:
        ratio = statistics.median(ours_times) / statistics.median(theirs_times)
        print(
            f"  ratio ours / MAVSDK at {LOSS:.0%} loss (medians of the successful round trips): "
            f"{ratio:.2f}   {'OK' if ratio <= TARGET_RATIO else 'MISSED'} "
            f"(target: <= {TARGET_RATIO})"
        )
    lossier = results.get(("ours", LOSSIER))
    if lossier is not None:
        succeeded, attempts = len(lossier[0]), len(lossier[0]) + len(lossier[1])
        print(
            f"  ours at {LOSSIER:.0%} loss: {succeeded} of {attempts} round trips succeeded   "
            f"{'OK' if succeeded == attempts else 'MISSED'} (target: all)"
        )


if __name__ == "__main__":
    main()
