"""MavlinkVesselPort over a UDP link on loopback to a scripted vessel."""

from __future__ import annotations

import threading

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink import ConnectionTransport, MissionClient
from mission_planner.service.mavlink_port import MavlinkVesselPort
from mission_planner.service.vessels import UPLOAD_CANCELLED, VesselError
from protocol.vocabulary import LinkState
from tests.support.hosts import UdpVessel
from tests.support.missions import mission
from tests.support.net import wait_for
from tests.support.vessel import ScriptedVessel

pytestmark = [pytest.mark.io, pytest.mark.timeout(60)]


class GoesQuietMidUpload(ScriptedVessel):
    """While ``quiet``, takes the first item and is heard no more in the transfer (its link cut,
    or it gave the transfer up), though its heartbeats go on."""

    def __init__(self) -> None:
        super().__init__(request_timeout_s=60.0)
        self.quiet = True
        self.items_heard = 0

    def on_item(self, gcs, msg, now):
        self.items_heard += 1
        return [] if self.quiet else super().on_item(gcs, msg, now)


def test_cancel_upload_ends_a_transfer_the_vessel_no_longer_answers_and_tells_it():
    vessel = GoesQuietMidUpload()
    with (
        UdpVessel(vessel) as host,
        ConnectionTransport(f"udpout:127.0.0.1:{host.port}") as transport,
    ):
        port = MavlinkVesselPort("asv1", MissionClient(transport.link(1), 1), arm=False)
        try:
            port.cancel_upload()  # none in flight: nothing to stop, and the next one goes on
            assert wait_for(lambda: port.snapshot().link is LinkState.ONLINE, timeout_s=10.0)
            failures: list[VesselError] = []

            def upload() -> None:
                try:
                    port.upload_mission(mission(2), timeout_s=30.0)
                except VesselError as exc:
                    failures.append(exc)

            thread = threading.Thread(target=upload)
            thread.start()
            assert wait_for(lambda: vessel.items_heard == 1, timeout_s=10.0)
            port.cancel_upload()
            thread.join(5.0)
            assert not thread.is_alive()
            assert [failure.cause for failure in failures] == [UPLOAD_CANCELLED]
            assert wait_for(
                lambda: any(
                    msg.get_type() == "MISSION_ACK"
                    and msg.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
                    for msg in list(vessel.received)
                ),
                timeout_s=5.0,
            )

            vessel.quiet = False
            port.upload_mission(mission(2), timeout_s=30.0)
            assert vessel.uploads_accepted == 1
        finally:
            port.close()
