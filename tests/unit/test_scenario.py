"""Scenario files: the good ones load, every bad one is refused naming the file and the key."""

import copy
import tomllib
from importlib.resources import files

import numpy as np
import pytest

from mission_planner.service.config import ConfigError, parse_config
from protocol.scenario import ScenarioError, load_scenario, parse_scenario, read_toml, write_toml
from protocol.scenarios import scenario_dir
from sim import targets
from sim.world import World
from tests.service.fakes import config_data

SCENARIOS = scenario_dir()
BASE = tomllib.loads((SCENARIOS / "paper-multi.toml").read_text())


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_scenario_loads(path):
    scenario = load_scenario(path)
    assert scenario.vessels and scenario.targets
    if scenario.planner.mode == "static":
        assert len(scenario.vessels) >= 2  # one vessel that holds its place cannot localise


def test_survey_is_two_auvs_on_lawnmower_lines_followed_by_three_vessels():
    scenario = load_scenario(SCENARIOS / "survey.toml")
    assert scenario.planner.mode == "horizon" and scenario.planner.horizon.execution == "guided"
    assert (scenario.noise.sigma, scenario.noise.eta, scenario.noise.gamma) == (0.1, 0.05, 1.0)
    assert [v.max_speed for v in scenario.vessels] == [2.5, 2.5, 2.5]
    tracks = targets.tracks_from_scenario(scenario.targets)
    for path in tracks.paths:
        assert path is not None and path.speed == 1.5
        legs = np.diff(path.points, axis=0)
        lines = legs[np.abs(legs[:, 1]) > 0.0]
        assert np.all(np.abs(lines[:, 1]) == 400.0) and np.all(lines[:, 0] == 0.0)
        assert np.all(np.sign(lines[1:, 1]) == -np.sign(lines[:-1, 1]))  # north, south, ...
        assert path.arc_length_m[-1] / path.speed > 7200.0  # two hours of survey at least
    # Side by side, 50 m apart, for the whole survey.
    times = np.arange(0.0, 7200.0, 5.0)
    apart = [np.hypot(*np.subtract(*targets.positions(tracks, t))) for t in times]
    assert np.allclose(apart, 50.0)


@pytest.mark.parametrize("name", ["survey", "single-beacon"])
def test_the_horizon_scenarios_give_every_target_an_estimate_at_once(name):
    world = World(load_scenario(SCENARIOS / f"{name}.toml"))
    estimated = set()
    while world.time_s < 5.0:
        estimated |= {estimate.target for estimate in world.step(0.0).estimates}
    assert estimated == {target.id for target in world.scenario.targets}


def test_single_beacon_is_one_vessel_and_one_auv_on_a_line_with_one_turn():
    scenario = load_scenario(SCENARIOS / "single-beacon.toml")
    assert scenario.planner.mode == "horizon"
    assert len(scenario.vessels) == 1 and len(scenario.targets) == 1
    path = targets.tracks_from_scenario(scenario.targets).paths[0]
    assert path is not None and path.speed == 1.0
    headings = np.degrees(np.arctan2(*np.diff(path.points, axis=0).T))
    assert len(headings) == 2 and abs(headings[1] - headings[0]) == 90.0


def test_paper_section5_is_the_paper_example_tracked_by_a_filter_that_forgets():
    section5 = load_scenario(SCENARIOS / "paper-section5.toml")
    multi = load_scenario(SCENARIOS / "paper-multi.toml")
    assert section5.targets == multi.targets and section5.noise == multi.noise
    assert len(section5.vessels) == 3
    assert (section5.ekf.process_noise, section5.sim.ping_interval) == (0.015, 1.0)
    # The random formations within 150 m of the targets.
    assert section5.planner.area is not None
    assert np.max(np.abs(np.array(section5.planner.area))) == 150.0


def test_defaults_fill_the_optional_tables():
    data = copy.deepcopy(BASE)
    del data["planner"]
    del data["noise"]
    scenario = parse_scenario(data)
    assert scenario.planner.method == "global"
    assert (scenario.noise.sigma, scenario.noise.eta, scenario.noise.gamma) == (0.1, 0.05, 1.0)


def mutate(change):
    data = copy.deepcopy(BASE)
    change(data)
    return data


CASES = [
    ("unknown-top-key", lambda d: d.update(colour="red"), "colour", "unknown key"),
    (
        "unknown-target-key",
        lambda d: d["targets"][0].update(dept=3.0),
        "targets[0].dept",
        "unknown key",
    ),
    ("missing-datum", lambda d: d.pop("datum"), "datum", "missing field"),
    ("missing-depth", lambda d: d["targets"][1].pop("depth"), "targets[1].depth", "missing field"),
    (
        "string-for-number",
        lambda d: d["vessels"][0].update(east="10"),
        "vessels[0].east",
        "valid number",
    ),
    ("bool-for-number", lambda d: d["noise"].update(sigma=True), "noise.sigma", "valid number"),
    (
        "nan",
        lambda d: d["targets"][0].update(east=float("nan")),
        "targets[0].east",
        "finite number",
    ),
    ("inf", lambda d: d["datum"].update(lat=float("inf")), "datum.lat", "finite number"),
    (
        "depth-zero",
        lambda d: d["targets"][2].update(depth=0.0),
        "targets[2].depth",
        "greater than 0",
    ),
    (
        "negative-depth",
        lambda d: d["targets"][0].update(depth=-5.0),
        "targets[0].depth",
        "greater than 0",
    ),
    (
        "duplicate-target-id",
        lambda d: d["targets"][1].update(id="auv1"),
        "targets[1].id",
        "duplicate id",
    ),
    (
        "duplicate-vessel-id",
        lambda d: d["vessels"][2].update(id="asv1"),
        "vessels[2].id",
        "duplicate id",
    ),
    (
        "duplicate-sysid",
        lambda d: d["vessels"][1].update(sysid=1),
        "vessels[1].sysid",
        "duplicate sysid",
    ),
    (
        "sysid-255",
        lambda d: d["vessels"][0].update(sysid=255),
        "vessels[0].sysid",
        "less than or equal to 254",
    ),
    ("no-vessel", lambda d: d.update(vessels=[]), "vessels", "at least 1"),
    ("no-targets", lambda d: d.update(targets=[]), "targets", "at least 1"),
    (
        "bad-method",
        lambda d: d["planner"].update(method="simplex"),
        "planner.method",
        "'global' or 'paper'",
    ),
    (
        "self-intersecting-area",
        lambda d: d["planner"].update(area=[[0, 0], [100, 100], [100, 0], [0, 100]]),
        "planner.area",
        "intersects itself",
    ),
    (
        "two-vertex-area",
        lambda d: d["planner"].update(area=[[0, 0], [1, 1]]),
        "planner.area",
        "at least 3",
    ),
    (
        "point-of-three",
        lambda d: d["planner"].update(area=[[0, 0, 0], [1, 1], [1, 0]]),
        "planner.area[0]",
        "at most 2",
    ),
    (
        "vessels-cannot-fit",
        lambda d: d["planner"].update(min_separation=430.0),
        "planner.min_separation",
        "cannot fit",
    ),
    (
        "target-too-deep-for-modem",
        lambda d: d["planner"].update(max_range=45.0),
        "targets[0].depth",
        "beyond planner.max_range",
    ),
    (
        "target-out-of-reach-of-area",
        lambda d: (d["planner"].update(max_range=80.0), d["targets"][0].update(east=-400.0)),
        "targets[0]",
        "out of planner.max_range",
    ),
    (
        "too-many-vessels-for-area",
        lambda d: d["planner"].update(
            min_separation=90.0, area=[[0, 0], [60, 0], [60, 60], [0, 60]]
        ),
        "planner.min_separation",
        "cannot fit",
    ),
    (
        "negative-separation",
        lambda d: d["planner"].update(min_separation=-1.0),
        "planner.min_separation",
        "greater than or equal to 0",
    ),
    (
        "zero-starts",
        lambda d: d["planner"].update(starts=0),
        "planner.starts",
        "greater than or equal to 1",
    ),
    ("bad-id", lambda d: d["vessels"][0].update(id="asv/1"), "vessels[0].id", "pattern"),
    (
        "waypoints-without-speed",
        lambda d: d["targets"][0].update(waypoints=[[0, 0]]),
        "targets[0]",
        "need a speed",
    ),
]


@pytest.mark.parametrize(
    ("change", "key", "message"), [c[1:] for c in CASES], ids=[c[0] for c in CASES]
)
def test_bad_scenarios_name_the_file_and_the_key(change, key, message):
    with pytest.raises(ScenarioError) as caught:
        parse_scenario(mutate(change), source="bad.toml")
    lines = str(caught.value).splitlines()
    assert any(line.startswith(f"bad.toml: {key}: ") and message in line for line in lines), lines


def test_every_problem_of_a_file_is_reported():
    data = mutate(lambda d: (d["targets"][0].update(depth=-1.0), d["vessels"][1].update(north="x")))
    with pytest.raises(ScenarioError) as caught:
        parse_scenario(data, source="bad.toml")
    keys = [key for key, _ in caught.value.problems]
    assert keys == ["targets[0].depth", "vessels[1].north"]


def test_files_that_are_not_toml_or_missing(tmp_path):
    broken = tmp_path / "broken.toml"
    broken.write_text("[datum\nlat = 1")
    with pytest.raises(ScenarioError, match=r"broken.toml: \(file\): not valid TOML"):
        load_scenario(broken)
    with pytest.raises(ScenarioError, match=r"absent.toml: \(file\): no such file"):
        load_scenario(tmp_path / "absent.toml")


@pytest.mark.parametrize("name", ["paper-single", "paper-multi", "paper-section5", "fleet-10x10"])
def test_the_writer_gives_back_the_scenario_it_was_given(tmp_path, name):
    scenario = load_scenario(scenario_dir() / f"{name}.toml")
    assert load_scenario(write_toml(scenario, tmp_path / "copy.toml")) == scenario


def test_the_writer_gives_back_the_planner_config_it_was_given(tmp_path):
    path = files("mission_planner.configs") / "paper-multi-planner.toml"
    config = parse_config(read_toml(path))
    assert parse_config(read_toml(write_toml(config, tmp_path / "copy.toml"))) == config


def test_a_vessels_own_cross_check_names_the_vessel():
    # "require_signed: needs a signing_key" left an operator with ten vessels to search
    data = config_data()
    data["vessels"][1]["require_signed"] = True
    with pytest.raises(ConfigError) as caught:
        parse_config(data, source="planner.toml")
    assert caught.value.problems == [("vessels[1].require_signed", "needs a signing_key")]


def test_a_key_of_an_older_config_says_it_is_no_longer_used():
    # Every planner config shipped before 2026-12-15 (configs/, the docker one, the README's)
    # has rearm_fraction: "unknown key" read like a typo, and the daemon did not start.
    data = config_data()
    data["policy"] = {"replan_threshold": 0.1, "rearm_fraction": 0.5}
    data["policy_typo"] = {}
    with pytest.raises(ConfigError) as caught:
        parse_config(data, source="planner.toml")
    assert sorted(caught.value.problems) == [
        (
            "policy.rearm_fraction",
            "no longer used (since 2026-12-15 the drift policy re-arms with every plan): delete it",
        ),
        ("policy_typo", "unknown key"),
    ]
