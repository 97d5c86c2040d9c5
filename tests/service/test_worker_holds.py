"""The worker's check that a vessel holds its mission (VesselWorker._holds): by what ArduPilot
keeps of each item, so a Rover's read-back holds and another leg speed does not."""

from __future__ import annotations

from dataclasses import replace

from mission_planner.service.planlog import PlanLog
from mission_planner.service.worker import VesselWorker
from protocol.missions import ardupilot_stored, path_mission
from tests.service.fakes import FakeVessel


def test_a_rover_read_back_holds_the_path_and_another_leg_speed_does_not(tmp_path):
    port = FakeVessel("asv1", 0.0, 0.0)
    worker = VesselWorker(
        port,
        PlanLog(tmp_path / "log.sqlite"),
        upload_timeout_s=1.0,
        retries=0,
        backoff_initial_s=1.0,
        backoff_max_s=1.0,
        auto_start=False,
    )
    items = path_mission([(47.0, 8.0), (47.001, 8.0)], [1.5, 0.8])
    port.mission = [ardupilot_stored(item) for item in items]  # param2 0, speeds in frame 0
    assert worker._holds(items) is True

    # the second leg at 1.2 m/s, not 0.8: the same commands and positions (what _holds compared)
    port.mission[2] = replace(port.mission[2], param2=1.2)
    assert worker._holds(items) is False
