"""Geodesy, mission items and files, zenoh keys and messages: round trips and refusals.

The mission readers' refusals, against files as other tools write them: test_mission_files.py.
"""

import json
import math

import numpy as np
import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import keys
from protocol.geo import Datum, enu2geodetic, geodetic2enu, surface_enu2geodetic
from protocol.messages import (
    ControlRequest,
    DecodeError,
    FormationPlan,
    ReplanRequest,
    SlotAssignment,
    TargetEstimate,
    decode,
    encode,
)
from protocol.missions import (
    MissionItem,
    read_mission,
    read_qgc_plan,
    read_wpl,
    slot_mission,
    write_qgc_plan,
    write_wpl,
)

DATUM = Datum(47.0, 8.0)


@settings(max_examples=50, deadline=None)
@given(
    east=st.floats(-5000.0, 5000.0),
    north=st.floats(-5000.0, 5000.0),
    lat=st.floats(-80.0, 80.0),
    lon=st.floats(-179.0, 179.0),
)
def test_enu_geodetic_round_trip(east, north, lat, lon):
    datum = Datum(lat, lon)
    la, lo = enu2geodetic(east, north, datum)
    back_east, back_north = geodetic2enu(la, lo, datum)
    # Vessels sit on the sea surface (height 0), which falls below the tangent plane by d^2 / 2R:
    # the horizontal round trip is exact up to the shift that drop causes, about d^3 / 2R^2.
    distance = float(np.hypot(east, north))
    tolerance = distance**3 / 6.3e6**2 + 1e-6
    assert back_east == pytest.approx(east, abs=tolerance)
    assert back_north == pytest.approx(north, abs=tolerance)


def test_geo_agrees_with_pymap3d_and_is_vectorised():
    east, north = np.array([0.0, 100.0, -50.0]), np.array([0.0, 0.0, 200.0])
    lat, lon = enu2geodetic(east, north, DATUM)
    expected = pymap3d.enu2geodetic(east, north, 0.0, 47.0, 8.0, 0.0)
    np.testing.assert_allclose(lat, expected[0])
    np.testing.assert_allclose(lon, expected[1])
    assert lat[1] == pytest.approx(47.0) and lon[1] > 8.0  # east is east


@given(
    lat=st.floats(-80.0, 80.0),
    lon=st.floats(-180.0, 180.0),
    alt=st.floats(-100.0, 100.0),
    seed=st.integers(0, 2**32 - 1),
)
@settings(max_examples=50)
def test_surface_conversion_is_pymap3d_to_the_last_bits(lat, lon, alt, seed):
    # The simulator's per-tick conversion stands in for pymap3d's: lat/lon it publishes (vessel
    # truth, GLOBAL_POSITION_INT in 1e-7 degrees) must not move.
    datum = Datum(lat, lon, alt)
    east, north = np.random.default_rng(seed).uniform(-10_000.0, 10_000.0, (2, 40))
    lat_deg, lon_deg = surface_enu2geodetic(east, north, datum)
    expected_lat, expected_lon = enu2geodetic(east, north, datum)
    np.testing.assert_allclose(lat_deg, expected_lat, rtol=0.0, atol=1e-12)
    lon_error = (lon_deg - expected_lon + 180.0) % 360.0 - 180.0
    np.testing.assert_allclose(lon_error, 0.0, rtol=0.0, atol=1e-12)


def test_slot_mission_goes_to_the_slot_then_holds_it():
    waypoint, loiter = slot_mission(
        47.0001234, 8.0005678, acceptance_radius_m=3.0, loiter_radius_m=7.0
    )
    assert (waypoint.command, loiter.command) == (16, 17)  # NAV_WAYPOINT, NAV_LOITER_UNLIM
    assert (waypoint.x, waypoint.y) == (470001234, 80005678) == (loiter.x, loiter.y)
    assert waypoint.param2 == 3.0 and loiter.param3 == 7.0
    assert waypoint.frame == loiter.frame == 3


@pytest.mark.parametrize(
    ("writer", "reader", "suffix"),
    [(write_qgc_plan, read_qgc_plan, ".plan"), (write_wpl, read_wpl, ".waypoints")],
    ids=["qgc-plan", "wpl-110"],
)
def test_mission_files_round_trip(tmp_path, writer, reader, suffix):
    items = [
        *slot_mission(46.9993703, 7.999737),
        MissionItem(
            command=16,
            x=-123456789,
            y=1799999999,
            z=2.5,
            param1=1.5,
            param3=-0.25,
            autocontinue=False,
        ),
    ]
    home = (46.9990001, 7.9990001, 12.5)
    path = tmp_path / f"vessel{suffix}"
    writer(path, items, home=home)
    back, back_home = reader(path)
    assert len(back) == len(items)
    assert all(a.same_as(b, tol=1e-9) for a, b in zip(items, back, strict=True))
    assert back_home == pytest.approx(home, abs=1e-7)
    again, _ = read_mission(path)
    assert again == back


def test_qgc_plan_is_what_qgroundcontrol_expects(tmp_path):
    path = tmp_path / "v.plan"
    write_qgc_plan(path, slot_mission(47.0, 8.0), home=(47.0, 8.0, 0.0))
    document = json.loads(path.read_text())
    assert document["fileType"] == "Plan" and document["version"] == 1
    assert document["mission"]["version"] == 2 and len(document["mission"]["items"]) == 2
    first = document["mission"]["items"][0]
    assert first["type"] == "SimpleItem" and len(first["params"]) == 7 and first["doJumpId"] == 1


def test_wpl_line_zero_is_home(tmp_path):
    path = tmp_path / "v.waypoints"
    write_wpl(path, slot_mission(47.0, 8.0), home=(46.5, 7.5, 0.0))
    lines = path.read_text().splitlines()
    assert lines[0] == "QGC WPL 110"
    assert lines[1].split("\t")[:2] == ["0", "1"] and float(lines[1].split("\t")[8]) == 46.5
    assert len(lines) == 4


def test_keys_build_and_parse_back():
    assert keys.target_estimate("auvloc", "auv1") == "auvloc/targets/auv1/estimate"
    assert keys.parse_target_estimate("auvloc", "auvloc/targets/auv1/estimate") == "auv1"
    assert keys.parse_range("fleet/a", keys.range_measurement("fleet/a", "asv2", "auv3")) == (
        "asv2",
        "auv3",
    )
    assert (
        keys.mavlink_raw_in(keys.vessel_prefix("auvloc", "asv1"))
        == "auvloc/vessels/asv1/mavlink_raw/in"
    )


@pytest.mark.parametrize("bad", ["a/b", "*", "x$y", "", "a b"], ids=repr)
def test_keys_refuse_ids_that_change_the_key_shape(bad):
    with pytest.raises(keys.KeyExprError, match="not a valid key segment"):
        keys.target_estimate("auvloc", bad)


def test_keys_parsers_refuse_other_keys():
    with pytest.raises(keys.KeyExprError, match="not under namespace"):
        keys.parse_target_estimate("auvloc", "other/targets/auv1/estimate")
    with pytest.raises(keys.KeyExprError, match="is not a target estimate key"):
        keys.parse_target_estimate("auvloc", "auvloc/targets/auv1/truth")


ESTIMATE = TargetEstimate(
    target="auv1", time=12.5, east=-20.0, north=3.0, depth=50.0, covariance=((2.0, 0.1), (0.1, 1.0))
)
PLAN = FormationPlan(
    plan_id="p1",
    time=1.0,
    objective=7.3,
    method="global",
    slots=[SlotAssignment(vessel="asv1", east=1.0, north=2.0, lat=47.0, lon=8.0, travel=3.0)],
    targets=[],
)


def test_messages_round_trip_with_schema_version():
    payload = encode(ESTIMATE)
    assert json.loads(payload)["schema"] == 1
    assert decode(TargetEstimate, payload) == ESTIMATE
    assert decode(FormationPlan, encode(PLAN)) == PLAN
    assert decode(ReplanRequest, b'{"schema": 1}') == ReplanRequest()


@pytest.mark.parametrize("reason", ["two\nlines", "a\ttab", "\x1b[31mred", "nul\x00", "del\x7f"])
@pytest.mark.parametrize("message", [ReplanRequest, ControlRequest])
def test_an_operators_reason_with_a_control_character_is_refused(message, reason):
    # it goes into the daemon's log lines and onto terminals: a newline would forge a log line
    with pytest.raises(DecodeError, match="no control characters"):
        decode(message, json.dumps({"schema": 1, "reason": reason}).encode())


def test_an_operators_reason_may_be_any_printable_text():
    reason = 'ünïcode, "quotes", [brackets] and boats 🚤'
    assert decode(ReplanRequest, json.dumps({"schema": 1, "reason": reason}).encode()).reason == (
        reason
    )


def test_a_field_a_newer_peer_added_is_left_out_and_the_rest_read():
    # The upgrade explorer's operator CLI of the day before, against an upgraded daemon: its
    # statuses refused ("policy: Extra inputs are not permitted"), `status` and `watch` exit 1; a
    # replan carried out, then reported failed. Nested records too (a plan's slot, a status's
    # vessel).
    newer = json.loads(encode(ESTIMATE))
    newer["quality"] = {"fix": "usbl", "hdop": 0.8}
    assert decode(TargetEstimate, json.dumps(newer)) == ESTIMATE
    plan = json.loads(encode(PLAN))
    plan["paths_version"] = 2
    plan["slots"][0]["arrival_s"] = 41.5
    assert decode(FormationPlan, json.dumps(plan)) == PLAN
    # what the field carries is still checked: a known one of the wrong type, a NaN anywhere
    newer["depth"] = "deep"
    with pytest.raises(DecodeError, match="depth"):
        decode(TargetEstimate, json.dumps(newer))
    with pytest.raises(DecodeError) as caught:
        decode(TargetEstimate, estimate_with(quality=float("nan")))
    assert caught.value.cause == "non_finite"


def estimate_with(**changes):
    document = json.loads(encode(ESTIMATE))
    document.update(changes)
    return json.dumps(document)


@pytest.mark.parametrize(
    ("payload", "cause"),
    [
        (b"\xff\xfe", "not_json"),
        (b"[1, 2]", "not_json"),
        (b"{", "not_json"),
        (estimate_with(schema=2), "schema"),
        ('{"target": "auv1"}', "schema"),
        (estimate_with(east=math.nan), "non_finite"),
        (estimate_with(covariance=[[1.0, 2.0], [2.0, 1.0]]), "not_positive_definite"),
        (estimate_with(covariance=[[-1.0, 0.0], [0.0, 1.0]]), "not_positive_definite"),
        (estimate_with(depth=-1.0), "invalid"),
        (estimate_with(target="a/b"), "invalid"),
        (b" " * 70000, "oversize"),
    ],
    ids=[
        "binary",
        "array",
        "truncated",
        "other-schema",
        "no-schema",
        "nan",
        "indefinite-covariance",
        "negative-variance",
        "negative-depth",
        "bad-id",
        "oversize",
    ],
)
def test_decode_names_the_cause(payload, cause):
    with pytest.raises(DecodeError) as caught:
        decode(TargetEstimate, payload)
    assert caught.value.cause == cause
