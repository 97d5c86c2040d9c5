"""Mission upload against a scripted vessel, in fake time: the happy path and every error path."""

from __future__ import annotations

import random
from dataclasses import replace

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink import MissionResult, Timeouts
from mission_planner.mavlink.transfer import MAX_ANSWERS_WITHOUT_PROGRESS, UploadStep
from tests.support.fake_link import client_for
from tests.support.missions import fence, mission
from tests.support.vessel import ScriptedVessel

ARDUPILOT = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
PX4 = mavlink.MAV_AUTOPILOT_PX4
NACKS = [
    (code, entry.name)
    for code, entry in mavlink.enums["MAV_MISSION_RESULT"].items()
    if code not in (mavlink.MAV_MISSION_ACCEPTED, mavlink.MAV_MISSION_RESULT_ENUM_END)
]


def holds(vessel: ScriptedVessel, items: list, mission_type: int = 0) -> bool:
    stored = vessel.missions[mission_type]
    return len(stored) == len(items) and all(
        a.same_as(b) for a, b in zip(items, stored, strict=True)
    )


def test_uploads_slot_items_after_a_home_placeholder_to_ardupilot():
    vessel = ScriptedVessel(position_e7=(470001234, 80005678))
    client, link = client_for(vessel)
    items = mission()

    outcome = client.upload(items)

    assert outcome.ok, outcome
    assert outcome.result is MissionResult.SUCCESS
    assert outcome.step is UploadStep.AWAIT_ACK
    stored = vessel.missions[0]
    assert (stored[0].command, stored[0].x, stored[0].y) == (
        mavlink.MAV_CMD_NAV_WAYPOINT,
        470001234,
        80005678,
    )
    assert holds(vessel, outcome.items)
    assert all(a.same_as(b) for a, b in zip(items, stored[1:], strict=True))
    assert link.sent_of("MISSION_COUNT")[0].count == len(items) + 1


@pytest.mark.parametrize("autopilot", [PX4, mavlink.MAV_AUTOPILOT_GENERIC], ids=["px4", "generic"])
def test_uploads_items_unchanged_to_other_autopilots(autopilot):
    vessel = ScriptedVessel(autopilot=autopilot)
    client, _ = client_for(vessel)
    items = mission()

    outcome = client.upload(items)

    assert outcome.ok, outcome
    assert holds(vessel, items)


def test_ends_only_on_the_ack_after_the_last_item():
    vessel = ScriptedVessel(autopilot=PX4)
    client, link = client_for(vessel)

    outcome = client.upload(mission(3))

    kinds = [msg.get_type() for msg in link.sent if msg.get_type() != "HEARTBEAT"]
    assert kinds == ["MISSION_COUNT"] + ["MISSION_ITEM_INT"] * 6
    assert vessel.received[-1].get_type() == "MISSION_ITEM_INT"
    assert outcome.ok


def test_answers_legacy_mission_request_with_mission_item_int():
    vessel = ScriptedVessel(autopilot=PX4, legacy_requests=True)
    client, link = client_for(vessel)

    outcome = client.upload(mission(2))

    assert outcome.ok, outcome
    assert len(link.sent_of("MISSION_ITEM_INT")) == 4
    assert not link.sent_of("MISSION_ITEM")


class OutOfOrder(ScriptedVessel):
    """Requests the items in a scripted order, duplicates included, then acknowledges."""

    def __init__(self, order: list[int], **kwargs: object) -> None:
        super().__init__(autopilot=PX4, **kwargs)
        self.order = order
        self.answers: list[int] = []

    def on_count(self, gcs, count, mission_type, now):
        self.gcs, self.count = gcs, count
        return [mavlink.MAVLink_mission_request_int_message(*gcs, self.order[0], mission_type)]

    def on_item(self, gcs, msg, now):
        self.answers.append(msg.seq)
        if len(self.answers) < len(self.order):
            seq = self.order[len(self.answers)]
            return [mavlink.MAVLink_mission_request_int_message(*gcs, seq, msg.mission_type)]
        return [self._ack(gcs, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type)]


@pytest.mark.parametrize(
    "order",
    [[0, 0, 1, 2, 3], [3, 2, 1, 0], [0, 2, 1, 1, 3, 0]],
    ids=["duplicate", "reversed", "mixed"],
)
def test_answers_duplicate_and_out_of_order_requests_with_the_item_asked_for(order):
    vessel = OutOfOrder(order)
    client, link = client_for(vessel)
    items = mission(2)

    outcome = client.upload(items)

    assert outcome.ok, outcome
    assert vessel.answers == order
    sent = {msg.seq: msg for msg in link.sent_of("MISSION_ITEM_INT")}
    assert all(items[seq].same_as(outcome.items[seq]) for seq in sent)
    assert [sent[seq].command for seq in range(4)] == [item.command for item in items]


class HeartbeatOnly(ScriptedVessel):
    """A vessel that is alive but never answers the mission protocol."""

    def on_message(self, msg, now):
        self.received.append(msg)
        return []


def test_resends_count_then_gives_up_when_the_vessel_never_answers():
    vessel = HeartbeatOnly()
    client, link = client_for(vessel)

    outcome = client.upload(mission())

    assert outcome.result is MissionResult.TIMEOUT
    assert outcome.step is UploadStep.SEND_COUNT
    assert len(link.sent_of("MISSION_COUNT")) == 6
    assert "no MISSION_REQUEST after 6 MISSION_COUNT" in str(outcome)
    assert link.clock.now() == pytest.approx(9.0)


def test_no_heartbeat_is_reported_before_anything_is_sent():
    vessel = ScriptedVessel(heartbeat_period_s=None)
    client, link = client_for(vessel, heartbeat_timeout_s=2.5)

    outcome = client.upload(mission())

    assert outcome.result is MissionResult.NO_HEARTBEAT
    assert str(outcome) == "no heartbeat: none from system 1 component 1 within 2.5 s"
    assert link.sent == []


class NackCount(ScriptedVessel):
    def __init__(self, code: int) -> None:
        super().__init__()
        self.code = code

    def on_count(self, gcs, count, mission_type, now):
        return [self._ack(gcs, self.code, mission_type)]


@pytest.mark.parametrize(("code", "name"), NACKS, ids=[name for _, name in NACKS])
def test_a_nack_to_the_count_ends_the_upload_naming_its_result(code, name):
    vessel = NackCount(code)
    client, link = client_for(vessel)

    outcome = client.upload(mission())

    assert outcome.result.value == name
    assert name in str(outcome)
    assert outcome.step is UploadStep.SEND_COUNT
    assert not link.sent_of("MISSION_ITEM_INT")


class NackItem(ScriptedVessel):
    def __init__(self, code: int, at_item: int) -> None:
        super().__init__()
        self.code, self.at_item = code, at_item

    def on_item(self, gcs, msg, now):
        if msg.seq == self.at_item:
            self._receiving = None
            return [self._ack(gcs, self.code, msg.mission_type)]
        return super().on_item(gcs, msg, now)


@pytest.mark.parametrize(
    ("code", "name"),
    [(c, n) for c, n in NACKS if c != mavlink.MAV_MISSION_INVALID_SEQUENCE],
    ids=[n for c, n in NACKS if c != mavlink.MAV_MISSION_INVALID_SEQUENCE],
)
def test_a_nack_mid_upload_ends_it_naming_its_result(code, name):
    vessel = NackItem(code, at_item=3)
    client, _ = client_for(vessel)

    outcome = client.upload(mission())

    assert outcome.result.value == name
    assert "after 4 of 11 items" in outcome.detail
    assert outcome.step is UploadStep.SEND_ITEMS
    assert vessel.missions[0] == []


class InvalidSequenceForDuplicates(ScriptedVessel):
    """ArduPilot: an item it did not ask for gets MAV_MISSION_INVALID_SEQUENCE, the upload goes on."""

    def on_item(self, gcs, msg, now):
        out = super().on_item(gcs, msg, now)
        if msg.seq == 2:
            out.insert(0, self._ack(gcs, mavlink.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type))
        return out


def test_invalid_sequence_nack_for_a_duplicate_does_not_end_the_upload():
    vessel = InvalidSequenceForDuplicates()
    client, _ = client_for(vessel)
    items = mission()

    outcome = client.upload(items)

    assert outcome.ok, outcome
    assert holds(vessel, outcome.items)


class AckEarly(ScriptedVessel):
    def __init__(self, after_items: int) -> None:
        super().__init__(autopilot=PX4)
        self.after_items = after_items

    def on_count(self, gcs, count, mission_type, now):
        if self.after_items == 0:
            return [self._ack(gcs, mavlink.MAV_MISSION_ACCEPTED, mission_type)]
        return super().on_count(gcs, count, mission_type, now)

    def on_item(self, gcs, msg, now):
        if msg.seq + 1 == self.after_items:
            return [self._ack(gcs, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type)]
        return super().on_item(gcs, msg, now)


@pytest.mark.parametrize("after_items", [0, 3, 9], ids=["after-count", "mid", "before-last"])
def test_accepted_before_every_item_went_out_is_a_protocol_error(after_items):
    vessel = AckEarly(after_items)
    client, _ = client_for(vessel)

    outcome = client.upload(mission())

    assert outcome.result is MissionResult.PROTOCOL_ERROR
    assert f"ACCEPTED after {after_items} of 10 items" in outcome.detail


class RequestsBeyondTheEnd(ScriptedVessel):
    def on_count(self, gcs, count, mission_type, now):
        return [mavlink.MAVLink_mission_request_int_message(*gcs, count, mission_type)]


def test_a_request_beyond_the_mission_is_a_protocol_error_and_the_vessel_is_told():
    vessel = RequestsBeyondTheEnd(autopilot=PX4)
    client, link = client_for(vessel)

    outcome = client.upload(mission(2))

    assert outcome.result is MissionResult.PROTOCOL_ERROR
    assert "requested item 4 of a 4-item mission" in outcome.detail
    assert link.sent_of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_INVALID_SEQUENCE


class GoesQuiet(ScriptedVessel):
    """Stops answering (mission protocol only) once it has ``after_items`` items."""

    def __init__(self, after_items: int, **kwargs: object) -> None:
        super().__init__(**kwargs)
        self.after_items = after_items

    def on_item(self, gcs, msg, now):
        if msg.seq + 1 >= self.after_items:
            self._receiving = None
            return []
        return super().on_item(gcs, msg, now)


def test_a_vessel_that_stops_requesting_mid_upload_times_out_naming_the_item():
    vessel = GoesQuiet(after_items=4)
    client, link = client_for(vessel)

    outcome = client.upload(mission())

    assert outcome.result is MissionResult.TIMEOUT
    assert outcome.step is UploadStep.SEND_ITEMS
    assert outcome.detail == "no request for 9 s after item 3 (4 of 11 items sent)"
    assert len(link.sent_of("MISSION_ITEM_INT")) == 4  # between items, nothing is resent


class Reboots(ScriptedVessel):
    """Goes dark for ``dark_s`` after item ``at_item`` (no heartbeat, nothing heard), then comes
    back with no upload in progress; ``stray_ack`` is its answer to items it did not ask for."""

    def __init__(self, at_item: int, dark_s: float, stray_ack: int | None = None) -> None:
        super().__init__()
        self.at_item, self.dark_s, self.stray_ack = at_item, dark_s, stray_ack
        self.dark_until: float | None = None
        self.stray_items = 0

    def dark(self, now: float) -> bool:
        return self.dark_until is not None and now < self.dark_until

    def on_time(self, now):
        return [] if self.dark(now) else super().on_time(now)

    def on_message(self, msg, now):
        if self.dark(now):
            return []
        return super().on_message(msg, now)

    def on_item(self, gcs, msg, now):
        if self.dark_until is None and msg.seq == self.at_item:
            self.dark_until = now + self.dark_s
            self._receiving = None
            self._next_heartbeat = self.dark_until
            return []
        if self._receiving is None:
            self.stray_items += 1
            if self.stray_ack is not None:
                return [self._ack(gcs, self.stray_ack, msg.mission_type)]
        return super().on_item(gcs, msg, now)


def test_a_vessel_that_reboots_mid_upload_times_out_and_holds_nothing():
    vessel = Reboots(at_item=5, dark_s=4.0)
    client, _ = client_for(vessel)

    outcome = client.upload(mission())

    assert outcome.result is MissionResult.TIMEOUT
    assert outcome.step is UploadStep.SEND_ITEMS
    assert "after item 5" in outcome.detail
    assert vessel.missions[0] == []


@pytest.mark.parametrize(
    ("stray_ack", "result"),
    [
        (mavlink.MAV_MISSION_ACCEPTED, MissionResult.PROTOCOL_ERROR),
        (mavlink.MAV_MISSION_ERROR, MissionResult.ERROR),
    ],
    ids=["answers-accepted", "answers-error"],
)
def test_after_a_reboot_an_ack_to_a_stale_item_is_not_success(stray_ack, result):
    # Rebooting right after the last item: the client resends it, the rebooted vessel answers
    # the stray item. ACCEPTED then answers a duplicate, not the upload: the download shows it.
    vessel = Reboots(at_item=10, dark_s=0.2, stray_ack=stray_ack)
    client, link = client_for(vessel)

    outcome = client.upload(mission())

    assert outcome.result is result, outcome
    assert vessel.stray_items >= 1
    assert vessel.missions[0] == []
    if result is MissionResult.PROTOCOL_ERROR:
        assert "only after the last one was resent unasked" in outcome.detail
        assert link.sent_of("MISSION_REQUEST_LIST")


class LosesTheLastAck(ScriptedVessel):
    """Stores the mission and acknowledges, but the ACK never arrives; ignores stray items."""

    def on_item(self, gcs, msg, now):
        out = super().on_item(gcs, msg, now)
        return [m for m in out if m.get_type() != "MISSION_ACK"]


def test_a_lost_final_ack_is_settled_by_downloading_the_mission():
    vessel = LosesTheLastAck()
    client, link = client_for(vessel)

    outcome = client.upload(mission())

    assert outcome.ok, outcome
    assert outcome.detail == (
        "no MISSION_ACK after all 11 items went out; downloaded back, the vessel holds them"
    )
    assert link.sent_of("MISSION_REQUEST_LIST")


class LosesEverythingAfterTheLastItem(LosesTheLastAck):
    def on_item(self, gcs, msg, now):
        receiving = self._receiving
        out = super().on_item(gcs, msg, now)
        if receiving is not None and self._receiving is None:
            self.missions[receiving.mission_type] = []  # it never kept it
        return out


def test_a_lost_final_ack_with_nothing_stored_stays_a_timeout():
    vessel = LosesEverythingAfterTheLastItem()
    client, _ = client_for(vessel)

    outcome = client.upload(mission())

    assert outcome.result is MissionResult.TIMEOUT
    assert outcome.step is UploadStep.AWAIT_ACK
    assert outcome.detail == (
        "no MISSION_ACK after all 11 items went out, "
        "and downloaded back, vessel holds 0 items, 11 were sent"
    )


class CancelledInTheCheck:
    """Its client is cancelled (a newer plan came) as it asks the vessel for the mission back."""

    client = None

    def on_message(self, msg, now):
        if msg.get_type() == "MISSION_REQUEST_LIST":
            self.client.cancel()
        return super().on_message(msg, now)


class LosesTheLastAckCancelled(CancelledInTheCheck, LosesTheLastAck):
    pass


class RebootsCancelled(CancelledInTheCheck, Reboots):
    pass


@pytest.mark.parametrize(
    "vessel",
    [LosesTheLastAckCancelled(), RebootsCancelled(10, 0.2, mavlink.MAV_MISSION_ACCEPTED)],
    ids=["last-ack-lost", "accepted-after-the-resend"],
)
def test_an_upload_cancelled_while_the_vessel_is_asked_what_it_holds_is_cancelled(vessel):
    # On lossy links a newer plan often came while an upload with an uncertain end was being
    # checked: logged as a protocol error or a timeout, "downloading it back failed: cancelled
    # by the caller", a fault of the vessel's where the planner had cancelled it (soak run).
    client, link = client_for(vessel)
    vessel.client = client

    outcome = client.upload(mission())

    assert outcome.result is MissionResult.CANCELLED, outcome
    assert "downloading it back failed: cancelled by the caller" in outcome.detail
    assert link.sent_of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_OPERATION_CANCELLED


class RequestsForever(ScriptedVessel):
    """Asks for item 0 again after every item 0."""

    def on_item(self, gcs, msg, now):
        return [mavlink.MAVLink_mission_request_int_message(*gcs, 0, msg.mission_type)]


def test_a_vessel_that_asks_for_the_same_item_forever_is_given_up_on():
    vessel = RequestsForever()
    client, link = client_for(vessel)

    outcome = client.upload(mission())

    assert outcome.result is MissionResult.TIMEOUT
    assert f"answered {MAX_ANSWERS_WITHOUT_PROGRESS} times" in outcome.detail
    assert len(link.sent_of("MISSION_ITEM_INT")) == MAX_ANSWERS_WITHOUT_PROGRESS + 1
    assert link.sent_of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_OPERATION_CANCELLED


@pytest.mark.parametrize(
    "mission_type",
    [mavlink.MAV_MISSION_TYPE_FENCE, mavlink.MAV_MISSION_TYPE_RALLY],
    ids=["fence", "rally"],
)
def test_fence_and_rally_uploads_carry_their_mission_type_and_no_placeholder(mission_type):
    vessel = ScriptedVessel()
    client, link = client_for(vessel)
    items = fence(mission_type=mission_type)

    outcome = client.upload(items, mission_type=mission_type)

    assert outcome.ok, outcome
    assert holds(vessel, items, mission_type)
    assert vessel.missions[0] == []
    assert {msg.mission_type for msg in link.sent if hasattr(msg, "mission_type")} == {mission_type}


class AlsoTalksAboutOtherMissions(ScriptedVessel):
    """Interleaves requests of another mission_type, and of other systems and components."""

    def _request_next(self, now):
        request = super()._request_next(now)
        self.noise = [
            mavlink.MAVLink_mission_request_int_message(*self._receiving.gcs, 99, 2),
            (mavlink.MAVLink_mission_request_int_message(255, 190, 98, 0), 7, 1),
            (mavlink.MAVLink_mission_ack_message(255, 190, 1, 0), 1, 154),
        ]
        return request

    def on_item(self, gcs, msg, now):
        return self.noise + super().on_item(gcs, msg, now)


def test_ignores_other_mission_types_systems_and_components():
    vessel = AlsoTalksAboutOtherMissions()
    client, _ = client_for(vessel)

    outcome = client.upload(mission())

    assert outcome.ok, outcome
    assert holds(vessel, outcome.items)


_RANGES = {
    "uint8_t": (0, 2**8 - 1),
    "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
}
_PROTOCOL = {"MISSION", "COMMAND_ACK"}


def random_message(rng: random.Random) -> mavlink.MAVLink_message:
    """A message of a random type of the ardupilotmega set, every field random."""
    cls = rng.choice(list(mavlink.mavlink_map.values()))
    values = []
    for name, kind in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        length = cls.array_lengths[cls.ordered_fieldnames.index(name)]

        def value(kind: str = kind):
            if kind in ("float", "double"):
                return rng.uniform(-1e6, 1e6)
            return rng.randint(*_RANGES[kind])

        if kind == "char":
            values.append(bytes(rng.choice(b"abcdefgh") for _ in range(max(length, 1))))
        elif length:
            values.append([value() for _ in range(length)])
        else:
            values.append(value())
    return cls(*values)


class Chatty(ScriptedVessel):
    """Sends random messages of every type (from others too) and garbage with every answer."""

    def __init__(self, seed: int) -> None:
        super().__init__(position_e7=(470000000, 80000000))
        self.rng = random.Random(seed)

    def chatter(self) -> list:
        out = []
        for _ in range(3):
            msg = random_message(self.rng)
            if any(msg.get_type().startswith(p) for p in _PROTOCOL):
                out.append((msg, self.rng.choice([2, 200]), self.rng.randint(0, 255)))
            else:
                out.append(msg)
        out.append(bytes(self.rng.randrange(256) for _ in range(self.rng.randint(1, 40))))
        return out

    def on_message(self, msg, now):
        return self.chatter() + super().on_message(msg, now)

    def on_time(self, now):
        return self.chatter() + super().on_time(now)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_does_not_crash_on_random_messages_and_garbage(seed):
    vessel = Chatty(seed)
    client, _ = client_for(vessel)

    outcome = client.upload(mission(), verify=True)

    assert outcome.ok, outcome
    assert holds(vessel, outcome.items)


@pytest.mark.parametrize(
    ("items", "mission_type", "message"),
    [
        (mission(1), 7, "mission_type 7 is not one of MISSION (0), FENCE (1), RALLY (2)"),
        (fence(), 0, "item 0 has mission_type 1, the upload is for mission_type 0"),
        ([replace(mission(1)[0], x=2**31)], 0, "item 0: x/y (2147483648, 80000000) do not fit"),
        ([replace(mission(1)[0], command=70000)], 0, "item 0: command 70000 or frame 3 out of"),
        (mission(1) * 40000, 0, "80000 items, at most 65535"),
    ],
    ids=["mission-type", "mixed-types", "x-range", "command-range", "too-many"],
)
def test_bad_input_is_refused_before_anything_is_sent(items, mission_type, message):
    vessel = ScriptedVessel()
    client, link = client_for(vessel)

    outcome = client.upload(items, mission_type=mission_type)

    assert outcome.result is MissionResult.INVALID_INPUT
    assert outcome.detail.startswith(message)
    assert link.sent == []


def test_progress_is_reported_without_holding_a_lock():
    vessel = ScriptedVessel()
    client, _ = client_for(vessel)
    seen, nested = [], []

    def progress(done: int, total: int) -> None:
        seen.append((done, total))
        nested.append(client.upload(mission(1)).result)  # would deadlock under a lock
        assert client.state.heartbeat_at_s is not None

    outcome = client.upload(mission(), progress=progress)

    assert outcome.ok, outcome
    assert seen == [(k, 11) for k in range(1, 12)]
    assert set(nested) == {MissionResult.BUSY}


def test_cancel_from_the_progress_callback_tells_the_vessel():
    vessel = ScriptedVessel()
    client, link = client_for(vessel)

    def progress(done: int, total: int) -> None:
        if done == 3:
            client.cancel()

    outcome = client.upload(mission(), progress=progress)

    assert outcome.result is MissionResult.CANCELLED
    assert link.sent_of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert vessel.missions[0] == []


class StoresAltered(ScriptedVessel):
    """Accepts the upload but stores item 4 with another command (a vessel that rewrites items)."""

    def on_item(self, gcs, msg, now):
        out = super().on_item(gcs, msg, now)
        if self._receiving is None and self.missions[0]:
            self.missions[0][4] = replace(self.missions[0][4], command=mavlink.MAV_CMD_NAV_LAND)
        return out


def test_verify_downloads_and_names_the_first_difference():
    vessel = StoresAltered()
    client, _ = client_for(vessel)

    outcome = client.upload(mission(), verify=True)

    assert outcome.result is MissionResult.MISMATCH
    assert outcome.detail.startswith(
        "vessel accepted the upload, but downloaded back, item 4 differs"
    )


def test_verify_succeeds_when_the_vessel_holds_the_mission():
    vessel = ScriptedVessel()
    client, link = client_for(vessel)

    outcome = client.upload(mission(), verify=True)

    assert outcome.ok, outcome
    assert outcome.detail == "vessel accepted 11 items and holds them"
    assert link.sent_of("MISSION_REQUEST_LIST")


def test_timeouts_are_the_spec_defaults():
    assert Timeouts() == Timeouts(timeout_s=1.5, item_timeout_s=0.25, retries=5)


def test_timeout_s_bounds_the_whole_call_and_tells_the_vessel():
    vessel = GoesQuiet(after_items=4)
    client, link = client_for(vessel)
    started = link.clock.now()

    outcome = client.upload(mission(), timeout_s=4.0)

    assert outcome.result is MissionResult.TIMEOUT
    assert outcome.detail == "not done within the call's 4 s"
    assert outcome.step is UploadStep.SEND_ITEMS
    assert link.clock.now() - started == pytest.approx(4.0, abs=0.11)
    assert link.sent_of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_OPERATION_CANCELLED


def test_timeout_s_also_bounds_the_wait_for_a_heartbeat():
    client, _ = client_for(ScriptedVessel(heartbeat_period_s=None), heartbeat_timeout_s=5.0)

    outcome = client.upload(mission(), timeout_s=1.5)

    assert str(outcome) == "no heartbeat: none from system 1 component 1 within 1.5 s"
