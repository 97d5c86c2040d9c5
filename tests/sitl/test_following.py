"""The closed loop follows what moves, and gets missions back onto vessels that lost them.

`mission-sim run` and `mission-planner serve` as processes on loopback, as in test_closed_loop.py:
AUVs at survey speed for 1200 sim s; estimates moved under a fleet that is on station; the
simulator restarted under a running daemon.
"""

import contextlib
import signal
import sqlite3
import threading
import tomllib

import numpy as np
import pytest
import tomli_w

from mission_planner.formation import optimize_formation
from mission_planner.loop import (
    DemoRecorder,
    LoopProcesses,
    listening,
    run_demo,
    write_loop_files,
)
from mission_planner.plan import constraint_options, objective_options
from mission_planner.service.bus import ask_status
from mission_planner.service.config import TargetEntry, load_config
from protocol import keys
from protocol.messages import TargetEstimate, encode
from protocol.scenario import load_scenario, write_toml
from protocol.scenarios import scenario_dir
from tests.support.net import wait_for

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(420)]

PAPER_MULTI = scenario_dir() / "paper-multi.toml"
STATION_M = 2.0 + 3.0  # LOIT_RADIUS, plus the GPS slack the status allows


def paper_multi(**changes):
    document = tomllib.loads(PAPER_MULTI.read_text())
    for vessel in document["vessels"]:
        vessel.pop("mavlink")
    document.update(changes)
    return document


def test_auvs_at_1_m_s_are_followed_for_1200_s_near_the_optimal_formation(tmp_path):
    document = paper_multi(ekf={"process_noise": 0.01})
    for target in document["targets"]:
        target["ve"], target["vn"] = 0.8, 0.6
    for vessel in document["vessels"]:
        vessel["max_speed"] = 2.5
    document["planner"]["area"] = [[-2000, -2000], [2000, -2000], [2000, 2000], [-2000, 2000]]
    scenario_path = tmp_path / "moving.toml"
    scenario_path.write_text(tomli_w.dumps(document))

    scenario = load_scenario(scenario_path)
    run = run_demo(scenario, tmp_path / "run", speed="20", duration_s=1200.0, window_s=300.0)
    summary, recorder = run.summary, run.recorder

    targets = np.array([recorder.truth[t][1:] for t in recorder.target_ids])
    assert np.hypot(*(targets[0] - (-20.0, -20.0))) > 1100.0  # they went far
    noise = scenario.noise.model()
    depth = np.array([t.depth for t in scenario.targets])
    formation = np.array([summary.formation_after[v] for v in recorder.vessel_ids])
    optimum = optimize_formation(
        formation,
        targets,
        depth,
        noise,
        seed=0,
        **objective_options(scenario.planner),
        **constraint_options(scenario.planner),
    ).objective
    assert summary.objective_after > optimum - 1.0
    assert summary.replans >= 5
    drift_times = [plan.time for plan in recorder.plans if plan.reason.startswith("drift")]
    assert max(drift_times) > 1200.0 - 300.0  # still replanning at the end
    assert summary.error_after < 3.0 * summary.crlb_after  # the last 300 s


class EstimatePublisher:
    """Puts TargetEstimates for ``positions`` (which the test may change) every 0.2 s, timed by
    the simulator's clock, as a tracker of static targets would."""

    def __init__(self, session, namespace, recorder, positions):
        self.positions = dict(positions)
        self._session, self._namespace, self._recorder = session, namespace, recorder
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc_info):
        self._stop.set()
        self._thread.join()

    def _run(self):
        while not self._stop.wait(0.2):
            for target, (east, north) in list(self.positions.items()):
                estimate = TargetEstimate(
                    target=target,
                    time=self._recorder.time_s,
                    east=east,
                    north=north,
                    depth=50.0,
                    covariance=((0.04, 0.0), (0.0, 0.04)),
                )
                self._session.put(keys.target_estimate(self._namespace, target), encode(estimate))


def planned_for(files, targets):
    """Point the loop's planner config at other target ids (the ones this test publishes)."""
    config = load_config(files.planner_config)
    policy = config.policy.model_copy(update={"min_interval_s": 5.0})
    entries = [TargetEntry(id=target) for target in targets]
    write_toml(
        config.model_copy(update={"targets": entries, "policy": policy}), files.planner_config
    )


def status_of(session, namespace):
    with contextlib.suppress(Exception):
        return ask_status(session, namespace, timeout_s=2.0)
    return None


def on_station(session, namespace, recorder, *, other_than=None):
    """Every vessel says it is on station for the plan (one other than ``other_than``), and its
    latest true position agrees."""
    status = status_of(session, namespace)
    if status is None or status.plan is None or status.plan.plan_id == other_than:
        return False
    slots = {slot.vessel: (slot.east, slot.north) for slot in status.plan.slots}
    tracks = {vessel: recorder.tracks.get(vessel, [])[-1:] for vessel in slots}
    return all(v.mission == "on station" for v in status.vessels) and all(
        track and np.hypot(*(np.array(track[0][1:]) - slots[vessel])) <= STATION_M
        for vessel, track in tracks.items()
    )


TARGETS = {"tgt1": (-20.0, -20.0), "tgt2": (10.0, -15.0), "tgt3": (5.0, 25.0)}


def test_a_fleet_on_station_goes_to_its_new_slots_when_the_targets_move(tmp_path):
    files = write_loop_files(load_scenario(PAPER_MULTI), tmp_path)
    planned_for(files, TARGETS)
    scenario = load_scenario(files.scenario)
    namespace = scenario.zenoh.namespace
    recorder = DemoRecorder([t.id for t in scenario.targets], [v.id for v in scenario.vessels])
    with (
        LoopProcesses(files, tmp_path, speed="20", duration_s=3000.0) as loop,
        listening(files, recorder, namespace) as session,
        EstimatePublisher(session, namespace, recorder, TARGETS) as publisher,
    ):
        loop.start_sim()
        loop.start_planner()
        assert wait_for(
            lambda: on_station(session, namespace, recorder), timeout_s=60.0, poll_s=0.5
        ), loop.log("planner")
        first = status_of(session, namespace).plan
        stations = {vessel: recorder.position(vessel) for vessel in recorder.vessel_ids}
        publisher.positions = {t: (e + 40.0, n + 30.0) for t, (e, n) in TARGETS.items()}
        assert wait_for(
            lambda: on_station(session, namespace, recorder, other_than=first.plan_id),
            timeout_s=60.0,
            poll_s=0.5,
        ), loop.log("planner")
        moved = status_of(session, namespace).plan
        loop.check()
    assert moved.reason.startswith("drift")
    # F is the same wherever formation and targets are: the new formation is as good as the first.
    assert moved.objective > first.objective - 0.15
    went = [np.hypot(*np.subtract(recorder.position(v), stations[v])) for v in stations]
    assert np.mean(went) > 25.0  # the fleet went with the targets (50 m), and is on station


def test_a_restarted_simulator_gets_its_missions_uploaded_again(tmp_path):
    files = write_loop_files(load_scenario(PAPER_MULTI), tmp_path)
    planned_for(files, TARGETS)
    scenario = load_scenario(files.scenario)
    namespace = scenario.zenoh.namespace
    recorder = DemoRecorder([t.id for t in scenario.targets], [v.id for v in scenario.vessels])
    with (
        LoopProcesses(files, tmp_path, speed="20", duration_s=3000.0) as loop,
        listening(files, recorder, namespace) as session,
        EstimatePublisher(session, namespace, recorder, TARGETS),
    ):
        loop.start_sim()
        loop.start_planner()
        assert wait_for(
            lambda: on_station(session, namespace, recorder), timeout_s=60.0, poll_s=0.5
        ), loop.log("planner")
        plan = status_of(session, namespace).plan
        stopped_at_s, seen = recorder.time_s, len(recorder.tracks["asv1"])
        loop.sim.send_signal(signal.SIGTERM)
        assert loop.sim.wait(30) == 0
        loop.start_sim()  # the vessels come back where they started, with no mission
        assert wait_for(  # the truth of the new run is heard
            lambda: any(t < stopped_at_s for t, _, _ in recorder.tracks["asv1"][seen:]),
            timeout_s=30.0,
        )

        def uploaded_again():
            with sqlite3.connect(tmp_path / "planner.sqlite") as db:
                rows = db.execute(
                    "SELECT vessel FROM uploads WHERE plan_id = ? AND result = 'ok'",
                    (plan.plan_id,),
                ).fetchall()
            return sorted(vessel for (vessel,) in rows) == sorted(["asv1", "asv2", "asv3"] * 2)

        assert wait_for(uploaded_again, timeout_s=60.0, poll_s=0.5), loop.log("planner")
        assert wait_for(
            lambda: on_station(session, namespace, recorder), timeout_s=60.0, poll_s=0.5
        ), (status_of(session, namespace), {v: t[-1] for v, t in recorder.tracks.items()})
        assert status_of(session, namespace).plan.plan_id == plan.plan_id
