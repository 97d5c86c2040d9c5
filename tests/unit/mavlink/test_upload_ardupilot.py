"""The client's upload against the simulator's mission server (ArduPilot's MissionItemProtocol:
the mission written in place as it comes, a cancel ignored, 8 s to give up), in fake time."""

from __future__ import annotations

import math
from dataclasses import replace

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink import MissionResult
from mission_planner.mavlink.transfer import UploadStep
from protocol.missions import deg_to_e7
from sim.mission_server import UPLOAD_TIMEOUT_S
from tests.support.ardupilot_vessel import ArduPilotMissionVessel
from tests.support.fake_link import client_for
from tests.support.missions import mission


def fields(items) -> list[tuple[int, int, int]]:
    return [(item.command, item.x, item.y) for item in items]


OLD = mission(5)  # 10 items: five slots, 10 m apart
NEW = [replace(item, x=item.x + deg_to_e7(0.01)) for item in mission(3)]  # 6, 1.1 km north


def vessel_holding_old() -> ArduPilotMissionVessel:
    vessel = ArduPilotMissionVessel()
    client, _ = client_for(vessel)
    assert client.upload(OLD).ok
    assert vessel.held() == fields(OLD)
    return vessel


def test_a_lost_final_ack_is_settled_by_a_download_though_the_resent_item_gets_an_error():
    lost = {"acks": 0}

    def drop(msg):  # the first ACCEPTED is lost; ArduPilot then answers the resent last item
        if msg.get_type() == "MISSION_ACK" and msg.type == 0 and lost["acks"] == 0:
            lost["acks"] += 1
            return True
        return False

    vessel = ArduPilotMissionVessel(drop=drop)
    client, link = client_for(vessel)

    outcome = client.upload(OLD)

    assert outcome.ok, outcome
    assert link.sent_of("MISSION_REQUEST_LIST")
    assert vessel.held() == fields(OLD)


def test_a_cancelled_upload_leaves_the_new_items_it_got_and_the_same_client_uploads_again():
    vessel = vessel_holding_old()
    client, link = client_for(vessel)
    vessel.on_request = lambda msg: client.cancel() if msg.seq == 3 else None

    outcome = client.upload(NEW)

    assert outcome.result is MissionResult.CANCELLED
    assert "the vessel may hold part of the new mission" in outcome.detail
    assert link.sent_of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    # ArduPilot took the count (7, home included) and items 0-2: new slot items 1-2, old 3-6.
    assert vessel.held() == fields(NEW[:2] + OLD[2:6])
    assert vessel.server.uploading()  # the cancel is ignored: it waits for item 3
    download = client.download()
    assert download.result is MissionResult.DENIED
    vessel.on_request = lambda msg: None
    assert client.upload(NEW).ok  # the same ground station may start again
    assert vessel.held() == fields(NEW)


def test_requests_of_the_cancelled_upload_still_open_do_not_take_the_next_uploads_items():
    vessel = vessel_holding_old()
    client, link = client_for(vessel)
    vessel.on_request = lambda msg: client.cancel() if msg.seq == 3 else None
    assert client.upload(NEW).result is MissionResult.CANCELLED
    vessel.on_request = lambda msg: None
    cancelled_at = link.clock.now()
    # MISSION_COUNT is lost until the vessel has asked again for item 3 of the open upload.
    vessel.lose = lambda msg: (
        msg.get_type() == "MISSION_COUNT" and link.clock.now() < cancelled_at + 1.5
    )
    newer = [replace(item, y=item.y + deg_to_e7(0.01)) for item in NEW]

    outcome = client.upload(newer)

    assert outcome.ok, outcome
    assert vessel.held() == fields(newer)


def test_an_upload_cut_off_leaves_the_boat_the_half_new_mission_after_8_s():
    cut = {"at": math.inf}

    def drop(msg):
        return link.clock.now() >= cut["at"]

    vessel = vessel_holding_old()
    vessel.drop = drop
    client, link = client_for(vessel)
    vessel.on_request = lambda msg: cut.update(at=link.clock.now()) if msg.seq == 4 else None

    outcome = client.upload(NEW)

    assert outcome.result is MissionResult.TIMEOUT
    assert outcome.step is UploadStep.SEND_ITEMS
    assert link.clock.now() - cut["at"] > UPLOAD_TIMEOUT_S
    assert not vessel.server.uploading()
    assert vessel.held() == fields(NEW[:3] + OLD[3:6])
