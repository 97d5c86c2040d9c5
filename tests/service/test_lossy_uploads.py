"""The daemon's vessel workers over lossy UDP links to ArduPilot's upload (the simulator's mission
server: items written in place, a cancel ignored, 8 s to give up), plans superseding each other
mid-upload."""

from __future__ import annotations

import contextlib
from dataclasses import replace

import pytest

from mission_planner.mavlink import ConnectionTransport, MissionClient
from mission_planner.service.mavlink_port import MavlinkVesselPort
from mission_planner.service.planlog import PlanLog
from mission_planner.service.worker import VesselWorker, WorkerState
from protocol.missions import deg_to_e7
from protocol.vocabulary import LinkState
from tests.support.ardupilot_vessel import ArduPilotMissionVessel
from tests.support.hosts import LossyUdpProxy, UdpVessel
from tests.support.missions import mission
from tests.support.net import wait_for

pytestmark = [pytest.mark.io, pytest.mark.timeout(240)]

PLANS = 4


def plan_items(plan: int, vessel: int) -> list:
    """Plan ``plan``'s mission for vessel ``vessel``: 5 slots, 100 m apart between plans."""
    north = deg_to_e7(1e-3 * plan + 1e-4 * vessel)
    return [replace(item, x=item.x + north) for item in mission(5)]


def fields(items) -> list[tuple[int, int, int]]:
    return [(item.command, item.x, item.y) for item in items]


def test_every_vessel_ends_with_the_last_plan_over_a_link_that_drops_a_quarter(tmp_path):
    vessels = [ArduPilotMissionVessel(system_id) for system_id in (1, 2, 3)]
    planlog = PlanLog(tmp_path / "plans.sqlite")
    with contextlib.ExitStack() as stack:
        workers = []
        for index, vessel in enumerate(vessels):
            host = stack.enter_context(UdpVessel(vessel))
            proxy = stack.enter_context(
                LossyUdpProxy(host.port, drop=0.25, duplicate=0.1, seed=index)
            )
            transport = stack.enter_context(ConnectionTransport(f"udpout:127.0.0.1:{proxy.port}"))
            port = MavlinkVesselPort(
                f"asv{vessel.system_id}",
                MissionClient(transport.link(vessel.system_id), vessel.system_id),
                arm=False,
            )
            stack.callback(port.close)
            worker = VesselWorker(
                port,
                planlog,
                upload_timeout_s=60.0,
                retries=5,
                backoff_initial_s=0.5,
                backoff_max_s=2.0,
                auto_start=False,
            )
            stack.callback(worker.stop, 30.0)
            worker.start()
            assert wait_for(lambda p=port: p.snapshot().link is LinkState.ONLINE)
            workers.append(worker)

        # Each plan comes while the vessel is midway through the last one's upload: item 3 asked
        # for (it has cut its mission to the new count and written items 0-2).
        plans = dict.fromkeys(range(len(vessels)), 0)

        def supersede(index: int, msg) -> None:
            if msg.seq == 3 and plans[index] < PLANS - 1:
                plans[index] += 1
                workers[index].assign(f"p{plans[index]}", plan_items(plans[index], index))

        for index, (vessel, worker) in enumerate(zip(vessels, workers, strict=True)):
            vessel.on_request = lambda msg, i=index: supersede(i, msg)
            worker.assign("p0", plan_items(0, index))

        last = f"p{PLANS - 1}"
        assert wait_for(
            lambda: all(w.held_plan == last and w.state is WorkerState.UPLOADED for w in workers),
            timeout_s=180.0,
        )
    for index, vessel in enumerate(vessels):
        assert vessel.held() == fields(plan_items(PLANS - 1, index))
        assert not vessel.server.uploading()
    results = [(u.plan_id, u.vessel, u.result, u.detail) for u in planlog.uploads()]
    superseded = [r for r in results if r[2] == "superseded"]
    assert len(superseded) == (PLANS - 1) * len(vessels), results
    # No attempt failed but for a download that ran out of its 6 requests for an item (a lost
    # final ACK is settled by one): a lost final ACK (ArduPilot answers our resent last item
    # with ERROR) is no failure, nor are the requests and answers of a superseded upload that
    # ArduPilot keeps open.
    failed = [r for r in results if r[2] not in ("ok", "superseded")]
    assert all("downloading it back failed: no item" in r[3] for r in failed), failed
    assert [r[0] for r in results if r[2] == "ok"] == [last] * len(vessels)
    planlog.close()
