"""Interop: our client against MAVSDK's MissionRawServer (the `mavsdk` wheel's C++ core) acting as
the vehicle, over UDP on 127.0.0.1.

MAVSDK as an autopilot heartbeats as MAV_TYPE_GENERIC / MAV_AUTOPILOT_GENERIC, once it has heard
from us (it serves a udpin:// port and answers whoever sent), so our client gets no ArduPilot
placeholder and the server receives exactly the items sent. It needs no heartbeat from us before
MISSION_COUNT; our transport sends one anyway, as a ground station does.
"""

from __future__ import annotations

import contextlib
import math
import queue
import socket
from collections.abc import Iterator

import pytest
from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk, log_subscribe
from mavsdk.plugins.mission_raw_server import MissionRawServer, MissionRawServerResult
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink import ConnectionTransport, MissionClient
from protocol.missions import MissionItem, deg_to_e7
from tests.support.missions import fence, mission
from tests.support.net import free_port

pytestmark = pytest.mark.interop

WAIT_S = 10.0


def quiet_below_warnings(level, message, file, line) -> bool:
    return level < 3  # True: MAVSDK does not print it (debug and info)


@contextlib.contextmanager
def mavsdk_vehicle() -> Iterator[tuple[int, MissionRawServer, queue.Queue, queue.Queue]]:
    """A MAVSDK autopilot with a MissionRawServer on a free UDP port of 127.0.0.1; queues of the
    missions it received and of its clear-all events (MAVSDK's callbacks only put there)."""
    log_subscribe(quiet_below_warnings)
    port = free_port(socket.SOCK_DGRAM)
    vehicle = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
    try:
        assert vehicle.add_any_connection(f"udpin://127.0.0.1:{port}") == ConnectionResult.SUCCESS
        server = MissionRawServer(vehicle.server_component())
        missions: queue.Queue = queue.Queue()
        clears: queue.Queue = queue.Queue()
        server.subscribe_incoming_mission(lambda result, plan, _: missions.put((result, plan)))
        server.subscribe_clear_all(lambda mission_type, _: clears.put(mission_type))
        yield port, server, missions, clears
    finally:
        vehicle.destroy()


def varied_mission() -> list[MissionItem]:
    """Slot items plus items that exercise every field: odd frames, params, negative lat/lon."""
    return [
        *mission(3),
        MissionItem(
            command=mavlink.MAV_CMD_DO_CHANGE_SPEED,
            x=0,
            y=0,
            frame=mavlink.MAV_FRAME_MISSION,
            param1=1.0,
            param2=1.75,
            param3=-1.0,
        ),
        MissionItem(
            command=mavlink.MAV_CMD_NAV_WAYPOINT,
            x=deg_to_e7(-33.8568123),
            y=deg_to_e7(-151.2152967),
            z=12.25,
            frame=mavlink.MAV_FRAME_GLOBAL,
            param1=3.5,
            param2=0.4,
            param4=math.nan,
            autocontinue=False,
        ),
        MissionItem(
            command=mavlink.MAV_CMD_NAV_LOITER_TIME,
            x=deg_to_e7(89.9999999),
            y=deg_to_e7(179.9999999),
            param1=30.0,
            param3=-7.5,
        ),
    ]


def same_float32(sent: float, received: float) -> bool:
    if math.isnan(sent):
        return math.isnan(received)
    return math.isclose(sent, received, rel_tol=1e-6, abs_tol=1e-6)


def assert_received(sent: list[MissionItem], received: list) -> None:
    assert len(received) == len(sent)
    for seq, (item, got) in enumerate(zip(sent, received, strict=True)):
        assert got.seq == seq
        assert (got.x, got.y) == (item.x, item.y), f"item {seq}: lat/lon to 1e-7 degree"
        assert (got.command, got.frame, got.mission_type) == (
            item.command,
            item.frame,
            item.mission_type,
        ), f"item {seq}"
        assert bool(got.autocontinue) == item.autocontinue, f"item {seq}"
        for name in ("param1", "param2", "param3", "param4", "z"):
            assert same_float32(getattr(item, name), getattr(got, name)), f"item {seq}: {name}"


@pytest.mark.parametrize(
    ("items", "mission_type"),
    [(varied_mission(), 0), (fence(5), 1), (fence(3, mission_type=2), 2)],
    ids=["mission", "fence", "rally"],
)
def test_mavsdk_receives_exactly_what_we_upload(items, mission_type):
    with (
        mavsdk_vehicle() as (port, _server, missions, _clears),
        ConnectionTransport(f"udpout:127.0.0.1:{port}") as transport,
    ):
        client = MissionClient(transport.link(1), 1)

        outcome = client.upload(items, mission_type=mission_type)
        result, plan = missions.get(timeout=WAIT_S)

    assert outcome.ok, outcome
    assert result == MissionRawServerResult.SUCCESS
    assert client.state.autopilot == mavlink.MAV_AUTOPILOT_GENERIC
    assert_received(items, plan.mission_items)


def test_what_mavsdk_holds_downloads_back_identical():
    items = varied_mission()
    with (
        mavsdk_vehicle() as (port, _server, missions, _clears),
        ConnectionTransport(f"udpout:127.0.0.1:{port}") as transport,
    ):
        client = MissionClient(transport.link(1), 1)

        outcome = client.upload(items, verify=True)
        downloaded = client.download()
        missions.get(timeout=WAIT_S)

    assert outcome.ok, outcome
    assert outcome.detail == f"vessel accepted {len(items)} items and holds them"
    assert downloaded.ok, downloaded
    assert all(a.same_as(b) for a, b in zip(items, downloaded.items, strict=True))


def test_mavsdk_clears_on_our_clear_all():
    with (
        mavsdk_vehicle() as (port, _server, missions, clears),
        ConnectionTransport(f"udpout:127.0.0.1:{port}") as transport,
    ):
        client = MissionClient(transport.link(1), 1)
        assert client.upload(mission(2)).ok
        missions.get(timeout=WAIT_S)

        outcome = client.clear()
        cleared = clears.get(timeout=WAIT_S)
        after = client.download()

    assert outcome.ok, outcome
    assert cleared == mavlink.MAV_MISSION_TYPE_MISSION
    assert after.ok
    assert after.items == ()
