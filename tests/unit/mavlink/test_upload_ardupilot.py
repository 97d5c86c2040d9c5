"""The client's upload against the simulator's mission server (ArduPilot's MissionItemProtocol:
the mission written in place as it comes, a cancel ignored, 8 s to give up), in fake time."""

from __future__ import annotations

import math
from dataclasses import replace

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink import MissionResult
from mission_planner.mavlink.transfer import UploadStep
from protocol.missions import MissionItem, deg_to_e7
from sim.mission_server import UPLOAD_TIMEOUT_S, MissionServer, Peer
from tests.support.fake_link import client_for
from tests.support.missions import mission

HOME = MissionItem(command=mavlink.MAV_CMD_NAV_WAYPOINT, x=deg_to_e7(47.0), y=deg_to_e7(8.0))


class SimVessel:
    """An ArduPilot boat as far as the mission protocol goes: the simulator's MissionServer, a
    HEARTBEAT a second; ``drop`` says which of its messages the link loses."""

    system_id = 1
    component_id = mavlink.MAV_COMP_ID_AUTOPILOT1

    def __init__(self, drop=lambda msg: False) -> None:
        self.server = MissionServer(self.system_id, self.component_id)
        self.server.set_home(HOME)
        self.drop = drop
        self.on_request = lambda msg: None
        self._next_heartbeat = 0.0

    def next_wakeup(self) -> float:
        return min(self._next_heartbeat, self.server.next_wakeup_s())

    def on_time(self, now: float) -> list:
        out = [o.message for o in self.server.poll(now)]
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0
            out.append(
                mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_SURFACE_BOAT,
                    mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    0,
                    mavlink.MAV_STATE_ACTIVE,
                    3,
                )
            )
        return [msg for msg in out if not self.drop(msg)]

    def on_message(self, msg, now: float) -> list:
        if not msg.get_type().startswith("MISSION_"):
            return []  # the client's HEARTBEAT
        peer = Peer("link", msg.get_srcSystem(), msg.get_srcComponent())
        out = [o.message for o in self.server.handle(msg, peer, now)]
        for reply in out:
            if reply.get_type() == "MISSION_REQUEST":
                self.on_request(reply)
        return [reply for reply in out if not self.drop(reply)]

    def held(self) -> list[tuple[int, int, int]]:
        """The slot items the boat holds (after home): command, latitude, longitude."""
        return [(item.command, item.x, item.y) for item in self.server.items()[1:]]


def fields(items) -> list[tuple[int, int, int]]:
    return [(item.command, item.x, item.y) for item in items]


OLD = mission(5)  # 10 items: five slots, 10 m apart
NEW = [replace(item, x=item.x + deg_to_e7(0.01)) for item in mission(3)]  # 6, 1.1 km north


def vessel_holding_old() -> SimVessel:
    vessel = SimVessel()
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

    vessel = SimVessel(drop)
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
