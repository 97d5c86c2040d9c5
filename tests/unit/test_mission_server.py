"""The vehicle side of the mission protocol (sim.mission_server), in fake time, without sockets."""

import math
from dataclasses import replace

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.missions import (
    MissionItem,
    ardupilot_stored,
    deg_to_e7,
    item_from_message,
    slot_mission,
)
from sim.mission_server import REQUEST_RESEND_S, UPLOAD_TIMEOUT_S, MissionServer, Peer
from tests.unit.mavlink_helpers import item_message, sent_by, types

GCS = Peer("link", 255, 190)
OTHER_GCS = Peer("link", 254, 190)
HOME = MissionItem(
    command=mavlink.MAV_CMD_NAV_WAYPOINT, x=deg_to_e7(47.0), y=deg_to_e7(8.0), frame=0
)
PLACEHOLDER = MissionItem(command=mavlink.MAV_CMD_NAV_WAYPOINT, x=0, y=0)
MISSION = [PLACEHOLDER, *slot_mission(47.0005, 8.0005)]
FENCE = mavlink.MAV_MISSION_TYPE_FENCE


def server(capacity=50):
    mission_server = MissionServer(1, 1, capacity=capacity)
    mission_server.set_home(HOME)
    return mission_server


def handle(mission_server, msg, now=0.0, peer=GCS):
    return mission_server.handle(sent_by(msg, peer.sysid, peer.compid), peer, now)


def count(n, mission_type=0):
    return mavlink.MAVLink_mission_count_message(1, 1, n, mission_type)


def request(seq, mission_type=0, legacy=False):
    kind = (
        mavlink.MAVLink_mission_request_message
        if legacy
        else mavlink.MAVLink_mission_request_int_message
    )
    return kind(1, 1, seq, mission_type)


def upload(mission_server, items, now=0.0, peer=GCS, mission_type=0):
    """Upload ``items`` as a ground station does; returns the final reply."""
    out = handle(mission_server, count(len(items), mission_type), now, peer)
    for seq, item in enumerate(items):
        assert types(out) == ["MISSION_REQUEST"] and out[0].message.seq == seq
        out = handle(mission_server, item_message(item, seq), now, peer)
    return out


def statustexts(out):
    return [o.message.text for o in out if o.message.get_type() == "STATUSTEXT"]


def download(mission_server, mission_type=0, peer=GCS):
    out = handle(
        mission_server, mavlink.MAVLink_mission_request_list_message(1, 1, mission_type), peer=peer
    )
    assert types(out) == ["MISSION_COUNT"]
    items = []
    for seq in range(out[0].message.count):
        reply = handle(mission_server, request(seq, mission_type), peer=peer)
        assert types(reply) == ["MISSION_ITEM_INT"] and reply[0].message.seq == seq
        items.append(item_from_message(reply[0].message))
    return items


def ack_type(out):
    assert types(out) == ["MISSION_ACK"], types(out)
    return out[0].message.type


def test_upload_then_download_gives_the_mission_back_with_home_as_item_0():
    mission_server = server()
    out = upload(mission_server, MISSION)
    assert ack_type(out) == mavlink.MAV_MISSION_ACCEPTED
    assert out[0].link == "link" and out[0].message.target_system == 255
    items = download(mission_server)
    assert items[0] == HOME
    # As a Rover gives it back: the waypoint without its acceptance radius (param2 2 m).
    assert items[1:] == [ardupilot_stored(item) for item in MISSION[1:]]
    assert (MISSION[1].param2, items[1].param2) == (2.0, 0.0)


def test_a_fresh_vehicle_holds_home_alone_and_clear_empties_the_mission():
    mission_server = server()
    assert download(mission_server) == [HOME]
    upload(mission_server, MISSION)
    out = handle(mission_server, mavlink.MAVLink_mission_clear_all_message(1, 1, 0))
    assert ack_type(out) == mavlink.MAV_MISSION_ACCEPTED
    assert download(mission_server) == []


def test_uploading_an_empty_mission_clears_it():
    mission_server = server()
    upload(mission_server, MISSION)
    revision = mission_server.revision
    assert ack_type(upload(mission_server, [])) == mavlink.MAV_MISSION_ACCEPTED
    assert mission_server.items() == [] and mission_server.revision > revision


def test_a_repeated_item_is_an_invalid_sequence_and_the_upload_goes_on():
    mission_server = server()
    handle(mission_server, count(3))
    handle(mission_server, item_message(MISSION[0], 0))
    out = handle(mission_server, item_message(MISSION[0], 0))
    assert ack_type(out) == mavlink.MAV_MISSION_INVALID_SEQUENCE  # ArduPilot asks nothing anew
    out = handle(mission_server, item_message(MISSION[1], 1))
    assert types(out) == ["MISSION_REQUEST"] and out[0].message.seq == 2


def test_an_item_ahead_of_its_turn_is_an_invalid_sequence_and_the_upload_goes_on():
    mission_server = server()
    handle(mission_server, count(3))
    assert (
        ack_type(handle(mission_server, item_message(MISSION[2], 2)))
        == mavlink.MAV_MISSION_INVALID_SEQUENCE
    )
    out = handle(mission_server, item_message(MISSION[0], 0))
    assert out[0].message.seq == 1


def test_requests_are_sent_again_each_second_and_the_upload_is_given_up_after_8_s():
    mission_server = server()
    upload(mission_server, MISSION)
    handle(mission_server, count(2), now=10.0)
    assert mission_server.poll(10.0 + REQUEST_RESEND_S / 2) == []
    now = 10.0
    while now + REQUEST_RESEND_S < 10.0 + UPLOAD_TIMEOUT_S:
        now += REQUEST_RESEND_S
        out = mission_server.poll(now)
        assert types(out) == ["MISSION_REQUEST"] and out[0].message.seq == 0, now
    assert mission_server.next_wakeup_s() == pytest.approx(10.0 + UPLOAD_TIMEOUT_S)
    out = mission_server.poll(10.0 + UPLOAD_TIMEOUT_S)
    assert types(out) == ["MISSION_ACK", "STATUSTEXT"]
    assert out[0].message.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert statustexts(out) == ["Mission upload timeout"]
    assert not mission_server.uploading() and mission_server.poll(now + 60.0) == []
    # MISSION_COUNT cut the 3 items to 2 at once: home and the old waypoint are left.
    assert mission_server.items() == [HOME, ardupilot_stored(MISSION[1])]


def test_an_item_restarts_the_upload_timeout():
    mission_server = server()
    handle(mission_server, count(3), now=0.0)
    now = 0.0
    for seq in range(3):
        now += UPLOAD_TIMEOUT_S - 0.5  # each item just in time, after 7 resent requests
        assert types(mission_server.poll(now)) == ["MISSION_REQUEST"]
        out = handle(mission_server, item_message(MISSION[seq], seq), now=now)
    assert ack_type(out) == mavlink.MAV_MISSION_ACCEPTED


def test_the_resend_is_a_second_however_fast_the_ground_station_answers():
    mission_server = server()
    handle(mission_server, count(len(MISSION) + 1), now=0.0)
    now = 0.0
    for seq, item in enumerate(MISSION):  # every item 40 ms after its request
        now += 0.04
        handle(mission_server, item_message(item, seq), now=now)
    assert mission_server.next_wakeup_s() == pytest.approx(now + REQUEST_RESEND_S)


def test_too_many_items_is_no_space():
    mission_server = server(capacity=5)
    assert ack_type(handle(mission_server, count(6))) == mavlink.MAV_MISSION_NO_SPACE
    assert not mission_server.uploading()


def test_a_second_ground_station_is_denied_while_one_uploads_and_the_first_may_restart():
    mission_server = server()
    handle(mission_server, count(3))
    assert ack_type(handle(mission_server, count(2), peer=OTHER_GCS)) == mavlink.MAV_MISSION_DENIED
    out = handle(mission_server, item_message(MISSION[0], 0), peer=OTHER_GCS)
    assert ack_type(out) == mavlink.MAV_MISSION_DENIED
    out = handle(mission_server, count(2))
    assert out[0].message.seq == 0
    assert ack_type(upload(mission_server, MISSION[:2])) == mavlink.MAV_MISSION_ACCEPTED


def test_no_download_while_uploading():
    mission_server = server()
    handle(mission_server, count(3))
    out = handle(mission_server, mavlink.MAVLink_mission_request_list_message(1, 1, 0))
    assert ack_type(out) == mavlink.MAV_MISSION_DENIED
    assert ack_type(handle(mission_server, request(0))) == mavlink.MAV_MISSION_DENIED
    clear = mavlink.MAVLink_mission_clear_all_message(1, 1, 0)
    assert ack_type(handle(mission_server, clear)) == mavlink.MAV_MISSION_ERROR


WAYPOINT = MissionItem(
    command=mavlink.MAV_CMD_NAV_WAYPOINT, x=deg_to_e7(47.0003), y=deg_to_e7(8.0003)
)
BAD_ITEMS = [
    ("unknown command", replace(WAYPOINT, command=31000), mavlink.MAV_MISSION_UNSUPPORTED),
    ("command 0", replace(WAYPOINT, command=0), mavlink.MAV_MISSION_INVALID),
    (
        "frame",
        replace(WAYPOINT, frame=mavlink.MAV_FRAME_LOCAL_NED),
        mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
    ),
    ("latitude", replace(WAYPOINT, x=deg_to_e7(91.0)), mavlink.MAV_MISSION_INVALID_PARAM5_X),
    ("longitude", replace(WAYPOINT, y=deg_to_e7(-181.0)), mavlink.MAV_MISSION_INVALID_PARAM6_Y),
    ("altitude", replace(WAYPOINT, z=math.nan), mavlink.MAV_MISSION_INVALID_PARAM7),
    ("NaN param1", replace(WAYPOINT, param1=math.nan), mavlink.MAV_MISSION_INVALID_PARAM1),
    ("infinite param4", replace(WAYPOINT, param4=math.inf), mavlink.MAV_MISSION_INVALID_PARAM4),
    (
        "NaN param3 of a loiter",
        replace(WAYPOINT, command=mavlink.MAV_CMD_NAV_LOITER_UNLIM, param3=math.nan),
        mavlink.MAV_MISSION_INVALID_PARAM3,
    ),
    (
        "NaN param2 before the unknown command",
        replace(WAYPOINT, command=31000, param2=math.nan),
        mavlink.MAV_MISSION_INVALID_PARAM2,
    ),
    (
        "DO_JUMP to item 0",
        MissionItem(command=mavlink.MAV_CMD_DO_JUMP, x=0, y=0, param1=0.0, param2=1.0),
        mavlink.MAV_MISSION_ERROR,
    ),
    (
        "DO_JUMP past the end",
        MissionItem(command=mavlink.MAV_CMD_DO_JUMP, x=0, y=0, param1=2.0, param2=1.0),
        mavlink.MAV_MISSION_ERROR,
    ),
]


@pytest.mark.parametrize(
    ("item", "result"), [b[1:] for b in BAD_ITEMS], ids=[b[0] for b in BAD_ITEMS]
)
def test_a_bad_item_ends_the_upload_with_its_reason_and_leaves_what_was_written(item, result):
    mission_server = server()
    upload(mission_server, MISSION)
    before = mission_server.items()
    handle(mission_server, count(2))
    handle(mission_server, item_message(PLACEHOLDER, 0))
    out = handle(mission_server, item_message(item, 1))
    assert ack_type(out) == result
    assert mission_server.items() == before[:2] and not mission_server.uploading()


ROVER_MISSION = [
    PLACEHOLDER,
    MissionItem(command=mavlink.MAV_CMD_DO_CHANGE_SPEED, x=0, y=0, param1=1.0, param2=1.5),
    WAYPOINT,
    replace(WAYPOINT, param4=math.nan),  # NAV_WAYPOINT's yaw may be NaN
    MissionItem(command=mavlink.MAV_CMD_DO_SET_SERVO, x=0, y=0, param1=9.0, param2=1500.0),
    MissionItem(command=mavlink.MAV_CMD_CONDITION_DELAY, x=0, y=0, param1=5.0),
    MissionItem(command=mavlink.MAV_CMD_DO_JUMP, x=0, y=0, param1=2.0, param2=3.0),
    replace(WAYPOINT, command=mavlink.MAV_CMD_NAV_LOITER_TURNS, param1=2.0, param3=10.0),
    replace(WAYPOINT, command=mavlink.MAV_CMD_NAV_TAKEOFF),  # known, skipped when run
    MissionItem(command=mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, x=0, y=0, frame=2),
]


def test_a_rover_mission_of_commands_ardupilot_knows_is_accepted_whole():
    mission_server = server()
    assert ack_type(upload(mission_server, ROVER_MISSION)) == mavlink.MAV_MISSION_ACCEPTED
    held = download(mission_server)
    assert len(held) == len(ROVER_MISSION)
    assert all(
        a.same_as(ardupilot_stored(b)) for a, b in zip(held[1:], ROVER_MISSION[1:], strict=True)
    )


def test_a_legacy_mission_item_with_a_nan_latitude_is_refused():
    mission_server = server()
    handle(mission_server, count(2))
    handle(mission_server, item_message(PLACEHOLDER, 0))
    legacy = mavlink.MAVLink_mission_item_message(
        1, 1, 1, 3, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, math.nan, 8.0, 0.0, 0
    )
    assert ack_type(handle(mission_server, legacy)) == mavlink.MAV_MISSION_INVALID_PARAM5_X


def test_the_home_placeholder_is_not_checked():
    mission_server = server()
    odd_home = MissionItem(
        command=mavlink.MAV_CMD_NAV_LAND, x=0, y=0, frame=mavlink.MAV_FRAME_LOCAL_NED
    )
    assert (
        ack_type(upload(mission_server, [odd_home, *MISSION[1:]])) == mavlink.MAV_MISSION_ACCEPTED
    )


def test_a_request_out_of_range_gets_the_real_count_then_an_error():
    # MissionItemProtocol_Waypoints::get_item "educates the GCS on the actual size"
    mission_server = server()
    upload(mission_server, MISSION)
    out = handle(mission_server, request(3))
    assert types(out) == ["MISSION_COUNT", "MISSION_ACK"]
    assert out[0].message.count == 3
    assert out[1].message.type == mavlink.MAV_MISSION_ERROR


def test_the_legacy_request_is_answered_with_a_float_mission_item_and_a_warning_once():
    mission_server = server()
    upload(mission_server, MISSION)
    out = handle(mission_server, request(1, legacy=True))
    assert types(out) == ["MISSION_ITEM", "STATUSTEXT"]
    assert out[1].link is None  # GCS_SEND_TEXT: to every link
    assert out[1].message.text == "got MISSION_REQUEST; use MISSION_REQUEST_INT!"
    item, stored = out[0].message, ardupilot_stored(MISSION[1])
    # float32 degrees: 47.0005 as 47.0004997 (near 47 they step by 3.8e-6, some 0.4 m)
    assert (stored.x, item.x) == (470005000, 47.0004997253418)
    assert (item.command, item.frame, item.param2) == (stored.command, stored.frame, 0.0)
    assert types(handle(mission_server, request(2, legacy=True))) == ["MISSION_ITEM"]


def test_the_current_item_is_flagged_in_a_download():
    mission_server = server()
    upload(mission_server, MISSION)
    mission_server.current_seq = 2
    flags = [handle(mission_server, request(seq))[0].message.current for seq in range(3)]
    assert flags == [0, 0, 1]


def test_an_item_after_the_upload_ended_is_an_error_the_last_one_repeated_too():
    mission_server = server()
    upload(mission_server, MISSION)
    out = handle(mission_server, item_message(MISSION[2], 2))  # its ACK was lost, say
    assert ack_type(out) == mavlink.MAV_MISSION_ERROR
    assert len(mission_server.items()) == 3


NEW_WAYPOINT = slot_mission(47.002, 8.002)[0]
OLD_MISSION = [PLACEHOLDER, *slot_mission(47.0005, 8.0005), *slot_mission(47.001, 8.001)]
CANCEL = mavlink.MAVLink_mission_ack_message(1, 1, mavlink.MAV_MISSION_OPERATION_CANCELLED, 0)


def test_a_cancelled_upload_goes_on_and_leaves_the_new_items_before_the_old_ones():
    mission_server = server()
    upload(mission_server, OLD_MISSION)
    old = mission_server.items()
    assert len(old) == 5
    handle(mission_server, count(3), now=1.0)  # cut to 3 items at once
    assert mission_server.items() == old[:3]
    handle(mission_server, item_message(PLACEHOLDER, 0), now=1.1)
    out = handle(mission_server, item_message(NEW_WAYPOINT, 1), now=1.2)
    assert out[0].message.seq == 2
    assert handle(mission_server, CANCEL, now=1.3) == []  # ArduPilot ignores it
    assert mission_server.uploading()
    # home, the new waypoint, the old loiter: the mission ArduPilot holds now and after its timeout
    hybrid = [HOME, ardupilot_stored(NEW_WAYPOINT), old[2]]
    assert mission_server.items() == hybrid
    out = handle(mission_server, mavlink.MAVLink_mission_request_list_message(1, 1, 0), now=1.4)
    assert ack_type(out) == mavlink.MAV_MISSION_DENIED
    assert types(mission_server.poll(1.2 + REQUEST_RESEND_S)) == ["MISSION_REQUEST"]
    out = mission_server.poll(1.2 + UPLOAD_TIMEOUT_S)
    assert out[0].message.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert download(mission_server) == hybrid


def test_after_a_cancel_the_same_ground_station_uploads_anew_and_another_is_denied():
    mission_server = server()
    upload(mission_server, OLD_MISSION)
    handle(mission_server, count(3))
    handle(mission_server, item_message(PLACEHOLDER, 0))
    handle(mission_server, CANCEL)
    assert ack_type(handle(mission_server, count(2), peer=OTHER_GCS)) == mavlink.MAV_MISSION_DENIED
    new = [PLACEHOLDER, *slot_mission(47.003, 8.003)]
    assert ack_type(upload(mission_server, new)) == mavlink.MAV_MISSION_ACCEPTED
    assert [item.x for item in download(mission_server)[1:]] == [item.x for item in new[1:]]


def test_a_partial_write_replaces_only_its_items():
    mission_server = server()
    upload(mission_server, MISSION)
    moved = slot_mission(47.001, 8.001)[0]
    out = handle(mission_server, mavlink.MAVLink_mission_write_partial_list_message(1, 1, 1, 1, 0))
    assert out[0].message.seq == 1
    assert ack_type(handle(mission_server, item_message(moved, 1))) == mavlink.MAV_MISSION_ACCEPTED
    items = mission_server.items()
    assert items[1:] == [ardupilot_stored(moved), ardupilot_stored(MISSION[2])]


@pytest.mark.parametrize(
    ("start", "end"), [(2, 1), (1, 4), (-1, 1)], ids=["reversed", "past-end", "negative"]
)
def test_a_partial_write_out_of_range_is_an_error(start, end):
    mission_server = server()
    upload(mission_server, MISSION)
    out = handle(
        mission_server, mavlink.MAVLink_mission_write_partial_list_message(1, 1, start, end, 0)
    )
    assert ack_type(out) == mavlink.MAV_MISSION_ERROR


def test_fence_and_mission_are_stored_apart():
    mission_server = server()
    upload(mission_server, MISSION)
    vertex = MissionItem(
        command=mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        x=deg_to_e7(47.0),
        y=deg_to_e7(8.0),
        param1=100.0,
        mission_type=FENCE,
    )
    revision = mission_server.revision
    assert (
        ack_type(upload(mission_server, [vertex], mission_type=FENCE))
        == mavlink.MAV_MISSION_ACCEPTED
    )
    assert mission_server.items(FENCE) == [vertex] and len(mission_server.items()) == 3
    assert mission_server.revision == revision  # the mission itself did not change
    all_types = mavlink.MAVLink_mission_clear_all_message(1, 1, mavlink.MAV_MISSION_TYPE_ALL)
    assert ack_type(handle(mission_server, all_types)) == mavlink.MAV_MISSION_ACCEPTED
    assert mission_server.items(FENCE) == [] and mission_server.items() == []


def test_an_unknown_mission_type_is_unsupported():
    mission_server = server()
    assert (
        ack_type(handle(mission_server, count(2, mission_type=7)))
        == mavlink.MAV_MISSION_UNSUPPORTED
    )


MESSAGES = st.one_of(
    st.builds(count, st.integers(0, 60), st.sampled_from([0, 1, 2, 9])),
    st.builds(
        lambda seq, index: item_message(MISSION[index], seq),
        st.integers(0, 60),
        st.integers(0, 2),
    ),
    st.builds(request, st.integers(0, 60), st.sampled_from([0, 1, 2]), st.booleans()),
    st.builds(
        lambda start, end: mavlink.MAVLink_mission_write_partial_list_message(1, 1, start, end, 0),
        st.integers(-2, 5),
        st.integers(-2, 5),
    ),
    st.builds(
        lambda kind: mavlink.MAVLink_mission_clear_all_message(1, 1, kind),
        st.sampled_from([0, 1, 255]),
    ),
    st.builds(
        lambda kind: mavlink.MAVLink_mission_request_list_message(1, 1, kind),
        st.sampled_from([0, 2, 9]),
    ),
    st.builds(
        lambda result: mavlink.MAVLink_mission_ack_message(1, 1, result, 0), st.integers(0, 15)
    ),
)


@given(st.lists(st.tuples(MESSAGES, st.booleans(), st.floats(0.0, 1.0)), max_size=40))
def test_does_not_crash_on_random_messages_and_stores_only_checked_items(script):
    mission_server = server()
    now = 0.0
    for msg, other, advance in script:
        now += advance
        for out in handle(
            mission_server, msg, now, OTHER_GCS if other else GCS
        ) + mission_server.poll(now):
            assert out.link == "link"
        items = mission_server.items()
        assert len(items) <= mission_server.capacity
        assert all(
            item.command in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_UNLIM)
            for item in items
        )
        assert not items or items[0] == HOME
        assert all(not math.isnan(item.z) for item in items)
