"""Targets from MAVLink: an ArduSub-like vehicle's position and uncertainty as TargetEstimates.

The fixer's rules against scripted messages, then a scripted ArduSub-like pymavlink vehicle on UDP
loopback feeding a running daemon: estimates arrive where the vehicle is, the plan log holds the
covariance the vehicle reported, and what cannot be an estimate is counted by cause.
"""

from __future__ import annotations

import json
import math
import socket
import sqlite3
import threading

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.service.config import parse_config
from mission_planner.service.daemon import PlannerDaemon
from mission_planner.service.mavlink_targets import EstimateError, TargetFixer, open_target_sources
from mission_planner.service.planlog import PlanLog
from protocol.geo import enu2geodetic
from protocol.messages import TargetEstimate, decode
from tests.support.net import LOOPBACK, free_port, wait_for

from .fakes import DATUM, config_data, estimate_payload, fleet

NAN_21 = [math.nan] + [0.0] * 20


def position(east: float, north: float, depth_m: float, *, ve=0.0, vn=0.0):
    """GLOBAL_POSITION_INT as ArduSub sends it: degrees x 1e7, mm, cm/s (x north, y east)."""
    lat, lon = enu2geodetic(east, north, DATUM)
    return mavlink.MAVLink_global_position_int_message(
        1000, round(float(lat) * 1e7), round(float(lon) * 1e7), -round(depth_m * 1000),
        -round(depth_m * 1000), round(vn * 100), round(ve * 100), 0, 0,
    )  # fmt: skip


def odometry(north_var: float, east_var: float, cross: float, frame=mavlink.MAV_FRAME_LOCAL_NED):
    covariance = [0.0] * 21
    covariance[0], covariance[1], covariance[6] = north_var, cross, east_var  # x = north
    return mavlink.MAVLink_odometry_message(
        0, frame, mavlink.MAV_FRAME_BODY_FRD, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
        covariance, NAN_21,
    )  # fmt: skip


def gps(fix_type: int, h_acc_mm: int):
    return mavlink.MAVLink_gps_raw_int_message(0, fix_type, 0, 0, 0, 0, 0, 0, 0, 0, h_acc=h_acc_mm)


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def fixer(std_m=None):
    clock = Clock()
    return TargetFixer("auv1", DATUM, std_m=std_m, clock=clock), clock


def estimate_of(payload: bytes) -> TargetEstimate:
    return decode(TargetEstimate, payload)


def test_a_position_becomes_an_estimate_in_enu_with_depth_and_velocity():
    target, clock = fixer(std_m=2.0)
    estimate = estimate_of(target.fold(position(30.0, -10.0, 40.0, ve=0.5, vn=-0.25)))
    assert (estimate.east, estimate.north) == pytest.approx((30.0, -10.0), abs=0.02)
    assert estimate.depth == 40.0
    assert (estimate.ve, estimate.vn) == (0.5, -0.25)
    assert estimate.covariance == ((4.0, 0.0), (0.0, 4.0))
    assert estimate.time == clock.now


def test_odometry_covariance_comes_first_turned_from_ned_to_enu():
    target, _ = fixer(std_m=2.0)
    assert target.fold(gps(mavlink.GPS_FIX_TYPE_3D_FIX, 1500)) is None
    assert target.fold(odometry(north_var=4.0, east_var=1.0, cross=0.5)) is None
    estimate = estimate_of(target.fold(position(0.0, 0.0, 20.0)))
    assert estimate.covariance == ((1.0, 0.5), (0.5, 4.0))


def test_then_the_gps_accuracy_then_the_configured_std():
    target, clock = fixer(std_m=3.0)
    target.fold(odometry(math.nan, 1.0, 0.0))  # NaN first: unknown, as the spec says
    target.fold(odometry(2.0, 2.0, 0.0, frame=mavlink.MAV_FRAME_LOCAL_FRD))  # a frame we can't turn
    target.fold(gps(mavlink.GPS_FIX_TYPE_3D_FIX, 1500))
    assert estimate_of(target.fold(position(0.0, 0.0, 20.0))).covariance == (
        (2.25, 0.0),
        (0.0, 2.25),
    )
    clock.now += 6.0  # the GPS accuracy is too old now
    target.fold(gps(mavlink.GPS_FIX_TYPE_NO_FIX, 800))  # under water: no fix, no accuracy
    assert estimate_of(target.fold(position(0.0, 0.0, 20.0))).covariance == (
        (9.0, 0.0),
        (0.0, 9.0),
    )


def test_a_position_without_uncertainty_or_before_a_fix_is_refused_by_cause():
    target, _ = fixer(std_m=None)
    with pytest.raises(EstimateError) as caught:
        target.fold(position(0.0, 0.0, 20.0))
    assert caught.value.cause == "no_uncertainty"
    target.fold(odometry(1.0, 1.0, 0.0))
    with pytest.raises(EstimateError) as caught:
        target.fold(mavlink.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 0, 0, 0, 0))
    assert caught.value.cause == "no_position"


class ArduSubLike:
    """A scripted ArduSub-like vehicle: HEARTBEAT (submarine) at 1 Hz, GLOBAL_POSITION_INT,
    ODOMETRY and GPS_RAW_INT (no fix under water) at 20 Hz, to ``port`` on loopback, from
    ``sysid``; ``script`` returns the messages of each round (it may change as the test goes)."""

    def __init__(self, port: int, sysid: int, script) -> None:
        self.connection = mavutil.mavlink_connection(
            f"udpout:{LOOPBACK}:{port}", source_system=sysid, source_component=1
        )
        self.script = script
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        rounds = 0
        while not self._stop.wait(0.05):
            if rounds % 20 == 0:
                self.connection.mav.heartbeat_send(
                    mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 19, 4
                )
            for msg in self.script():
                self.connection.mav.send(msg)
            rounds += 1

    def __enter__(self) -> ArduSubLike:
        self._thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.connection.close()


@pytest.mark.io
def test_an_ardusub_like_vehicle_feeds_the_daemon_as_zenoh_estimates_do(tmp_path):
    port = free_port(socket.SOCK_DGRAM)
    data = config_data()
    data["targets"] = [
        {"id": "auv1", "mavlink": f"udpin:{LOOPBACK}:{port}", "sysid": 7},
        # on the same connection, with neither ODOMETRY nor a configured std: refused
        {"id": "auv2", "mavlink": f"udpin:{LOOPBACK}:{port}", "sysid": 8},
        {"id": "auv3", "mavlink": f"udpin:{LOOPBACK}:{port}", "sysid": 9, "std": 1.5},
    ]
    config = parse_config(data)
    planlog = PlanLog(tmp_path / "plans.sqlite")
    daemon = PlannerDaemon(config, fleet(), planlog)
    surfaced = threading.Event()

    def auv1():
        depth = -0.5 if surfaced.is_set() else 40.0  # surfaced: above home, no depth to plan at
        return [
            gps(mavlink.GPS_FIX_TYPE_NO_FIX, 0),
            odometry(north_var=0.09, east_var=0.04, cross=0.01),
            position(-20.0, -20.0, depth),
        ]

    readers, transports = open_target_sources(
        config, None, daemon.ingest_estimate, daemon.rejected.reject
    )
    try:
        daemon.start()
        with (
            ArduSubLike(port, 7, auv1),
            ArduSubLike(port, 8, lambda: [position(10.0, -15.0, 50.0)]),
            ArduSubLike(port, 9, lambda: [position(5.0, 25.0, 50.0, ve=1.5)]),
        ):
            assert wait_for(lambda: "no_uncertainty" in daemon.status().rejected.by_cause)
            assert daemon.status().plan is None  # auv2 has no estimate yet
            daemon.ingest_estimate(*estimate_payload("auv2", 10.0, -15.0))  # one from zenoh
            assert wait_for(lambda: daemon.status().plan is not None, timeout_s=30.0)
            targets = {t.target: t for t in daemon.status().targets}
            assert (targets["auv1"].east, targets["auv1"].north) == pytest.approx(
                (-20.0, -20.0), abs=0.02
            )
            assert (targets["auv3"].east, targets["auv3"].north) == pytest.approx(
                (5.0, 25.0), abs=0.1
            )
            surfaced.set()
            assert wait_for(lambda: daemon.status().rejected.by_cause.get("invalid", 0) > 0)
    finally:
        daemon.stop(5.0)
        for reader in readers:
            reader.close()
        for transport in transports:
            transport.close()
        planlog.close()
    assert len(transports) == 1  # the three targets share their connection
    with sqlite3.connect(tmp_path / "plans.sqlite") as db:
        (inputs,) = db.execute("SELECT inputs FROM plans ORDER BY rowid LIMIT 1").fetchone()
    estimates = {e["target"]: e for e in json.loads(inputs)["estimates"]}
    # ODOMETRY's float32 covariance, turned from NED to ENU
    assert estimates["auv1"]["covariance"] == [
        [pytest.approx(0.04), pytest.approx(0.01)],
        [pytest.approx(0.01), pytest.approx(0.09)],
    ]
    assert estimates["auv3"]["covariance"] == [[2.25, 0.0], [0.0, 2.25]]
    assert estimates["auv3"]["ve"] == 1.5


def test_a_target_cannot_take_a_vessels_system_id_on_its_connection():
    data = config_data()
    data["targets"][0].update(mavlink=data["vessels"][0]["connection"], sysid=1)
    with pytest.raises(ValueError, match="target auv1: sysid 1 is a vessel's on udpout:"):
        open_target_sources(parse_config(data), None, lambda *_: None, lambda *_: None)


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        ({"sysid": 7}, "sysid goes with mavlink or zenoh_prefix"),
        ({"mavlink": "udpin:127.0.0.1:14570"}, "sysid goes with mavlink or zenoh_prefix"),
        (
            {"mavlink": "udpin:127.0.0.1:14570", "zenoh_prefix": "rov", "sysid": 7},
            "give at most one of mavlink and zenoh_prefix",
        ),
        ({"std": 1.0}, "std is only used with mavlink or zenoh_prefix"),
        ({"zenoh_prefix": "rov", "sysid": 7, "std": -1.0}, "std: Input should be greater than 0"),
    ],
    ids=["sysid-alone", "no-sysid", "both-links", "std-alone", "negative-std"],
)
def test_a_bad_mavlink_target_entry_names_the_key(entry, message):
    data = config_data()
    data["targets"][0].update(entry)
    with pytest.raises(ValueError, match="targets") as caught:
        parse_config(data, source="planner.toml")
    assert message in str(caught.value)
