"""Mission upload speed: our client beside MAVSDK's own MissionRaw client, in the same run.

One MAVSDK autopilot (MissionRawServer) on two UDP ports of 127.0.0.1, one per ground station (on
one udpin port MAVSDK sends every message to every remote, so that each ground station would also
parse the other's transfer); the two upload the same 100 items to it, in turn: MAVSDK 4 as a
ground station (mavsdk.plugins.mission_raw, its C++ core) and our MissionClient over a pymavlink
connection. Both have discovered the vehicle
before the clock starts (MAVSDK: first_autopilot; ours: its first heartbeat), so that what is
timed is the transfer, MISSION_COUNT to MISSION_ACK. One untimed warm-up upload each, then
ROUNDS timed rounds, each one of theirs then one of ours; prints each round, the medians and their
ratio (target: ours no slower than 1.5x MAVSDK's).

    python bench/upload.py
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository, for tests.*
os.environ.setdefault("MAVLINK20", "1")

from mavsdk import ComponentType, Configuration, Mavsdk, log_subscribe
from mavsdk.plugins import mission_raw
from mavsdk.plugins.mission_raw_server import MissionRawServer, MissionRawServerResult

from mission_planner.mavlink import ConnectionTransport, MissionClient
from protocol.missions import MissionItem, slot_mission
from protocol.vocabulary import LinkState
from tests.support.mavsdk_items import as_mavsdk

N_ITEMS = 100
ROUNDS = 41  # the development VM is shared: enough rounds for a steady median
TARGET_RATIO = 1.5
WAIT_S = 10.0
# Uploads back to back for more than about 50 ms slow down by half on the 2-vCPU development VM
# (both clients; the CPU budget of the VM, it seems, not anything in the process): a pause
# before each one starts every round from the same state.
PAUSE_S = 0.25


def items_to_upload() -> list[MissionItem]:
    """50 slots: a waypoint and a loiter each, 10 m apart."""
    return [item for k in range(N_ITEMS // 2) for item in slot_mission(47.0 + k * 1e-4, 8.0)]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class Received:
    """The server's incoming missions, counted (MAVSDK calls back on its own thread)."""

    def __init__(self) -> None:
        self.count = 0
        self.failures: list[str] = []
        self._changed = threading.Condition()

    def __call__(self, result, plan, _user_data) -> None:
        with self._changed:
            if result != MissionRawServerResult.SUCCESS or len(plan.mission_items) != N_ITEMS:
                self.failures.append(f"{result.name}, {len(plan.mission_items)} items")
            self.count += 1
            self._changed.notify_all()

    def wait_for(self, count: int) -> None:
        with self._changed:
            if not self._changed.wait_for(lambda: self.count >= count, timeout=WAIT_S):
                raise SystemExit(f"the server saw {self.count} uploads, expected {count}")


def main() -> None:
    argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    ).parse_args()
    log_subscribe(lambda level, message, file, line: level < 3)  # MAVSDK: warnings and up only
    their_port, our_port = free_udp_port(), free_udp_port()
    vehicle = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
    ground = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        vehicle.add_any_connection(f"udpin://127.0.0.1:{their_port}")
        vehicle.add_any_connection(f"udpin://127.0.0.1:{our_port}")
        received = Received()
        server = MissionRawServer(vehicle.server_component())
        server.subscribe_incoming_mission(received)

        ground.add_any_connection(f"udpout://127.0.0.1:{their_port}")
        autopilot = ground.first_autopilot(WAIT_S)
        if autopilot is None:
            raise SystemExit("MAVSDK's ground station found no autopilot")
        theirs = mission_raw.MissionRaw(autopilot)

        items = items_to_upload()
        their_items = as_mavsdk(items)
        ours_s, mavsdk_s = [], []
        with ConnectionTransport(f"udpout:127.0.0.1:{our_port}") as transport:
            client = MissionClient(transport.link(1), 1)
            deadline = time.monotonic() + WAIT_S
            while client.poll(0.1).link_status(time.monotonic()) is not LinkState.ONLINE:
                if time.monotonic() > deadline:
                    raise SystemExit("no heartbeat from MAVSDK's autopilot")

            print(
                f"upload bench: {N_ITEMS} items over UDP loopback to MAVSDK's MissionRawServer "
                f"(load average {os.getloadavg()[0]:.2f})"
            )
            theirs.upload_mission(their_items)  # warm-up of both, not timed
            received.wait_for(1)
            if not client.upload(items).ok:
                raise SystemExit("our warm-up upload failed")
            received.wait_for(2)
            for round_number in range(2, ROUNDS + 2):
                time.sleep(PAUSE_S)
                started = time.perf_counter()
                theirs.upload_mission(their_items)
                mavsdk_s.append(time.perf_counter() - started)
                received.wait_for(2 * round_number - 1)

                time.sleep(PAUSE_S)
                started = time.perf_counter()
                outcome = client.upload(items)
                ours_s.append(time.perf_counter() - started)
                if not outcome.ok:
                    raise SystemExit(f"our upload failed: {outcome}")
                received.wait_for(2 * round_number)
                print(
                    f"  round {round_number - 1}: MAVSDK {mavsdk_s[-1] * 1e3:7.1f} ms   "
                    f"ours {ours_s[-1] * 1e3:7.1f} ms"
                )
        if received.failures:
            raise SystemExit(f"the server received bad uploads: {received.failures}")
    finally:
        ground.destroy()
        vehicle.destroy()

    ours, baseline = statistics.median(ours_s), statistics.median(mavsdk_s)
    ratio = ours / baseline
    print(f"  MAVSDK MissionRaw (median of {ROUNDS}): {baseline * 1e3:7.1f} ms")
    print(f"  ours              (median of {ROUNDS}): {ours * 1e3:7.1f} ms")
    print(
        f"  ratio ours / MAVSDK: {ratio:.2f}   "
        f"{'OK' if ratio <= TARGET_RATIO else 'MISSED'} (target: <= {TARGET_RATIO})"
    )


if __name__ == "__main__":
    main()
