"""Download, clear and set-current against a scripted vessel, in fake time."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink import MissionResult
from mission_planner.mavlink.transfer import (
    ClearStep,
    DownloadStep,
    SetCurrentStep,
    SetCurrentTransfer,
)
from protocol.missions import item_message
from tests.support.boat import SimulatedBoat
from tests.support.fake_link import client_for
from tests.support.missions import fence, mission
from tests.support.vessel import ScriptedVessel


def vessel_holding(items: list, mission_type: int = 0, **kwargs: object) -> ScriptedVessel:
    vessel = ScriptedVessel(**kwargs)
    vessel.missions[mission_type] = list(items)
    return vessel


@pytest.mark.parametrize(
    ("items", "mission_type"),
    [(mission(), 0), (fence(), 1), (fence(mission_type=2), 2)],
    ids=["mission", "fence", "rally"],
)
def test_downloads_the_items_in_order_and_acknowledges(items, mission_type):
    vessel = vessel_holding(items, mission_type)
    client, link = client_for(vessel)

    outcome = client.download(mission_type=mission_type)

    assert outcome.ok, outcome
    assert len(outcome.items) == len(items)
    assert all(a.same_as(b) for a, b in zip(items, outcome.items, strict=True))
    assert [msg.seq for msg in link.sent_of("MISSION_REQUEST_INT")] == list(range(len(items)))
    ack = link.sent_of("MISSION_ACK")[-1]
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_ACCEPTED, mission_type)


def test_an_empty_mission_is_acknowledged_without_requests():
    client, link = client_for(ScriptedVessel())

    outcome = client.download()

    assert outcome.ok
    assert outcome.items == ()
    assert not link.sent_of("MISSION_REQUEST_INT")
    assert link.sent_of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_ACCEPTED


class DropsItem(ScriptedVessel):
    """Never answers the request for item ``seq`` the first ``times`` times."""

    def __init__(self, seq: int, times: int, **kwargs: object) -> None:
        super().__init__(**kwargs)
        self.seq, self.times = seq, times

    def on_message(self, msg, now):
        if msg.get_type() == "MISSION_REQUEST_INT" and msg.seq == self.seq and self.times > 0:
            self.times -= 1
            return []
        return super().on_message(msg, now)


def test_re_requests_a_lost_item():
    vessel = DropsItem(seq=3, times=2)
    vessel.missions[0] = mission()
    client, link = client_for(vessel)

    outcome = client.download()

    assert outcome.ok, outcome
    assert [msg.seq for msg in link.sent_of("MISSION_REQUEST_INT")].count(3) == 3


@pytest.mark.parametrize(
    ("autopilot", "received"),
    [(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 9), (mavlink.MAV_AUTOPILOT_GENERIC, 3)],
    ids=["ardupilot-window", "one-at-a-time"],
)
def test_gives_up_on_an_item_that_never_comes_naming_it(autopilot, received):
    vessel = DropsItem(seq=3, times=100, autopilot=autopilot)
    vessel.missions[0] = mission()
    client, link = client_for(vessel)

    outcome = client.download()

    assert outcome.result is MissionResult.TIMEOUT
    assert outcome.step is DownloadStep.REQUEST_ITEMS
    assert outcome.detail == f"no item 3 after 6 requests ({received} of 10 received)"
    assert len(outcome.items) == 3  # the items before the gap
    assert [msg.seq for msg in link.sent_of("MISSION_REQUEST_INT")].count(3) == 6


class SendsStaleItems(ScriptedVessel):
    """Answers every request with the item asked for plus a stale one and an unrequested one."""

    def on_message(self, msg, now):
        out = super().on_message(msg, now)
        if msg.get_type() == "MISSION_REQUEST_INT" and 0 < msg.seq < len(self.missions[0]) - 1:
            gcs = (msg.get_srcSystem(), msg.get_srcComponent())
            items = self.missions[0]
            out = [
                item_message(items[msg.seq - 1], msg.seq - 1, *gcs),
                item_message(items[msg.seq + 1], msg.seq + 1, *gcs),
                *out,
            ]
        return out


def test_items_that_were_not_asked_for_are_ignored():
    items = mission()
    client, _ = client_for(vessel_holding(items))

    outcome = client.download()

    assert outcome.ok, outcome
    assert all(a.same_as(b) for a, b in zip(items, outcome.items, strict=True))


class NoCount(ScriptedVessel):
    def on_message(self, msg, now):
        return [] if msg.get_type() == "MISSION_REQUEST_LIST" else super().on_message(msg, now)


def test_no_count_gives_up_after_the_retries():
    client, link = client_for(NoCount())

    outcome = client.download()

    assert outcome.result is MissionResult.TIMEOUT
    assert outcome.step is DownloadStep.REQUEST_LIST
    assert len(link.sent_of("MISSION_REQUEST_LIST")) == 6


class DeniesDownload(ScriptedVessel):
    def on_message(self, msg, now):
        if msg.get_type() == "MISSION_REQUEST_LIST":
            gcs = (msg.get_srcSystem(), msg.get_srcComponent())
            return [self._ack(gcs, mavlink.MAV_MISSION_DENIED, msg.mission_type)]
        return super().on_message(msg, now)


def test_a_nack_ends_the_download_naming_its_result():
    client, _ = client_for(DeniesDownload())

    outcome = client.download()

    assert outcome.result is MissionResult.DENIED
    assert str(outcome).startswith("MAV_MISSION_DENIED: vessel answered MAV_MISSION_DENIED")


class CountChanges(ScriptedVessel):
    def on_message(self, msg, now):
        out = super().on_message(msg, now)
        if msg.get_type() == "MISSION_REQUEST_INT" and msg.seq == 1:
            gcs = (msg.get_srcSystem(), msg.get_srcComponent())
            out.append(mavlink.MAVLink_mission_count_message(*gcs, 3, 0))
        return out


def test_a_count_that_changes_mid_download_is_a_protocol_error():
    vessel = CountChanges()
    vessel.missions[0] = mission()
    client, link = client_for(vessel)

    outcome = client.download()

    assert outcome.result is MissionResult.PROTOCOL_ERROR
    assert link.sent_of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_OPERATION_CANCELLED


@pytest.mark.parametrize("mission_type", [0, 1, 2], ids=["mission", "fence", "rally"])
def test_clear_removes_the_mission_type_and_ends_on_the_ack(mission_type):
    vessel = ScriptedVessel()
    vessel.missions = {0: mission(), 1: fence(), 2: fence(mission_type=2)}
    client, _ = client_for(vessel)

    outcome = client.clear(mission_type=mission_type)

    assert outcome.ok, outcome
    assert outcome.step is ClearStep.SEND_CLEAR
    assert vessel.missions[mission_type] == []
    assert all(vessel.missions[other] for other in {0, 1, 2} - {mission_type})


class NacksClear(ScriptedVessel):
    def on_message(self, msg, now):
        if msg.get_type() == "MISSION_CLEAR_ALL":
            gcs = (msg.get_srcSystem(), msg.get_srcComponent())
            return [self._ack(gcs, mavlink.MAV_MISSION_ERROR, msg.mission_type)]
        return super().on_message(msg, now)


def test_a_refused_clear_names_the_result():
    client, _ = client_for(NacksClear())

    outcome = client.clear()

    assert outcome.result is MissionResult.ERROR
    assert "MAV_MISSION_ERROR" in str(outcome)


class IgnoresClear(ScriptedVessel):
    def on_message(self, msg, now):
        return [] if msg.get_type() == "MISSION_CLEAR_ALL" else super().on_message(msg, now)


def test_an_unanswered_clear_is_resent_then_times_out():
    client, link = client_for(IgnoresClear())

    outcome = client.clear()

    assert outcome.result is MissionResult.TIMEOUT
    assert len(link.sent_of("MISSION_CLEAR_ALL")) == 6


def test_set_current_ends_when_mission_current_names_the_item():
    vessel = vessel_holding(mission())
    client, _ = client_for(vessel)

    outcome = client.set_current(3)

    assert outcome.ok, outcome
    assert outcome.step is SetCurrentStep.SEND_SET_CURRENT
    assert vessel.current_seq == 3
    assert client.state.mission_current_seq == 3


def test_set_current_to_an_item_the_vessel_lacks_times_out():
    # The vessel refuses by keeping its current item (ArduPilot says why in a STATUSTEXT).
    vessel = vessel_holding(mission(1))
    client, link = client_for(vessel)

    outcome = client.set_current(7)

    assert outcome.result is MissionResult.TIMEOUT
    assert "no MISSION_CURRENT naming item 7" in outcome.detail
    assert len(link.sent_of("MISSION_SET_CURRENT")) == 6


def test_set_current_refuses_a_sequence_out_of_range():
    transfer = SetCurrentTransfer(70000, target_system=1, target_component=1)

    assert transfer.outcome.result is MissionResult.INVALID_INPUT
    assert transfer.start(0.0) == []


class ClearedMidDownload(SimulatedBoat):
    """The simulator's boat, whose mission another ground station clears once ours has item 1:
    the requests after it are out of range, answered as ArduPilot answers them (MISSION_COUNT with
    the real count, then MISSION_ACK ERROR)."""

    def on_message(self, msg, now):
        out = super().on_message(msg, now)
        if msg.get_type() == "MISSION_REQUEST_INT" and msg.seq == 1:
            assert self.autopilot.server.clear(mavlink.MAV_MISSION_TYPE_MISSION)
        return out


def test_a_download_the_vessel_shortens_meanwhile_says_both_counts():
    boat = ClearedMidDownload()
    client, link = client_for(boat)
    assert client.upload(mission(2)).ok  # 5 items on the vessel, home included

    outcome = client.download()

    assert outcome.result is MissionResult.PROTOCOL_ERROR
    assert outcome.detail == "vessel announced 0 items after announcing 5"
    assert len(outcome.items) == 2  # home and item 1, before the clear
    assert link.sent_of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_OPERATION_CANCELLED
