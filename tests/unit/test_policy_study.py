"""The policy study (sim.policy_study) with the planner's solve service in this process: fleets
that move as each policy commands, batched over runs, against the truth and the PCRLB."""

from __future__ import annotations

import copy
import io
import tomllib

import numpy as np
import pytest
from rich.console import Console

from mission_planner.service.solve import answer
from protocol.messages import SolveReply, SolveRequest
from protocol.scenario import parse_scenario
from protocol.scenarios import scenario_dir
from sim.montecarlo import posterior_crlb, study_from_scenario
from sim.policy_cli import print_policies
from sim.policy_study import PolicyStudy, PosteriorBound, run_policy

PAPER = tomllib.loads((scenario_dir() / "paper-multi.toml").read_text())


def moving(speed: float = 1.0, **ekf: float):
    """The paper's three AUVs heading east together at ``speed``, vessels of 2.5 m/s."""
    data = copy.deepcopy(PAPER)
    for target in data["targets"]:
        target["ve"] = speed
    for vessel in data["vessels"]:
        vessel["max_speed"] = 2.5
    data["planner"] = {"starts": 4, "max_range": 1000.0}
    data["ekf"] = {"process_noise": 0.01, "initial_velocity_std": 2.0, **ekf}
    data["policy"] = {"min_interval_s": 20.0}
    return parse_scenario(data)


class Counting:
    """The solve service in this process, counting the requests and their cases."""

    def __init__(self) -> None:
        self.requests: list[SolveRequest] = []

    def __call__(self, request: SolveRequest) -> SolveReply:
        self.requests.append(request)
        return answer(request)


def test_static_targets_held_formation_reaches_its_slots_and_tracks_at_the_bound():
    data = copy.deepcopy(PAPER)
    data["ekf"] = {"process_noise": 1e-4}
    study = PolicyStudy(parse_scenario(data), runs=6, duration_s=240.0, seed=1)
    stats = run_policy(study, "static", answer)
    assert stats.plans == 1.0 and stats.undefined is None and stats.started == 1.0
    # The vessels went to the optimal formation (the README's slots) and stayed there.
    slots = np.array([[-49.20, 17.45], [13.10, 65.97], [51.32, -0.24]])
    final = stats.tracks[-1]
    assert np.max(np.min(np.linalg.norm(final[:, None] - slots[None], axis=-1), axis=1)) < 6.0
    assert 0.7 < stats.final_rmse / stats.final_pcrlb_rmse < 1.4
    assert stats.rmse < stats.error_t[0]


def test_the_bound_for_vessels_that_hold_is_the_montecarlo_posterior_crlb():
    """Two forms of Tichavsky's recursion (sim.montecarlo.posterior_crlb and the study's, run as
    the EKF's update with zero innovation) agree along static vessels."""
    data = copy.deepcopy(PAPER)
    data["ekf"] = {"process_noise": 0.01, "initial_velocity_std": 0.5}
    for target in data["targets"]:
        target["ve"] = 0.3
    scenario = parse_scenario(data)
    formation = np.array([[-49.20, 17.45], [13.10, 65.97], [51.32, -0.24]])
    montecarlo = study_from_scenario(scenario, runs=1, duration_s=60.0, seed=0)
    expected = posterior_crlb(montecarlo, formation)
    study = PolicyStudy(scenario, runs=2, duration_s=60.0, seed=0)
    vessels = np.broadcast_to(formation, (2, 3, 2))
    bound = PosteriorBound(study, vessels)
    for k, t in enumerate(montecarlo.times_s):
        truth = montecarlo.truth(t)
        got = bound.update(t, truth, vessels, np.ones((2, 3, 3), dtype=bool))
        np.testing.assert_allclose(got, np.broadcast_to(expected[k], (2, 3)), rtol=1e-9)


def test_replan_follows_moving_targets_and_static_falls_behind():
    study = PolicyStudy(moving(1.0), runs=2, duration_s=160.0, seed=2)
    static = run_policy(study, "static", answer)
    replan = run_policy(study, "replan", answer)
    assert static.plans == 1.0 and replan.plans >= 3.0
    assert replan.travel > static.travel + 100.0
    assert replan.final_rmse < 0.5 * static.final_rmse
    assert replan.solve_errors == 0


def test_horizon_replans_every_period_in_one_batch_per_ping_and_tracks_moving_targets():
    study = PolicyStudy(moving(1.5), runs=4, duration_s=120.0, seed=3)
    counting = Counting()
    stats = run_policy(study, "horizon", counting)
    assert stats.plans == pytest.approx(12.0, abs=1.0)  # every 10 s of 120
    # One request per planning ping, carrying every run that is due (no request per run).
    assert len(counting.requests) == pytest.approx(12, abs=1)
    assert all(len(r.cases) == 4 and r.kind == "horizon" for r in counting.requests)
    assert stats.undefined is None and stats.solve_errors == 0
    assert stats.final_rmse < 1.5 and stats.rmse < 2.0 * stats.pcrlb_rmse
    # The vessels kept up with the AUVs: 120 s at 1.5 m/s is 180 m east.
    assert np.mean(stats.tracks[-1, :, 0]) - np.mean(stats.tracks[0, :, 0]) > 120.0


def test_every_policy_sees_the_same_draws_until_its_first_plan():
    study = PolicyStudy(moving(1.0), runs=3, duration_s=20.0, seed=4)
    first = [run_policy(study, policy, answer).error_t[0] for policy in ("static", "horizon")]
    assert first[0] == first[1]
    other = PolicyStudy(moving(1.0), runs=3, duration_s=20.0, seed=5)
    assert run_policy(other, "static", answer).error_t[0] != first[0]


def test_one_vessel_held_still_is_unobservable_and_one_that_moves_is_not():
    data = copy.deepcopy(PAPER)
    data["targets"] = [{"id": "auv1", "east": 0.0, "north": 0.0, "depth": 50.0, "vn": 1.0}]
    data["vessels"] = [{"id": "asv1", "sysid": 1, "east": -60.0, "north": -40.0, "max_speed": 2.5}]
    data["planner"] = {"max_range": 1000.0}
    data["ekf"] = {"process_noise": 0.01, "initial_velocity_std": 1.0, "launch_std": 5.0}
    study = PolicyStudy(parse_scenario(data), runs=3, duration_s=150.0, seed=6)
    static = run_policy(study, "static", answer)
    assert static.plans == 0.0 and static.travel == 0.0
    assert static.last_reason == "waiting for vessels: 1 online, 2 needed"
    assert static.undefined is not None and static.undefined.startswith("unobservable")
    assert static.unobservable_runs == 3 and np.isnan(static.rmse)
    horizon = run_policy(study, "horizon", answer)
    assert horizon.undefined is None and horizon.travel > 200.0
    # Localised as well as its path's geometry allows (the paths at 0.8 of its 2.5 m/s, as the
    # daemon plans them: a final PCRLB of 5.4 m here, 3.6 m at full speed).
    assert horizon.final_rmse < 1.3 * horizon.final_pcrlb_rmse < 10.0


def test_a_fleet_whose_ranges_never_fix_a_target_has_no_estimate_to_plan_from():
    data = copy.deepcopy(PAPER)
    for vessel, east in zip(data["vessels"], (-60.0, 0.0, 60.0), strict=True):
        vessel["east"], vessel["north"] = east, -80.0  # on one line: the mirror ambiguity
    study = PolicyStudy(parse_scenario(data), runs=2, duration_s=20.0, seed=0)
    counting = Counting()
    stats = run_policy(study, "replan", counting)
    assert not counting.requests and stats.started == 0.0
    assert stats.undefined is not None and stats.undefined.startswith("no filter started")
    console = Console(file=io.StringIO(), width=200)
    print_policies(console, [stats], 1.0)
    printed = console.file.getvalue()
    assert "replan: no plan: the planner was never asked (no estimate yet)" in printed
    assert "None" not in printed


def test_a_filter_lost_at_a_lane_end_starts_again_and_the_study_counts_it():
    """An AUV at 1.5 m/s that turns east after 60 s, tracked by filters that believe in straight
    lines (q = 1e-4): each overshoots the turn and its gate then refuses the ranges of the three
    vessels; without re-initialisation it coasts on, with it it is back on the AUV."""
    data = copy.deepcopy(PAPER)
    data["targets"] = [
        {
            "id": "auv1",
            "east": 0.0,
            "north": 0.0,
            "depth": 50.0,
            "speed": 1.5,
            "waypoints": [[0.0, 90.0], [300.0, 90.0]],
        }
    ]
    data["ekf"] = {"process_noise": 1e-4, "initial_velocity_std": 2.0, "launch_std": 1.0}
    data["planner"] = {"starts": 2, "max_range": 1000.0}
    results = {}
    for lost_after_s in (3600.0, 5.0):
        data["ekf"]["lost_after_s"] = lost_after_s
        study = PolicyStudy(parse_scenario(data), runs=3, duration_s=120.0, seed=7)
        results[lost_after_s] = run_policy(study, "static", answer)
    coasting, restarting = results[3600.0], results[5.0]
    assert coasting.reinitialised == 0 and coasting.final_rmse > 30.0
    assert restarting.reinitialised >= 3  # every run's filter, at the turn
    assert restarting.final_rmse < 2.0
